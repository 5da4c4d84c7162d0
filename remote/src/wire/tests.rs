use super::*;
use eatr_shm_schema::ZeroValid;
use proptest::prelude::*;

const OFFSET_NS: i64 = 2_500_000;

fn clock() -> ClockMap {
    ClockMap::from_offset_ns(OFFSET_NS)
}

fn local(peer_t_ns: u64) -> u64 {
    (peer_t_ns as i64 - OFFSET_NS) as u64
}

fn proprio() -> Box<ProprioState> {
    let mut s = ProprioState::zeroed_box();
    s.header = SampleHeader::new(11, 50_000_000);
    s.n_joints = 33;
    s.n_buses = 2;
    s.valid_mask = (1 << 33) - 1;
    s.held_mask = 1 << 4;
    s.hold_since_ns = 40_000_000;
    s.base_quat_wxyz = [1.0, 0.0, 0.0, 0.0];
    s.imu_age_us = 900;
    s.imu_valid = 1;
    for j in 0..33 {
        s.q_rad[j] = j as f32 * 0.01 - 0.1;
        s.dq_rad_s[j] = -(j as f32) * 0.002;
        s.tau_nm[j] = j as f32 * 0.5;
        s.joint_age_us[j] = 100 + j as u32;
    }
    s.buses[1].frames_rx = 123_456;
    s.buses[1].load_permille = 412;
    s
}

fn executor() -> Box<ExecutorState> {
    let mut s = ExecutorState::zeroed_box();
    s.header = SampleHeader::new(900, 70_000_000);
    s.tick = 1234;
    s.tick_period_ns = 100_000_000;
    s.last_chunk_obs_tick = 1230;
    s.last_chunk_seq = 88;
    s.epoch = 3;
    s.mode = Mode::Running.into();
    s.buffer_depth_ticks = 26;
    s
}

fn chunk() -> Box<ActionChunk> {
    let mut c = ActionChunk::zeroed_box();
    c.header = SampleHeader::new(41, 90_000_000);
    c.obs_tick = 1234;
    c.t_obs_ns = 80_000_000;
    c.t_ready_ns = 89_000_000;
    c.frame_seq = 77;
    c.state_seq = 11;
    c.epoch = 3;
    c.instruction_id = 2;
    c.horizon = 30;
    c.dof = 33;
    c.model_id[..4].copy_from_slice(b"eatr");
    for k in 0..30 {
        for j in 0..33 {
            c.targets_rad[k][j] = (k * 33 + j) as f32 * 1e-3;
        }
    }
    c
}

fn instruction() -> Box<TaskInstruction> {
    let mut i = TaskInstruction::zeroed_box();
    i.header = SampleHeader::new(5, 60_000_000);
    i.epoch = 3;
    i.id = 2;
    i.set_text("put the bottle in the blue basket — bitte");
    i
}

fn stereo(width: u32, height: u32) -> Box<StereoFrame> {
    let mut f = StereoFrame::zeroed_box();
    f.header = SampleHeader::new(77, 75_000_000);
    f.set_size(width, height).unwrap();
    f.left_t_ns = 74_000_000;
    f.right_t_ns = 75_000_000;
    f.dropped_frames = 2;
    let (l, r) = f.views_mut();
    for (i, (a, b)) in l.iter_mut().zip(r.iter_mut()).enumerate() {
        *a = (i % 251) as u8;
        *b = ((i / 3) % 199) as u8;
    }
    f
}

