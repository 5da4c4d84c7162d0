//! `eatrctl can-decode [--config F] [--iface vcan0=can0,...] [FILE|-]`: decodes `candump -L`
//! lines (`(T) IFACE ID#HEX`) with eatr's MIT-mode codec and the config's bus layout, one JSON
//! object per line. A line that cannot be decoded gives `{"kind": "error", "line": N,
//! "error": ".."}` and decoding goes on.
//!
//! The log is read as bytes, one line at a time and at most [`MAX_LINE_BYTES`] of it held: a
//! line that is not UTF-8 or longer than any candump line becomes its `"error"` object, and a
//! read that fails (a directory, a device error) ends the decoding with an error instead of
//! repeating it.
//!
//! A frame is a reply when it arrives on `proprio.feedback_id` with 6 data bytes (motor id in
//! byte 0); an 8-byte frame on a joint's `motor_id` is a command (or a special frame); an
//! 8-byte frame on `proprio.imu_id` of the IMU's bus is the IMU.

use super::{ActuatorRanges, ImuFrame, MitCommand, MitReply, SpecialFrame};
use eatr_rt_config::Config;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::io::{BufRead, Write};

/// Longest line kept, in bytes: a `candump -L` line of a classic CAN frame is under 60 bytes
/// (CAN FD under 300); anything longer is not one, and is skipped, not buffered whole.
pub const MAX_LINE_BYTES: usize = 4096;

/// Why decoding a log stopped before its end.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("reading line {line}: {source}")]
    Read {
        line: usize,
        #[source]
        source: std::io::Error,
    },
    #[error("writing the output: {0}")]
    Write(#[source] std::io::Error),
}

/// What a decoded log held.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct LogSummary {
    pub frames: usize,
    pub errors: usize,
}

/// The config's view of the buses.
pub struct Decoder {
    /// Log interface name → bus name.
    interfaces: HashMap<String, String>,
    /// (bus, motor id) → (joint name, ranges).
    joints: HashMap<(String, u16), (String, ActuatorRanges)>,
    feedback_id: u16,
    imu: (String, u16),
}

impl Decoder {
    /// `overrides` maps log interface names to bus names (`vcan0=can0`), replacing the
    /// config's interface names for those interfaces.
    pub fn new(config: &Config, overrides: &[(String, String)]) -> Result<Self, String> {
        let mut interfaces: HashMap<String, String> = config
            .proprio
            .buses
            .iter()
            .map(|b| (b.interface.clone(), b.name.clone()))
            .collect();
        for (iface, bus) in overrides {
            if !config.proprio.buses.iter().any(|b| &b.name == bus) {
                return Err(format!(
                    "--iface {iface}={bus}: the config has no bus {bus:?}"
                ));
            }
            interfaces.insert(iface.clone(), bus.clone());
        }
        let models: HashMap<&str, ActuatorRanges> = config
            .robot
            .actuator_models
            .iter()
            .map(|m| (m.name.as_str(), ActuatorRanges::from(m)))
            .collect();
        let joints = config
            .robot
            .joints
            .iter()
            .map(|j| {
                (
                    (j.bus.clone(), j.motor_id),
                    (j.name.clone(), models[j.actuator.as_str()]),
                )
            })
            .collect();
        Ok(Self {
            interfaces,
            joints,
            feedback_id: config.proprio.feedback_id,
            imu: (config.proprio.imu_bus.clone(), config.proprio.imu_id),
        })
    }

    /// Decodes line `number` (1-based) of a log.
    pub fn line(&self, number: usize, line: &str) -> Value {
        self.decode(line)
            .unwrap_or_else(|error| json!({"kind": "error", "line": number, "error": error}))
    }

