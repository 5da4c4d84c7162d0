//! The messages between the robot and the policy host, as bytes.
//!
//! Every message is an envelope followed by its body, little-endian:
//!
//! | bytes | field | |
//! |---|---|---|
//! | 4 | magic `EATR` | not an eatr message otherwise |
//! | 2 | [`WIRE_VERSION`] | this format; both hosts must run the same one |
//! | 1 | [`Message`] | what the body is |
//! | 1 | reserved, 0 | |
//! | 4 | the sample schema's version ([`SCHEMA_VERSION`]) | both hosts must run the same one |
//! | 8 | `seq` | the sender's count of this stream's messages, from 1 (gaps are losses on the link) |
//! | 8 | `t_ns` | the sample's stamp, in the sender's `CLOCK_MONOTONIC` |
//!
//! Bodies carry only what is used (the joints of the robot, the rows of the chunk, the
//! instruction's bytes), so a proprio state of 33 joints is 708 bytes instead of the sample's 1.5 KB. Every
//! count and length read is checked against the sample's capacity before anything is
//! written, every decoder writes into a sample the caller owns (a loaned one: nothing is
//! allocated per message), and a malformed message is an error naming the message, the field
//! and the value — never a panic. Stamps are restamped into the receiver's clock on the way
//! in ([`ClockMap`]).

use eatr_shm_schema::{
    ActionChunk, ExecutorState, Mode, PixelFormat, ProprioState, SampleHeader, StereoFrame,
    TaskInstruction, MAX_BUSES, MAX_DOF, MAX_HORIZON, MAX_INSTRUCTION_BYTES, MAX_VIEW_HEIGHT_PX,
    MAX_VIEW_WIDTH_PX, SCHEMA_VERSION,
};

use crate::clock::ClockMap;
use crate::views::{self, ViewCodec, ViewError};

/// The first four bytes of every message.
pub const MAGIC: [u8; 4] = *b"EATR";
/// The version of this format; a message of another one is refused.
pub const WIRE_VERSION: u16 = 1;
/// Bytes of the envelope.
pub const ENVELOPE_BYTES: usize = 28;
/// The largest encoded view accepted (a raw view at full capacity, and room for a PNG that
/// came out larger than raw).
pub const MAX_ENCODED_VIEW_BYTES: usize = MAX_VIEW_WIDTH_PX * MAX_VIEW_HEIGHT_PX * 3 + 65_536;

/// What a message carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Message {
    /// The newest stereo pair (robot → policy host).
    Stereo = 1,
    /// A proprioceptive state (robot → policy host).
    Proprio = 2,
    /// The executor's state (robot → policy host): the policy derives `obs_tick` from it.
    Executor = 3,
    /// The current instruction (robot → policy host).
    Instruction = 4,
    /// An action chunk (policy host → robot).
    Chunk = 5,
    /// A clock ping: `t_ns` is when it left.
    Ping = 6,
    /// The answer to a ping.
    Pong = 7,
    /// The policy host has the stereo pair of a link seq (policy host → robot): the robot
    /// sends the next pair only then, so one pair at most is ever in flight.
    FrameAck = 8,
}

impl Message {
    pub const ALL: [Message; 8] = [
        Message::Stereo,
        Message::Proprio,
        Message::Executor,
        Message::Instruction,
        Message::Chunk,
        Message::Ping,
        Message::Pong,
        Message::FrameAck,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            Message::Stereo => "stereo",
            Message::Proprio => "proprio",
            Message::Executor => "executor",
            Message::Instruction => "instruction",
            Message::Chunk => "chunk",
            Message::Ping => "ping",
            Message::Pong => "pong",
            Message::FrameAck => "frame_ack",
        }
    }

    fn from_code(code: u8) -> Option<Self> {
        Message::ALL.into_iter().find(|m| *m as u8 == code)
    }
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{message}: {len} bytes end inside its {field}")]
    Truncated {
        message: &'static str,
        field: &'static str,
        len: usize,
    },
    #[error("not an eatr remote message (it starts {got:02x?}, expected \"EATR\")")]
    Magic { got: Vec<u8> },
    #[error(
        "wire format version {got}, this binary speaks {WIRE_VERSION}: run the same eatr release on both hosts"
    )]
    WireVersion { got: u16 },
    #[error(
        "sample schema version {got}, this binary's is {SCHEMA_VERSION}: run the same eatr release on both hosts"
    )]
    Schema { got: u32 },
    #[error("unknown message kind {got}")]
    Kind { got: u8 },
    #[error("a {got} message where a {expected} message was expected")]
    WrongKind {
        got: &'static str,
        expected: &'static str,
    },
    #[error("{message}: {field} = {value} is outside {range}")]
    Range {
        message: &'static str,
        field: &'static str,
        value: String,
        range: String,
    },
    #[error("{message}: {extra} bytes after its end")]
    Trailing { message: &'static str, extra: usize },
    #[error("stereo {view} view: {error}")]
    View {
        view: &'static str,
        error: ViewError,
    },
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("stereo frame of {width}x{height} px exceeds the {MAX_VIEW_WIDTH_PX}x{MAX_VIEW_HEIGHT_PX} capacity")]
    Size { width: u32, height: u32 },
    #[error("stereo frame in pixel format {0}: only RGB8 is sent")]
    PixelFormat(u32),
    #[error("stereo {view} view: {error}")]
    View {
        view: &'static str,
        error: ViewError,
    },
}