#[test]
fn every_message_comes_back_with_its_stamps_in_the_local_clock() {
    let mut bytes = Vec::new();

    let sent = proprio();
    encode_proprio(&sent, 11, &mut bytes);
    let sample_bytes = std::mem::size_of::<ProprioState>();
    assert!(
        bytes.len() * 2 < sample_bytes,
        "{} bytes for 33 joints, {sample_bytes} in a sample",
        bytes.len()
    );
    let mut got = ProprioState::zeroed_box();
    got.q_rad[40] = 9.0; // beyond n_joints: cleared, not kept from an older state
    decode_proprio(&bytes, &clock(), &mut got).unwrap();
    let mut want = sent.boxed_copy();
    want.header.t_ns = local(sent.header.t_ns);
    want.hold_since_ns = local(sent.hold_since_ns);
    assert_eq!(*got, *want);

    let sent = executor();
    encode_executor(&sent, 900, &mut bytes);
    let mut got = ExecutorState::zeroed_box();
    decode_executor(&bytes, &clock(), &mut got).unwrap();
    let mut want = *sent;
    want.header.t_ns = local(sent.header.t_ns);
    assert_eq!(*got, want);

    let sent = chunk();
    encode_chunk(&sent, 41, &mut bytes);
    let mut got = ActionChunk::zeroed_box();
    decode_chunk(&bytes, &clock(), &mut got).unwrap();
    let mut want = sent.boxed_copy();
    want.header.t_ns = local(sent.header.t_ns);
    want.t_obs_ns = local(sent.t_obs_ns);
    want.t_ready_ns = local(sent.t_ready_ns);
    assert_eq!(*got, *want);

    let sent = instruction();
    encode_instruction(&sent, 5, &mut bytes);
    let mut got = TaskInstruction::zeroed_box();
    decode_instruction(&bytes, &clock(), &mut got).unwrap();
    assert_eq!(got.text(), sent.text());
    assert_eq!((got.id, got.epoch, got.header.seq), (2, 3, 5));
    assert_eq!(got.header.t_ns, local(sent.header.t_ns));

    let ping_at = 1_000_000;
    encode_ping(9, ping_at, &mut bytes);
    let ping = decode_ping(&bytes).unwrap();
    assert_eq!((ping.seq, ping.t_ns), (9, ping_at));
    encode_pong(&ping, 3_000_000, 3_100_000, &mut bytes);
    assert_eq!(
        decode_pong(&bytes).unwrap(),
        (9, ping_at, 3_000_000, 3_100_000)
    );

    encode_frame_ack(4, 77, 5_000, &mut bytes);
    assert_eq!(decode_frame_ack(&bytes).unwrap(), 77);
    assert_eq!(read_envelope(&bytes).unwrap().0.seq, 4);
}

#[test]
fn a_stereo_pair_comes_back_exact_lossless_and_close_as_jpeg() {
    let sent = stereo(64, 48);
    let mut bytes = Vec::new();
    for codec in [
        ViewCodec::Raw,
        ViewCodec::Png,
        ViewCodec::Jpeg { quality: 95 },
    ] {
        encode_stereo(&sent, codec, 77, &mut bytes).unwrap();
        let mut got = StereoFrame::zeroed_box();
        assert_eq!(decode_stereo(&bytes, &clock(), &mut got).unwrap(), codec);
        assert_eq!((got.width_px, got.height_px), (64, 48));
        assert_eq!(got.header.seq, 77);
        assert_eq!(got.header.t_ns, local(sent.header.t_ns));
        assert_eq!(
            (got.left_t_ns, got.right_t_ns),
            (local(74_000_000), local(75_000_000))
        );
        assert_eq!(got.dropped_frames, 2);
        if codec == ViewCodec::Raw || codec == ViewCodec::Png {
            assert_eq!(got.left(), sent.left());
            assert_eq!(got.right(), sent.right());
        } else {
            // The test pattern is noise-like, JPEG's worst case: close on average only.
            let mean = |a: &[u8], b: &[u8]| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| f64::from(x.abs_diff(*y)))
                    .sum::<f64>()
                    / a.len() as f64
            };
            assert!(mean(got.left(), sent.left()) < 12.0);
            assert!(mean(got.right(), sent.right()) < 12.0);
        }
    }
    let mut big = stereo(8, 8);
    big.width_px = 641;
    assert!(matches!(
        encode_stereo(&big, ViewCodec::Raw, 1, &mut bytes),
        Err(EncodeError::Size { .. })
    ));
}

