//! Every payload type crosses a process boundary intact: the test fills every byte after the
//! header with a pattern, a peer process echoes the sample back, and every byte must match.

use eatr_shm_schema::ipc::{cleanup_domain, HasHeader, Ipc, IpcOptions};
use eatr_shm_schema::services::Qos;
use eatr_shm_schema::*;
use eatr_tests::{bin_path, wait_for};
use std::process::{Command, Stdio};
use std::time::Duration;

const HEADER_BYTES: usize = std::mem::size_of::<SampleHeader>();

fn bytes_of<P>(value: &P) -> &[u8] {
    // SAFETY: every payload is plain data without padding (layout asserted in the schema).
    unsafe {
        std::slice::from_raw_parts((value as *const P).cast::<u8>(), std::mem::size_of::<P>())
    }
}

fn pattern(i: usize, seed: u8) -> u8 {
    (i.wrapping_mul(31) as u8) ^ seed ^ ((i >> 8) as u8)
}

fn round_trip<P>(type_name: &str, seed: u8)
where
    P: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + ZeroValid + HasHeader + 'static,
{
    let options = IpcOptions::isolated_for_test(&format!("rt-{}", type_name.to_lowercase()));
    {
        let ipc =
            Ipc::with_node_name(&options, &format!("{}.test", options.service_prefix)).unwrap();
        let prefix = &options.service_prefix;
        let mut publisher = ipc
            .publisher_on::<P>(&format!("{prefix}/roundtrip/{type_name}"), Qos::LATEST)
            .unwrap();
        let mut echo = ipc
            .subscriber_on::<P>(&format!("{prefix}/echo/{type_name}"), Qos::LATEST)
            .unwrap();
        let mut peer = Command::new(bin_path("eatr-test-peer"))
            .args([prefix.as_str(), options.iceoryx2_prefix.as_str(), type_name])
            .stdin(Stdio::piped())
            .spawn()
            .unwrap();

        let t_ns = 0x0123_4567_89ab_cdef;
        let fill = |payload: &mut P| {
            // SAFETY: P is plain data; every byte pattern of its fields is a valid value.
            let bytes = unsafe {
                std::slice::from_raw_parts_mut(
                    (payload as *mut P).cast::<u8>(),
                    std::mem::size_of::<P>(),
                )
            };
            for (i, b) in bytes.iter_mut().enumerate().skip(HEADER_BYTES) {
                *b = pattern(i, seed);
            }
        };
        // Resend until the peer has connected and echoed: history reaches late joiners only
        // when the publisher sends again.
        let echoed = wait_for(Duration::from_secs(20), || {
            publisher.send_with(t_ns, fill).unwrap();
            let mut found = None;
            echo.for_each(|sample| {
                let bytes = bytes_of(sample);
                let matches = bytes[HEADER_BYTES..]
                    .iter()
                    .enumerate()
                    .all(|(i, &b)| b == pattern(i + HEADER_BYTES, seed));
                found = Some((matches, *sample.header()));
            })
            .unwrap();
            found
        });
        drop(peer.stdin.take());
        let status = peer.wait().unwrap();
        let (matches, header) =
            echoed.unwrap_or_else(|| panic!("{type_name}: no echo within 20 s"));
        assert!(matches, "{type_name}: payload bytes changed on the way");
        assert_eq!(header.schema_version, SCHEMA_VERSION);
        assert_eq!(header.t_ns, t_ns, "{type_name}: t_ns changed");
        assert!(header.seq >= 1);
        assert!(status.success(), "peer exited with {status}");
    }
    cleanup_domain(&options).unwrap();
    assert!(eatr_shm_schema::ipc::shm_entries(&options).is_empty());
}

#[test]
fn stereo_frame() {
    round_trip::<StereoFrame>("StereoFrame", 1);
}

#[test]
fn proprio_state() {
    round_trip::<ProprioState>("ProprioState", 2);
}

#[test]
fn action_chunk() {
    round_trip::<ActionChunk>("ActionChunk", 3);
}

#[test]
fn joint_command() {
    round_trip::<JointCommand>("JointCommand", 4);
}

#[test]
fn executor_state() {
    round_trip::<ExecutorState>("ExecutorState", 5);
}

#[test]
fn task_instruction() {
    round_trip::<TaskInstruction>("TaskInstruction", 6);
}

#[test]
fn control_request() {
    round_trip::<ControlRequest>("ControlRequest", 7);
}

#[test]
fn control_response() {
    round_trip::<ControlResponse>("ControlResponse", 8);
}

#[test]
fn executor_health() {
    round_trip::<health::ExecutorHealth>("ExecutorHealth", 9);
}

#[test]
fn proprio_health() {
    round_trip::<health::ProprioHealth>("ProprioHealth", 11);
}

#[test]
fn capture_health() {
    round_trip::<health::CaptureHealth>("CaptureHealth", 12);
}

#[test]
fn sim_can_batch() {
    round_trip::<SimCanBatch>("SimCanBatch", 10);
}