/// The envelope of a message, as read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Envelope {
    pub message: Message,
    /// The sender's count of this stream's messages (from 1).
    pub seq: u64,
    /// In the sender's clock.
    pub t_ns: u64,
}

/// What a message is, from its envelope alone (checked: magic, versions, kind).
pub fn peek(bytes: &[u8]) -> Result<Message, DecodeError> {
    read_envelope(bytes).map(|(envelope, _)| envelope.message)
}

/// The envelope of a message (checked: magic, versions, kind) and its body.
pub fn read_envelope(bytes: &[u8]) -> Result<(Envelope, &[u8]), DecodeError> {
    if bytes.len() < 4 || bytes[..4] != MAGIC {
        return Err(DecodeError::Magic {
            got: bytes[..bytes.len().min(4)].to_vec(),
        });
    }
    let mut r = Reader::new("message", bytes);
    r.take(4, "magic")?;
    let wire_version = r.u16("wire version")?;
    if wire_version != WIRE_VERSION {
        return Err(DecodeError::WireVersion { got: wire_version });
    }
    let code = r.u8("kind")?;
    let message = Message::from_code(code).ok_or(DecodeError::Kind { got: code })?;
    r.message = message.as_str();
    r.u8("reserved")?;
    let schema = r.u32("schema version")?;
    if schema != SCHEMA_VERSION {
        return Err(DecodeError::Schema { got: schema });
    }
    let seq = r.u64("seq")?;
    let t_ns = r.u64("t_ns")?;
    Ok((Envelope { message, seq, t_ns }, &bytes[ENVELOPE_BYTES..]))
}

fn write_envelope(out: &mut Vec<u8>, message: Message, seq: u64, t_ns: u64) {
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    out.push(message as u8);
    out.push(0);
    out.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&t_ns.to_le_bytes());
}

fn body<'a>(bytes: &'a [u8], expected: Message) -> Result<(Envelope, Reader<'a>), DecodeError> {
    let (envelope, body) = read_envelope(bytes)?;
    if envelope.message != expected {
        return Err(DecodeError::WrongKind {
            got: envelope.message.as_str(),
            expected: expected.as_str(),
        });
    }
    Ok((envelope, Reader::new(expected.as_str(), body)))
}

fn header(envelope: &Envelope, clock: &ClockMap) -> SampleHeader {
    SampleHeader::new(envelope.seq, clock.to_local(envelope.t_ns))
}

trait Put {
    fn put_u32(&mut self, v: u32);
    fn put_u64(&mut self, v: u64);
    fn put_f32s(&mut self, v: &[f32]);
}