/// Every message of every kind, cut at every length, is refused with an error.
#[test]
fn every_truncation_is_an_error_not_a_panic() {
    let mut messages = Vec::new();
    let mut b = Vec::new();
    encode_proprio(&proprio(), 1, &mut b);
    messages.push(b.clone());
    encode_executor(&executor(), 1, &mut b);
    messages.push(b.clone());
    encode_chunk(&chunk(), 1, &mut b);
    messages.push(b.clone());
    encode_instruction(&instruction(), 1, &mut b);
    messages.push(b.clone());
    encode_stereo(&stereo(16, 8), ViewCodec::Png, 1, &mut b).unwrap();
    messages.push(b.clone());
    encode_ping(1, 2, &mut b);
    let ping = decode_ping(&b).unwrap();
    encode_pong(&ping, 3, 4, &mut b);
    messages.push(b.clone());
    encode_frame_ack(1, 2, 3, &mut b);
    messages.push(b.clone());
    let mut sinks = Sinks::new();
    for message in &messages {
        assert!(sinks.decode(message).is_ok());
        for cut in 0..message.len() {
            assert!(
                sinks.decode(&message[..cut]).is_err(),
                "cut at {cut} of {}",
                message.len()
            );
        }
        let mut longer = message.clone();
        longer.push(0);
        assert!(matches!(
            sinks.decode(&longer),
            Err(DecodeError::Trailing { .. }) | Err(DecodeError::View { .. })
        ));
    }
}