    fn decode(&self, line: &str) -> Result<Value, String> {
        let mut parts = line.split_whitespace();
        let (Some(stamp), Some(iface), Some(frame), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(format!("expected `(T) IFACE ID#HEX`, got {line:?}"));
        };
        let t: f64 = stamp
            .strip_prefix('(')
            .and_then(|s| s.strip_suffix(')'))
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| format!("bad timestamp {stamp:?}"))?;
        let bus = self.interfaces.get(iface).ok_or_else(|| {
            format!("interface {iface:?} is not a configured bus; map it with --iface {iface}=BUS")
        })?;
        let (id_hex, data_hex) = frame
            .split_once('#')
            .ok_or_else(|| format!("frame {frame:?} has no '#'"))?;
        if data_hex.starts_with('R') {
            return Err("remote frames carry no data".into());
        }
        if id_hex.len() > 3 {
            return Err(format!("extended id {id_hex} is not used by eatr"));
        }
        let id = u16::from_str_radix(id_hex, 16).map_err(|_| format!("bad CAN id {id_hex:?}"))?;
        // Only ASCII hex digits: the pairs below are sliced by byte.
        if data_hex.len() % 2 != 0
            || data_hex.len() > 16
            || !data_hex.bytes().all(|b| b.is_ascii_hexdigit())
        {
            return Err(format!("bad data {data_hex:?}"));
        }
        let data: Vec<u8> = (0..data_hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&data_hex[i..i + 2], 16))
            .collect::<Result<_, _>>()
            .map_err(|_| format!("bad data {data_hex:?}"))?;

        if id == self.feedback_id && data.len() == 6 {
            let motor = MitReply::motor_id(&data).map_err(|e| e.to_string())?;
            let (joint, ranges) = self
                .joints
                .get(&(bus.clone(), u16::from(motor)))
                .ok_or_else(|| {
                    format!("reply from motor {motor} on bus {bus}, which the config does not have")
                })?;
            let reply = MitReply::decode(&data, ranges).map_err(|e| e.to_string())?;
            return Ok(
                json!({"t": t, "bus": bus, "id": motor, "kind": "joint_reply", "joint": joint,
                "q": reply.q_rad, "dq": reply.dq_rad_s, "tau": reply.tau_nm}),
            );
        }
        if (bus, id) == (&self.imu.0, self.imu.1) {
            let imu = ImuFrame::decode(&data).map_err(|e| e.to_string())?;
            return Ok(json!({"t": t, "bus": bus, "id": id, "kind": "imu", "quat": imu.quat_wxyz}));
        }
        let (joint, ranges) = self.joints.get(&(bus.clone(), id)).ok_or_else(|| {
            if id == self.feedback_id {
                format!(
                    "a reply on the feedback id {id:#x} needs 6 data bytes, this one has {}",
                    data.len()
                )
            } else {
                format!("CAN id {id:#x} on bus {bus} is no joint, IMU or feedback id of the config")
            }
        })?;
        if let Some(special) = SpecialFrame::decode(&data) {
            return Ok(
                json!({"t": t, "bus": bus, "id": id, "kind": "special", "joint": joint, "op": special.as_str()}),
            );
        }
        let cmd = MitCommand::decode(&data, ranges).map_err(|e| e.to_string())?;
        Ok(
            json!({"t": t, "bus": bus, "id": id, "kind": "joint_command", "joint": joint,
            "q": cmd.q_rad, "dq": cmd.dq_rad_s, "kp": cmd.kp, "kd": cmd.kd, "tau": cmd.tau_nm}),
        )
    }
}

/// Decodes every line of `log` into `out`, one JSON object per non-empty line.
pub fn decode_log(
    decoder: &Decoder,
    log: &mut dyn BufRead,
    out: &mut dyn Write,
) -> Result<LogSummary, LogError> {
    let mut summary = LogSummary::default();
    let mut bytes = Vec::with_capacity(128);
    for number in 1.. {
        bytes.clear();
        let (read, complete) =
            read_line_bounded(log, &mut bytes).map_err(|source| LogError::Read {
                line: number,
                source,
            })?;
        if read == 0 {
            break;
        }
        let decoded = if !complete {
            json!({"kind": "error", "line": number,
                   "error": format!("line longer than {MAX_LINE_BYTES} bytes: not a candump line")})
        } else {
            match std::str::from_utf8(&bytes) {
                Ok(text) if text.trim().is_empty() => continue,
                Ok(text) => decoder.line(number, text),
                Err(e) => json!({"kind": "error", "line": number,
                                 "error": format!("not UTF-8 text ({e})")}),
            }
        };
        if decoded["kind"] == "error" {
            summary.errors += 1;
        } else {
            summary.frames += 1;
        }
        writeln!(out, "{decoded}").map_err(LogError::Write)?;
    }
    Ok(summary)
}