impl Put for Vec<u8> {
    fn put_u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_f32s(&mut self, v: &[f32]) {
        for x in v {
            self.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// Reads a body, every read bounds-checked and named.
struct Reader<'a> {
    message: &'static str,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(message: &'static str, bytes: &'a [u8]) -> Self {
        Self {
            message,
            bytes,
            at: 0,
        }
    }

    fn take(&mut self, len: usize, field: &'static str) -> Result<&'a [u8], DecodeError> {
        let end = self.at.checked_add(len).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(DecodeError::Truncated {
                message: self.message,
                field,
                len: self.bytes.len(),
            });
        };
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, field)?);
        Ok(a)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(field)?[0])
    }
    fn u16(&mut self, field: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.array(field)?))
    }
    fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }
    fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }
    fn f32(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(self.array(field)?))
    }

    /// A finite f32 (a NaN or an infinity is refused: nothing downstream may see one).
    fn finite(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        let v = self.f32(field)?;
        if !v.is_finite() {
            return Err(self.range(field, v, "finite numbers"));
        }
        Ok(v)
    }

    /// A count in `0..=max`.
    fn count(&mut self, field: &'static str, max: usize) -> Result<usize, DecodeError> {
        let v = self.u32(field)?;
        if v as usize > max {
            return Err(self.range(field, v, format!("0..={max}")));
        }
        Ok(v as usize)
    }

    fn range(
        &self,
        field: &'static str,
        value: impl ToString,
        range: impl ToString,
    ) -> DecodeError {
        DecodeError::Range {
            message: self.message,
            field,
            value: value.to_string(),
            range: range.to_string(),
        }
    }

    fn end(&self) -> Result<(), DecodeError> {
        match self.bytes.len() - self.at {
            0 => Ok(()),
            extra => Err(DecodeError::Trailing {
                message: self.message,
                extra,
            }),
        }
    }
}

// ---- stereo ------------------------------------------------------------------------------

/// Encodes the used part of `frame`, its views with `codec`, into `out` (cleared first), as
/// message `seq` of its stream.
pub fn encode_stereo(
    frame: &StereoFrame,
    codec: ViewCodec,
    seq: u64,
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    let (width, height) = (frame.width_px, frame.height_px);
    if width as usize > MAX_VIEW_WIDTH_PX || height as usize > MAX_VIEW_HEIGHT_PX {
        return Err(EncodeError::Size { width, height });
    }
    if frame.pixel_format() != Ok(PixelFormat::Rgb8) {
        return Err(EncodeError::PixelFormat(frame.pixel_format));
    }
    write_envelope(out, Message::Stereo, seq, frame.header.t_ns);
    let (code, quality) = codec.wire_code();
    out.put_u32(width);
    out.put_u32(height);
    out.push(code);
    out.push(quality);
    out.extend_from_slice(&[0, 0]);
    out.put_u64(frame.left_t_ns);
    out.put_u64(frame.right_t_ns);
    out.put_u64(frame.dropped_frames);
    for (view, rgb) in [("left", frame.left()), ("right", frame.right())] {
        let len_at = out.len();
        out.put_u32(0);
        views::encode_view(codec, rgb, width, height, out)
            .map_err(|error| EncodeError::View { view, error })?;
        let len = (out.len() - len_at - 4) as u32;
        out[len_at..len_at + 4].copy_from_slice(&len.to_le_bytes());
    }
    Ok(())
}

/// Decodes a stereo message into `frame` (a loaned sample), its stamps in the local clock.
/// On an error `frame` may hold part of the views: do not send it.
pub fn decode_stereo(
    bytes: &[u8],
    clock: &ClockMap,
    frame: &mut StereoFrame,
) -> Result<ViewCodec, DecodeError> {
    let (envelope, mut r) = body(bytes, Message::Stereo)?;
    let width = r.u32("width_px")?;
    if width == 0 || width as usize > MAX_VIEW_WIDTH_PX {
        return Err(r.range("width_px", width, format!("1..={MAX_VIEW_WIDTH_PX}")));
    }
    let height = r.u32("height_px")?;
    if height == 0 || height as usize > MAX_VIEW_HEIGHT_PX {
        return Err(r.range("height_px", height, format!("1..={MAX_VIEW_HEIGHT_PX}")));
    }
    let code = r.u8("codec")?;
    let quality = r.u8("quality")?;
    let codec = ViewCodec::from_wire(code, quality).ok_or_else(|| {
        r.range(
            "codec",
            format!("{code} (quality {quality})"),
            "0 raw, 1 png, 2 jpeg with quality 1..=100",
        )
    })?;
    r.take(2, "reserved")?;
    let left_t_ns = r.u64("left_t_ns")?;
    let right_t_ns = r.u64("right_t_ns")?;
    let dropped_frames = r.u64("dropped_frames")?;
    frame.header = header(&envelope, clock);
    frame.set_size(width, height).expect("checked above");
    frame.left_t_ns = clock.to_local(left_t_ns);
    frame.right_t_ns = clock.to_local(right_t_ns);
    frame.dropped_frames = dropped_frames;
    let (left, right) = frame.views_mut();
    for (view, (field, out)) in ["left", "right"]
        .into_iter()
        .zip([("left view length", left), ("right view length", right)])
    {
        let len = r.count(field, MAX_ENCODED_VIEW_BYTES)?;
        let data = r.take(len, field)?;
        views::decode_view(codec, data, width, height, out)
            .map_err(|error| DecodeError::View { view, error })?;
    }
    r.end()?;
    Ok(codec)
}