#[test]
fn bad_envelopes_and_out_of_range_fields_are_named() {
    let mut b = Vec::new();
    encode_executor(&executor(), 1, &mut b);
    let mut s = ExecutorState::zeroed_box();
    let c = ClockMap::SAME_CLOCK;

    let mut bad = b.clone();
    bad[0] = b'X';
    assert!(matches!(
        decode_executor(&bad, &c, &mut s),
        Err(DecodeError::Magic { .. })
    ));
    let mut bad = b.clone();
    bad[4] = 2;
    let err = decode_executor(&bad, &c, &mut s).unwrap_err();
    assert!(err.to_string().contains("same eatr release"), "{err}");
    let mut bad = b.clone();
    bad[6] = 99;
    assert_eq!(
        decode_executor(&bad, &c, &mut s),
        Err(DecodeError::Kind { got: 99 })
    );
    let mut bad = b.clone();
    bad[8] ^= 0xff;
    assert!(matches!(
        decode_executor(&bad, &c, &mut s),
        Err(DecodeError::Schema { .. })
    ));
    assert!(matches!(
        decode_proprio(&b, &c, &mut ProprioState::zeroed_box()),
        Err(DecodeError::WrongKind {
            got: "executor",
            expected: "proprio"
        })
    ));
    // tick_period_ns = 0 would divide by zero in the policy's obs_tick.
    let mut bad = b.clone();
    bad[ENVELOPE_BYTES + 8..ENVELOPE_BYTES + 16].fill(0);
    let err = decode_executor(&bad, &c, &mut s).unwrap_err();
    assert_eq!(
        err.to_string(),
        "executor: tick_period_ns = 0 is outside 1..=1000000000"
    );

    // A chunk with a NaN target, or more rows than a chunk holds, leaves the sample as it was.
    encode_chunk(&chunk(), 1, &mut b);
    let mut got = ActionChunk::zeroed_box();
    let targets_at = b.len() - 30 * 33 * 4;
    let mut bad = b.clone();
    bad[targets_at + 4 * 100..targets_at + 4 * 101].copy_from_slice(&f32::NAN.to_le_bytes());
    let err = decode_chunk(&bad, &c, &mut got).unwrap_err();
    assert_eq!(
        err.to_string(),
        "chunk: targets_rad = NaN is outside finite numbers"
    );
    assert_eq!(*got, *ActionChunk::zeroed_box());
    let horizon_at = targets_at - 32 - 8;
    let mut bad = b.clone();
    bad[horizon_at..horizon_at + 4].copy_from_slice(&65u32.to_le_bytes());
    let err = decode_chunk(&bad, &c, &mut got).unwrap_err();
    assert_eq!(err.to_string(), "chunk: horizon = 65 is outside 0..=64");

    encode_proprio(&proprio(), 1, &mut b);
    let mut bad = b.clone();
    bad[ENVELOPE_BYTES..ENVELOPE_BYTES + 4].copy_from_slice(&1000u32.to_le_bytes());
    let err = decode_proprio(&bad, &c, &mut ProprioState::zeroed_box()).unwrap_err();
    assert_eq!(
        err.to_string(),
        "proprio: n_joints = 1000 is outside 0..=64"
    );

    // A view length beyond any view is refused before it is read.
    encode_stereo(&stereo(16, 8), ViewCodec::Raw, 1, &mut b).unwrap();
    let len_at = ENVELOPE_BYTES + 4 + 4 + 4 + 24;
    let mut bad = b.clone();
    bad[len_at..len_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let err = decode_stereo(&bad, &c, &mut StereoFrame::zeroed_box()).unwrap_err();
    assert!(
        err.to_string()
            .starts_with("stereo: left view length = 4294967295 is outside"),
        "{err}"
    );
    let mut bad = b.clone();
    bad[ENVELOPE_BYTES..ENVELOPE_BYTES + 4].copy_from_slice(&0u32.to_le_bytes());
    let err = decode_stereo(&bad, &c, &mut StereoFrame::zeroed_box()).unwrap_err();
    assert_eq!(err.to_string(), "stereo: width_px = 0 is outside 1..=640");

    encode_instruction(&instruction(), 1, &mut b);
    let mut bad = b.clone();
    let text_at = ENVELOPE_BYTES + 12;
    bad[text_at] = 0xff;
    let err = decode_instruction(&bad, &c, &mut TaskInstruction::zeroed_box()).unwrap_err();
    assert!(err.to_string().contains("UTF-8"), "{err}");
}

/// One sample of each kind to decode into, as the role keeps them.
struct Sinks {
    frame: Box<StereoFrame>,
    proprio: Box<ProprioState>,
    executor: Box<ExecutorState>,
    instruction: Box<TaskInstruction>,
    chunk: Box<ActionChunk>,
}

impl Sinks {
    fn new() -> Self {
        Self {
            frame: StereoFrame::zeroed_box(),
            proprio: ProprioState::zeroed_box(),
            executor: ExecutorState::zeroed_box(),
            instruction: TaskInstruction::zeroed_box(),
            chunk: ActionChunk::zeroed_box(),
        }
    }

    fn decode(&mut self, bytes: &[u8]) -> Result<(), DecodeError> {
        let c = ClockMap::from_offset_ns(-7);
        match peek(bytes)? {
            Message::Stereo => decode_stereo(bytes, &c, &mut self.frame).map(|_| ()),
            Message::Proprio => decode_proprio(bytes, &c, &mut self.proprio),
            Message::Executor => decode_executor(bytes, &c, &mut self.executor),
            Message::Instruction => decode_instruction(bytes, &c, &mut self.instruction),
            Message::Chunk => decode_chunk(bytes, &c, &mut self.chunk),
            Message::Ping => decode_ping(bytes).map(|_| ()),
            Message::Pong => decode_pong(bytes).map(|_| ()),
            Message::FrameAck => decode_frame_ack(bytes).map(|_| ()),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Any bytes after a valid envelope of any kind: an error or a message, never a panic.
    #[test]
    fn arbitrary_bodies_never_panic(kind in 1u8..=8, body in proptest::collection::vec(any::<u8>(), 0..4096)) {
        let mut bytes = Vec::new();
        write_envelope(&mut bytes, Message::from_code(kind).unwrap(), 1, 2);
        bytes.extend_from_slice(&body);
        let _ = Sinks::new().decode(&bytes);
    }

    /// A valid message with one byte changed: an error or a message, never a panic, and a
    /// chunk that decodes has only finite targets within its capacity.
    #[test]
    fn flipped_bytes_never_panic(at in any::<prop::sample::Index>(), value in any::<u8>()) {
        let mut b = Vec::new();
        encode_chunk(&chunk(), 1, &mut b);
        let i = at.index(b.len());
        b[i] = value;
        let mut sinks = Sinks::new();
        if sinks.decode(&b).is_ok() {
            let c = &sinks.chunk;
            prop_assert!(c.rows() <= MAX_HORIZON);
            for k in 0..c.rows() {
                prop_assert!(c.row(k).iter().all(|v| v.is_finite()));
            }
        }
    }
}