/// Reads one line (without its line ending) into `line`, keeping at most [`MAX_LINE_BYTES`]
/// (plus one, to tell); the rest of a longer line is read and dropped. Returns the bytes
/// consumed and whether the line fit.
fn read_line_bounded(log: &mut dyn BufRead, line: &mut Vec<u8>) -> std::io::Result<(usize, bool)> {
    let mut consumed = 0;
    loop {
        let available = match log.fill_buf() {
            Ok(buf) => buf,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if available.is_empty() {
            return Ok((consumed, line.len() <= MAX_LINE_BYTES));
        }
        let (chunk, ends) = match available.iter().position(|&b| b == b'\n') {
            Some(at) => (&available[..at], Some(at + 1)),
            None => (available, None),
        };
        let room = (MAX_LINE_BYTES + 1).saturating_sub(line.len());
        line.extend_from_slice(&chunk[..chunk.len().min(room)]);
        let used = ends.unwrap_or(available.len());
        log.consume(used);
        consumed += used;
        if ends.is_some() {
            if line.last() == Some(&b'\r') {
                line.pop();
            }
            return Ok((consumed, line.len() <= MAX_LINE_BYTES));
        }
    }
}

/// Parses `vcan0=can0,vcan1=can1`.
pub fn parse_overrides(text: &str) -> Result<Vec<(String, String)>, String> {
    text.split(',')
        .filter(|s| !s.is_empty())
        .map(|pair| {
            pair.split_once('=')
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .ok_or_else(|| format!("--iface: {pair:?} is not IFACE=BUS"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decoder() -> Decoder {
        Decoder::new(&Config::load(None).unwrap(), &[]).unwrap()
    }

    fn decode(log: &[u8]) -> (Result<LogSummary, LogError>, Vec<Value>) {
        let mut out = Vec::new();
        let result = decode_log(&decoder(), &mut &log[..], &mut out);
        let lines = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        (result, lines)
    }

    #[test]
    fn non_ascii_and_non_utf8_lines_are_error_objects_and_decoding_goes_on() {
        let mut log = Vec::new();
        // 16 data bytes with a two-byte character across a hex pair: slicing pairs by byte
        // panicked here.
        log.extend_from_slice(b"(1.0) can0 001#7FFF7FF000000\xc3\xa90\n");
        log.extend_from_slice(b"(1.0) can0 001#7F\xff\xfe\n");
        log.extend_from_slice(b"(1.0) can0 001#FFFFFFFFFFFFFFFC\n");
        let (result, lines) = decode(&log);
        assert_eq!(
            result.unwrap(),
            LogSummary {
                frames: 1,
                errors: 2
            }
        );
        assert_eq!(lines[0]["kind"], "error");
        assert!(lines[0]["error"].as_str().unwrap().contains("bad data"));
        assert_eq!(lines[1]["kind"], "error");
        assert!(lines[1]["error"].as_str().unwrap().contains("not UTF-8"));
        assert_eq!(lines[2]["kind"], "special", "{:?}", lines[2]);
    }

    #[test]
    fn an_endless_line_is_skipped_without_being_held() {
        let mut log = vec![b'7'; 10 * MAX_LINE_BYTES];
        log.extend_from_slice(b"\n(1.0) can0 001#FFFFFFFFFFFFFFFC\r\n");
        let (result, lines) = decode(&log);
        assert_eq!(
            result.unwrap(),
            LogSummary {
                frames: 1,
                errors: 1
            }
        );
        assert_eq!(lines[0]["line"], 1);
        assert!(lines[0]["error"].as_str().unwrap().contains("longer than"));
        assert_eq!(lines[1]["kind"], "special");
    }

    #[test]
    fn a_failing_read_ends_the_decoding_with_the_line_it_failed_at() {
        // Like reading a directory: every read fails. Decoding must stop, not repeat it.
        struct Failing;
        impl std::io::Read for Failing {
            fn read(&mut self, _: &mut [u8]) -> std::io::Result<usize> {
                Err(std::io::Error::other("Is a directory"))
            }
        }
        let mut reader = std::io::BufReader::new(Failing);
        let mut out = Vec::new();
        let error = decode_log(&decoder(), &mut reader, &mut out).unwrap_err();
        assert!(matches!(error, LogError::Read { line: 1, .. }), "{error}");
        assert!(out.is_empty());
    }
}