// ---- proprio -----------------------------------------------------------------------------

/// Encodes the used joints and buses of `state` into `out` (cleared first).
pub fn encode_proprio(state: &ProprioState, seq: u64, out: &mut Vec<u8>) {
    let joints = (state.n_joints as usize).min(MAX_DOF);
    let buses = (state.n_buses as usize).min(MAX_BUSES);
    write_envelope(out, Message::Proprio, seq, state.header.t_ns);
    out.put_u32(joints as u32);
    out.put_u32(buses as u32);
    out.put_u64(state.valid_mask);
    out.put_u64(state.held_mask);
    out.put_u64(state.hold_since_ns);
    out.put_f32s(&state.base_quat_wxyz);
    out.put_u32(state.imu_age_us);
    out.put_u32(state.imu_valid);
    out.put_f32s(&state.q_rad[..joints]);
    out.put_f32s(&state.dq_rad_s[..joints]);
    out.put_f32s(&state.tau_nm[..joints]);
    for age in &state.joint_age_us[..joints] {
        out.put_u32(*age);
    }
    for bus in &state.buses[..buses] {
        for v in [
            bus.frames_tx,
            bus.frames_rx,
            bus.error_frames,
            bus.decode_errors,
            bus.reply_timeouts,
        ] {
            out.put_u64(v);
        }
        out.put_u32(bus.load_permille);
        out.put_u32(bus.bus_state);
    }
}

/// Decodes a proprio message into `state` (zeroed first), its stamps in the local clock.
pub fn decode_proprio(
    bytes: &[u8],
    clock: &ClockMap,
    state: &mut ProprioState,
) -> Result<(), DecodeError> {
    let (envelope, mut r) = body(bytes, Message::Proprio)?;
    let joints = r.count("n_joints", MAX_DOF)?;
    let buses = r.count("n_buses", MAX_BUSES)?;
    let valid_mask = r.u64("valid_mask")?;
    let held_mask = r.u64("held_mask")?;
    let hold_since_ns = r.u64("hold_since_ns")?;
    let mut quat = [0f32; 4];
    for q in &mut quat {
        *q = r.finite("base_quat_wxyz")?;
    }
    let imu_age_us = r.u32("imu_age_us")?;
    let imu_valid = r.u32("imu_valid")?;
    if imu_valid > 1 {
        return Err(r.range("imu_valid", imu_valid, "0 or 1"));
    }
    let mut next = ProprioState {
        header: header(&envelope, clock),
        n_joints: joints as u32,
        n_buses: buses as u32,
        valid_mask,
        held_mask,
        hold_since_ns: clock.to_local(hold_since_ns),
        base_quat_wxyz: quat,
        imu_age_us,
        imu_valid,
        ..*state
    };
    next.q_rad = [0.0; MAX_DOF];
    next.dq_rad_s = [0.0; MAX_DOF];
    next.tau_nm = [0.0; MAX_DOF];
    next.joint_age_us = [0; MAX_DOF];
    next.buses = Default::default();
    for q in &mut next.q_rad[..joints] {
        *q = r.finite("q_rad")?;
    }
    for dq in &mut next.dq_rad_s[..joints] {
        *dq = r.finite("dq_rad_s")?;
    }
    for tau in &mut next.tau_nm[..joints] {
        *tau = r.finite("tau_nm")?;
    }
    for age in &mut next.joint_age_us[..joints] {
        *age = r.u32("joint_age_us")?;
    }
    for bus in &mut next.buses[..buses] {
        bus.frames_tx = r.u64("frames_tx")?;
        bus.frames_rx = r.u64("frames_rx")?;
        bus.error_frames = r.u64("error_frames")?;
        bus.decode_errors = r.u64("decode_errors")?;
        bus.reply_timeouts = r.u64("reply_timeouts")?;
        bus.load_permille = r.u32("load_permille")?;
        bus.bus_state = r.u32("bus_state")?;
    }
    r.end()?;
    *state = next;
    Ok(())
}

// ---- executor state ----------------------------------------------------------------------

/// The longest executor tick period accepted, in ns (1 s: the executor's rate is at least
/// 1 Hz).
pub const MAX_TICK_PERIOD_NS: u64 = 1_000_000_000;

/// Encodes `state` into `out` (cleared first).
pub fn encode_executor(state: &ExecutorState, seq: u64, out: &mut Vec<u8>) {
    write_envelope(out, Message::Executor, seq, state.header.t_ns);
    out.put_u64(state.tick);
    out.put_u64(state.tick_period_ns);
    out.put_u64(state.last_chunk_obs_tick);
    out.put_u64(state.last_chunk_seq);
    out.put_u32(state.epoch);
    out.put_u32(state.mode);
    out.put_u32(state.buffer_depth_ticks);
}

/// Decodes an executor message into `state`, its stamp in the local clock.
pub fn decode_executor(
    bytes: &[u8],
    clock: &ClockMap,
    state: &mut ExecutorState,
) -> Result<(), DecodeError> {
    let (envelope, mut r) = body(bytes, Message::Executor)?;
    let tick = r.u64("tick")?;
    let tick_period_ns = r.u64("tick_period_ns")?;
    if tick_period_ns == 0 || tick_period_ns > MAX_TICK_PERIOD_NS {
        return Err(r.range(
            "tick_period_ns",
            tick_period_ns,
            format!("1..={MAX_TICK_PERIOD_NS}"),
        ));
    }
    let last_chunk_obs_tick = r.u64("last_chunk_obs_tick")?;
    let last_chunk_seq = r.u64("last_chunk_seq")?;
    let epoch = r.u32("epoch")?;
    let mode = r.u32("mode")?;
    if Mode::try_from(mode).is_err() {
        return Err(r.range("mode", mode, "the executor's modes"));
    }
    let buffer_depth_ticks = r.count("buffer_depth_ticks", MAX_HORIZON * 4)? as u32;
    r.end()?;
    *state = ExecutorState {
        header: header(&envelope, clock),
        tick,
        tick_period_ns,
        last_chunk_obs_tick,
        last_chunk_seq,
        epoch,
        mode,
        buffer_depth_ticks,
        reserved: 0,
    };
    Ok(())
}

// ---- instruction -------------------------------------------------------------------------

/// Encodes `instruction` into `out` (cleared first).
pub fn encode_instruction(instruction: &TaskInstruction, seq: u64, out: &mut Vec<u8>) {
    let text = instruction.text().unwrap_or("").as_bytes();
    write_envelope(out, Message::Instruction, seq, instruction.header.t_ns);
    out.put_u32(instruction.epoch);
    out.put_u32(instruction.id);
    out.put_u32(text.len() as u32);
    out.extend_from_slice(text);
}

/// Decodes an instruction message into `instruction`, its stamp in the local clock.
pub fn decode_instruction(
    bytes: &[u8],
    clock: &ClockMap,
    instruction: &mut TaskInstruction,
) -> Result<(), DecodeError> {
    let (envelope, mut r) = body(bytes, Message::Instruction)?;
    let epoch = r.u32("epoch")?;
    let id = r.u32("id")?;
    let len = r.count("text length", MAX_INSTRUCTION_BYTES)?;
    let text = r.take(len, "text")?;
    let Ok(text) = std::str::from_utf8(text) else {
        return Err(r.range("text", "bytes that are not UTF-8", "UTF-8 text"));
    };
    r.end()?;
    instruction.header = header(&envelope, clock);
    instruction.epoch = epoch;
    instruction.id = id;
    instruction.set_text(text);
    Ok(())
}

// ---- chunk -------------------------------------------------------------------------------

/// Encodes the used rows of `chunk` into `out` (cleared first).
pub fn encode_chunk(chunk: &ActionChunk, seq: u64, out: &mut Vec<u8>) {
    let rows = chunk.rows();
    let dof = (chunk.dof as usize).min(MAX_DOF);
    write_envelope(out, Message::Chunk, seq, chunk.header.t_ns);
    out.put_u64(chunk.obs_tick);
    out.put_u64(chunk.t_obs_ns);
    out.put_u64(chunk.t_ready_ns);
    out.put_u64(chunk.frame_seq);
    out.put_u64(chunk.state_seq);
    out.put_u32(chunk.epoch);
    out.put_u32(chunk.instruction_id);
    out.put_u32(rows as u32);
    out.put_u32(dof as u32);
    out.extend_from_slice(&chunk.model_id);
    for row in &chunk.targets_rad[..rows] {
        out.put_f32s(&row[..dof]);
    }
}

/// Decodes a chunk message into `chunk` (a loaned sample), its stamps in the local clock.
/// A target that is not a finite number is refused: the executor never sees it.
pub fn decode_chunk(
    bytes: &[u8],
    clock: &ClockMap,
    chunk: &mut ActionChunk,
) -> Result<(), DecodeError> {
    let (envelope, mut r) = body(bytes, Message::Chunk)?;
    let obs_tick = r.u64("obs_tick")?;
    let t_obs_ns = r.u64("t_obs_ns")?;
    let t_ready_ns = r.u64("t_ready_ns")?;
    let frame_seq = r.u64("frame_seq")?;
    let state_seq = r.u64("state_seq")?;
    let epoch = r.u32("epoch")?;
    let instruction_id = r.u32("instruction_id")?;
    let rows = r.count("horizon", MAX_HORIZON)?;
    let dof = r.count("dof", MAX_DOF)?;
    let model_id: [u8; 32] = r.array("model_id")?;
    // Checked before any row is written, so a refused chunk leaves the sample as it was.
    let (have, need) = (r.bytes.len() - r.at, rows * dof * 4);
    if have < need {
        return Err(DecodeError::Truncated {
            message: r.message,
            field: "targets_rad",
            len: r.bytes.len(),
        });
    }
    if have > need {
        return Err(DecodeError::Trailing {
            message: r.message,
            extra: have - need,
        });
    }
    let start = r.at;
    for _ in 0..rows * dof {
        r.finite("targets_rad")?;
    }
    r.at = start;
    chunk.header = header(&envelope, clock);
    chunk.obs_tick = obs_tick;
    chunk.t_obs_ns = clock.to_local(t_obs_ns);
    chunk.t_ready_ns = clock.to_local(t_ready_ns);
    chunk.frame_seq = frame_seq;
    chunk.state_seq = state_seq;
    chunk.epoch = epoch;
    chunk.instruction_id = instruction_id;
    chunk.horizon = rows as u32;
    chunk.dof = dof as u32;
    chunk.model_id = model_id;
    for row in chunk.targets_rad.iter_mut() {
        row.fill(0.0);
    }
    for row in &mut chunk.targets_rad[..rows] {
        for v in &mut row[..dof] {
            *v = r.f32("targets_rad")?;
        }
    }
    r.end()
}

// ---- clock -------------------------------------------------------------------------------

/// A ping: `seq` numbers it, `t0_ns` is when it left (the sender's clock).
pub fn encode_ping(seq: u64, t0_ns: u64, out: &mut Vec<u8>) {
    write_envelope(out, Message::Ping, seq, t0_ns);
}

/// The answer to a ping: its `seq` and `t0_ns` echoed, `t1_ns` when it arrived and `t2_ns`
/// (the envelope's stamp) when the answer left, in the answering host's clock.
pub fn encode_pong(ping: &Envelope, t1_ns: u64, t2_ns: u64, out: &mut Vec<u8>) {
    write_envelope(out, Message::Pong, ping.seq, t2_ns);
    out.put_u64(ping.t_ns);
    out.put_u64(t1_ns);
}

/// A ping's envelope.
pub fn decode_ping(bytes: &[u8]) -> Result<Envelope, DecodeError> {
    let (envelope, r) = body(bytes, Message::Ping)?;
    r.end()?;
    Ok(envelope)
}

/// An answer: `(seq, t0_ns, t1_ns, t2_ns)`.
pub fn decode_pong(bytes: &[u8]) -> Result<(u64, u64, u64, u64), DecodeError> {
    let (envelope, mut r) = body(bytes, Message::Pong)?;
    let t0_ns = r.u64("t0_ns")?;
    let t1_ns = r.u64("t1_ns")?;
    r.end()?;
    Ok((envelope.seq, t0_ns, t1_ns, envelope.t_ns))
}

// ---- frame ack ---------------------------------------------------------------------------

/// The policy host has the stereo pair whose link seq is `stereo_seq` (republished, or refused:
/// either way the robot may send the next). `seq` is the ack stream's own link seq.
pub fn encode_frame_ack(seq: u64, stereo_seq: u64, t_ns: u64, out: &mut Vec<u8>) {
    write_envelope(out, Message::FrameAck, seq, t_ns);
    out.put_u64(stereo_seq);
}

/// An ack's stereo seq.
pub fn decode_frame_ack(bytes: &[u8]) -> Result<u64, DecodeError> {
    let (_, mut r) = body(bytes, Message::FrameAck)?;
    let stereo_seq = r.u64("stereo_seq")?;
    r.end()?;
    Ok(stereo_seq)
}

#[cfg(test)]
mod tests;
