//! `remote`: the policy on another machine (docs/remote.md).
//!
//! On the robot (`remote.side = "robot"`, run by `eatrd up` instead of the policy) it forwards
//! what the policy reads — the newest stereo pair, proprioception, the executor's state and
//! the instruction — from iceoryx2 to Zenoh, and republishes the chunks that come back. On
//! the policy host (`side = "policy"`, where `eatrd up` runs only this role and the policy)
//! it does the reverse, so the unchanged policy role runs there on its own shared memory.
//!
//! Each cycle: **read** what arrived on the link (clock pings answered, pongs timed, samples
//! decoded straight into loaned samples in this host's clock and republished, the stale and
//! the malformed dropped and counted); **update** the link's state (a ping due, a peer gone
//! silent); **write** what is new locally to the link. The decisions — wire format, clock,
//! sequence gaps, the peer's state — are `eatr_remote`'s, tested without sockets.
//!
//! A lost link needs nothing here: no chunk reaches the executor, which drains its buffer and
//! holds as it does for a dead local policy; Zenoh retries the peer in the background and the
//! next chunk resumes it.

use eatr_remote::clock::ClockMap;
use eatr_remote::link::{Bandwidth, SeqTracker, Verdict};
use eatr_remote::peer::{LinkEvent, Peer, PeerSettings};
use eatr_remote::views::ViewCodec;
use eatr_remote::wire::{self, DecodeError, Message};
use eatr_rt_config::{RemoteSide, RemoteViews};
use eatr_shm_schema::health::{RemoteCounters, RemoteHealth};
use eatr_shm_schema::ipc::{monotonic_ns, Publisher, Subscriber};
use eatr_shm_schema::services::{
    ActionChunkTopic, ExecutorStateTopic, ProprioStateTopic, StereoFrameTopic, TaskInstructionTopic,
};
use eatr_shm_schema::{
    ActionChunk, ExecutorState, ProprioState, RoleState, StereoFrame, TaskInstruction, ZeroValid,
};

use std::sync::atomic::Ordering;

use crate::runtime::{self, report_latency, Cycle, Outputs, Pace, Role, RoleContext, RoleError};
use crate::timing::LatencyStats;

pub mod tls_refusals;
mod zenoh_link;
pub use zenoh_link::{
    key, zenoh_config, zenoh_on_one_thread, zenoh_runtime_setting, LinkError, Stream, ZenohLink,
    ONE_THREAD_ZENOH_RUNTIME,
};

/// The robot resends the instruction this often, so a policy host that restarted or
/// reconnected has it without waiting for the next one, in ns.
const INSTRUCTION_RESEND_NS: u64 = 1_000_000_000;
/// Malformed messages are logged at most this often (the count is in health), in ns.
const ERROR_LOG_PERIOD_NS: u64 = 5_000_000_000;
/// Round trips the clock estimate is taken over (~3 s at the default 10 Hz).
const CLOCK_WINDOW: usize = 32;
/// A stereo pair the policy host has not acknowledged this long is given up on (an ack lost,
/// a peer restarted) and the next one sent, in ns.
const FRAME_ACK_TIMEOUT_NS: u64 = 1_000_000_000;

pub fn run(ctx: RoleContext) -> Result<(), RoleError> {
    ctx.apply_rt();
    let remote = ctx.config.remote.clone();
    if remote.side == RemoteSide::Off {
        return Err(RoleError::Setup(
            "remote: remote.side is \"off\": set it to \"robot\" or \"policy\" (docs/remote.md)"
                .into(),
        ));
    }
    match zenoh_runtime_setting() {
        Ok(()) => tracing::info!(
            "remote: Zenoh on one thread (its TLS link races on two: eclipse-zenoh/zenoh#2557)"
        ),
        Err(setting) => tracing::warn!(
            "remote: ZENOH_RUNTIME is {setting}: with Zenoh's reader and writer on two threads \
             its TLS link can abort this role (eclipse-zenoh/zenoh#2557; docs/remote.md, \
             \"Known problems\"); unset it to run Zenoh on one thread"
        ),
    }
    let link = ZenohLink::open(&remote).map_err(|e| RoleError::Setup(e.to_string()))?;
    let mut role = RemoteRole::new(&ctx, link)?;
    tracing::info!(
        side = remote.side.as_str(),
        listen = ?remote.listen,
        connect = ?remote.connect,
        views = %role.codec,
        tls = remote.tls.is_some(),
        "remote: started"
    );
    runtime::run(
        &ctx,
        Pace::Periodic {
            rate_hz: remote.rate_hz,
        },
        &mut role,
    )
}

/// This host's iceoryx2 ports: what it forwards and what it republishes.
enum Ports {
    Robot {
        frames: Subscriber<StereoFrame>,
        proprio: Subscriber<ProprioState>,
        executor: Subscriber<ExecutorState>,
        instructions: Subscriber<TaskInstruction>,
        chunks_out: Publisher<ActionChunk>,
        /// The newest instruction, resent every [`INSTRUCTION_RESEND_NS`].
        instruction: Box<TaskInstruction>,
        have_instruction: bool,
        instruction_sent_ns: u64,
        /// The pair on the link (its link seq, when it was sent): the next waits for its ack,
        /// so however slow the link, the policy host gets the newest pair, never a queue of
        /// stale ones in this host's socket buffer.
        frame_in_flight: Option<(u64, u64)>,
        /// States go out at `remote.state_hz` at most: on a grid of this period, a cycle
        /// within half a loop period of its slot taking it (the loop's wake-ups jitter).
        state_period_ns: u64,
        state_slack_ns: u64,
        state_sent_ns: u64,
    },
    Policy {
        frames_out: Publisher<StereoFrame>,
        proprio_out: Publisher<ProprioState>,
        executor_out: Publisher<ExecutorState>,
        instructions_out: Publisher<TaskInstruction>,
        chunks: Subscriber<ActionChunk>,
    },
}

/// The link and what it counts.
struct Tx {
    link: ZenohLink,
    counters: RemoteCounters,
    sent: Bandwidth,
    received: Bandwidth,
    /// Messages delivered this cycle (forwarded or republished): the role's main output.
    delivered: u64,
    /// Messages encoded per stream, by [`Stream::index`]: the next one's `seq` is this + 1.
    encoded: [u64; Stream::ALL.len()],
}

impl Tx {
    /// The link sequence number of the next message of `stream`.
    fn next_seq(&mut self, stream: Stream) -> u64 {
        let count = &mut self.encoded[stream.index()];
        *count += 1;
        *count
    }

    /// Sends `bytes` on `stream`; whether the link took it.
    fn send(&mut self, stream: Stream, bytes: &[u8], now_ns: u64) -> bool {
        match self.link.send(stream, bytes) {
            Ok(()) => {
                self.counters.messages_sent += 1;
                self.counters.bytes_sent += bytes.len() as u64;
                self.sent.add(now_ns, bytes.len());
                if stream == Stream::Stereo {
                    self.counters.stereo_sent += 1;
                    self.counters.stereo_bytes_sent += bytes.len() as u64;
                }
                if !matches!(stream, Stream::Ping | Stream::Pong | Stream::FrameAck) {
                    self.delivered += 1;
                }
                true
            }
            Err(_) => {
                self.counters.send_errors += 1;
                false
            }
        }
    }
}

struct RemoteRole {
    side: RemoteSide,
    tx: Tx,
    peer: Peer,
    ports: Ports,
    codec: ViewCodec,
    /// Every message is encoded here (one buffer, reused: nothing allocated per message).
    buf: Vec<u8>,
    /// The peer's sequence numbers, per stream received.
    seqs: Vec<(Stream, SeqTracker)>,
    rtt: LatencyStats,
    /// Robot side: each republished chunk's observation (`t_obs_ns`, restamped) to now.
    obs_to_chunk: LatencyStats,
    errors_logged_ns: u64,
    errors_since_log: u64,
    endpoints: String,
    peer_timeout_ms: f64,
    /// TLS refusals already logged, and when.
    peers_refused_logged: u64,
    refusal_logged_ns: u64,
}

impl RemoteRole {
    fn new(ctx: &RoleContext, link: ZenohLink) -> Result<Self, RoleError> {
        let remote = &ctx.config.remote;
        let ipc = &ctx.ipc;
        let ports = match remote.side {
            RemoteSide::Policy => Ports::Policy {
                frames_out: ipc.publisher::<StereoFrameTopic>()?,
                proprio_out: ipc.publisher::<ProprioStateTopic>()?,
                executor_out: ipc.publisher::<ExecutorStateTopic>()?,
                instructions_out: ipc.publisher::<TaskInstructionTopic>()?,
                chunks: ipc.subscriber::<ActionChunkTopic>()?,
            },
            _ => Ports::Robot {
                frames: ipc.subscriber::<StereoFrameTopic>()?,
                proprio: ipc.subscriber::<ProprioStateTopic>()?,
                executor: ipc.subscriber::<ExecutorStateTopic>()?,
                instructions: ipc.subscriber::<TaskInstructionTopic>()?,
                chunks_out: ipc.publisher::<ActionChunkTopic>()?,
                instruction: TaskInstruction::zeroed_box(),
                have_instruction: false,
                instruction_sent_ns: 0,
                frame_in_flight: None,
                state_period_ns: (1e9 / remote.state_hz) as u64,
                state_slack_ns: (0.5e9 / remote.rate_hz) as u64,
                state_sent_ns: 0,
            },
        };
        let codec = match remote.views {
            RemoteViews::Jpeg => ViewCodec::Jpeg {
                quality: remote.jpeg_quality,
            },
            RemoteViews::Png => ViewCodec::Png,
            RemoteViews::Raw => ViewCodec::Raw,
        };
        let receives = zenoh_link::received_streams(remote.side);
        let endpoints = remote
            .listen
            .iter()
            .map(|e| format!("listen {e}"))
            .chain(remote.connect.iter().map(|e| format!("connect {e}")))
            .collect::<Vec<_>>()
            .join(", ");
        Ok(Self {
            side: remote.side,
            tx: Tx {
                link,
                counters: RemoteCounters::default(),
                sent: Bandwidth::default(),
                received: Bandwidth::default(),
                delivered: 0,
                encoded: [0; Stream::ALL.len()],
            },
            peer: Peer::new(PeerSettings {
                ping_period_ns: (1e9 / remote.ping_hz) as u64,
                timeout_ns: (remote.peer_timeout_ms * 1e6) as u64,
                clock_window: CLOCK_WINDOW,
            }),
            ports,
            codec,
            buf: Vec::with_capacity(1 << 20),
            seqs: receives
                .iter()
                .map(|&s| (s, SeqTracker::default()))
                .collect(),
            rtt: LatencyStats::default(),
            obs_to_chunk: LatencyStats::default(),
            errors_logged_ns: 0,
            errors_since_log: 0,
            endpoints,
            peer_timeout_ms: remote.peer_timeout_ms,
            peers_refused_logged: tls_refusals::refused(),
            refusal_logged_ns: 0,
        })
    }

    fn malformed(&mut self, stream: Stream, error: &DecodeError, now_ns: u64) {
        self.tx.counters.decode_errors += 1;
        self.errors_since_log += 1;
        if now_ns.saturating_sub(self.errors_logged_ns) >= ERROR_LOG_PERIOD_NS {
            tracing::warn!(
                stream = stream.as_str(),
                refused = self.errors_since_log,
                "remote: refused a malformed {} message: {error}",
                stream.as_str()
            );
            self.errors_logged_ns = now_ns;
            self.errors_since_log = 0;
        }
    }

    /// Whether a data message of `stream` with this envelope is to be republished.
    fn admit(&mut self, stream: Stream, seq: u64, t_ns: u64) -> bool {
        let verdict = match self.seqs.iter_mut().find(|(s, _)| *s == stream) {
            Some((_, seqs)) => seqs.take(seq, t_ns),
            None => return false,
        };
        match verdict {
            Verdict::Fresh => true,
            Verdict::Restarted => {
                self.tx.counters.peer_restarts += 1;
                tracing::info!(
                    stream = stream.as_str(),
                    "remote: the peer's {} samples start again from 1 (its writer restarted)",
                    stream.as_str()
                );
                true
            }
            Verdict::Stale => {
                self.tx.counters.messages_stale += 1;
                false
            }
            Verdict::Repeat => false,
        }
    }

    fn on_pong(&mut self, bytes: &[u8], received_ns: u64) {
        let (seq, t0, t1, t2) = match wire::decode_pong(bytes) {
            Ok(pong) => pong,
            Err(e) => return self.malformed(Stream::Pong, &e, received_ns),
        };
        match self.peer.on_pong(seq, t0, t1, t2, received_ns) {
            Ok(event) => {
                if let Some(estimate) = self.peer.estimate() {
                    self.rtt.record_ns(estimate.last_rtt_ns.max(0) as u64);
                }
                match event {
                    Some(LinkEvent::Up) => tracing::info!(
                        endpoints = %self.endpoints,
                        "remote: the peer answers"
                    ),
                    Some(LinkEvent::Reconnected) => tracing::info!(
                        endpoints = %self.endpoints,
                        "remote: the peer answers again"
                    ),
                    _ => {}
                }
            }
            // A late answer to a ping already given up on: not an error of the peer.
            Err(eatr_remote::peer::PongError::Unknown { .. }) => {}
            Err(e) => tracing::debug!("remote: pong not used: {e}"),
        }
    }

    /// Decodes a data message of the peer into a loaned sample and publishes it.
    fn republish(
        &mut self,
        stream: Stream,
        bytes: &[u8],
        clock: &ClockMap,
    ) -> Result<(), DecodeError> {
        let sent = match (&mut self.ports, stream) {
            (Ports::Policy { frames_out, .. }, Stream::Stereo) => {
                // Timestamp and header come from the message (the publisher keeps t_ns).
                frames_out.send_if(0, |f| wire::decode_stereo(bytes, clock, f).map(|_| ()))
            }
            (Ports::Policy { proprio_out, .. }, Stream::Proprio) => {
                proprio_out.send_if(0, |s| wire::decode_proprio(bytes, clock, s))
            }
            (Ports::Policy { executor_out, .. }, Stream::Executor) => {
                executor_out.send_if(0, |s| wire::decode_executor(bytes, clock, s))
            }
            (
                Ports::Policy {
                    instructions_out, ..
                },
                Stream::Instruction,
            ) => instructions_out.send_if(0, |i| wire::decode_instruction(bytes, clock, i)),
            (Ports::Robot { chunks_out, .. }, Stream::Chunk) => {
                let mut t_obs_ns = 0;
                let sent = chunks_out.send_if(0, |c| {
                    wire::decode_chunk(bytes, clock, c)?;
                    t_obs_ns = c.t_obs_ns;
                    Ok(())
                });
                // What the link adds to the policy's own latency: the chunk is in the robot's
                // shared memory now (BENCHMARKS.md compares it with a local policy's).
                if matches!(sent, Ok(Ok(_))) && t_obs_ns != 0 {
                    self.obs_to_chunk
                        .record_ns(monotonic_ns().saturating_sub(t_obs_ns));
                }
                sent
            }
            _ => return Ok(()),
        };
        match sent {
            Ok(Ok(_)) => {
                self.tx.delivered += 1;
                Ok(())
            }
            Ok(Err(e)) => Err(e),
            Err(e) => {
                self.tx.counters.send_errors += 1;
                tracing::debug!("remote: {e}");
                Ok(())
            }
        }
    }

    fn on_data(&mut self, stream: Stream, bytes: &[u8], now_ns: u64) {
        let envelope = match wire::read_envelope(bytes) {
            Ok((envelope, _)) => envelope,
            Err(e) => return self.malformed(stream, &e, now_ns),
        };
        let expected = match stream {
            Stream::Stereo => Message::Stereo,
            Stream::Proprio => Message::Proprio,
            Stream::Executor => Message::Executor,
            Stream::Instruction => Message::Instruction,
            Stream::FrameAck => Message::FrameAck,
            _ => Message::Chunk,
        };
        if envelope.message != expected {
            let e = DecodeError::WrongKind {
                got: envelope.message.as_str(),
                expected: expected.as_str(),
            };
            return self.malformed(stream, &e, now_ns);
        }
        if !self.admit(stream, envelope.seq, envelope.t_ns) {
            return;
        }
        match stream {
            Stream::FrameAck => return self.on_frame_ack(bytes, now_ns),
            // Acked whether it can be republished or not: the ack only says it left the link.
            Stream::Stereo => self.ack_frame(envelope.seq, now_ns),
            _ => {}
        }
        let Some(clock) = self.peer.clock() else {
            // Its stamps cannot be compared with ours yet: the policy would misjudge ages.
            self.tx.counters.held_for_clock += 1;
            return;
        };
        if let Err(e) = self.republish(stream, bytes, &clock) {
            self.malformed(stream, &e, now_ns);
        }
    }

    /// Policy host: the pair of link seq `stereo_seq` has arrived.
    fn ack_frame(&mut self, stereo_seq: u64, now_ns: u64) {
        let seq = self.tx.next_seq(Stream::FrameAck);
        wire::encode_frame_ack(seq, stereo_seq, now_ns, &mut self.buf);
        self.tx.send(Stream::FrameAck, &self.buf, now_ns);
    }

    /// Robot: the policy host has a pair; if it is the one in flight, the next may go.
    fn on_frame_ack(&mut self, bytes: &[u8], now_ns: u64) {
        match wire::decode_frame_ack(bytes) {
            Ok(acked) => {
                if let Ports::Robot {
                    frame_in_flight, ..
                } = &mut self.ports
                {
                    if frame_in_flight.is_some_and(|(seq, _)| seq <= acked) {
                        *frame_in_flight = None;
                    }
                }
            }
            Err(e) => self.malformed(Stream::FrameAck, &e, now_ns),
        }
    }

    /// Robot: the newest local samples to the link, each encoded and sent before the next.
    fn forward_observations(&mut self, now_ns: u64) {
        let Ports::Robot {
            frames,
            proprio,
            executor,
            instructions,
            instruction,
            have_instruction,
            instruction_sent_ns,
            frame_in_flight,
            state_period_ns,
            state_slack_ns,
            state_sent_ns,
            ..
        } = &mut self.ports
        else {
            return;
        };
        let (codec, buf, tx) = (self.codec, &mut self.buf, &mut self.tx);
        if let Some((_, sent_ns)) = *frame_in_flight {
            if now_ns.saturating_sub(sent_ns) >= FRAME_ACK_TIMEOUT_NS {
                tx.counters.frame_ack_timeouts += 1;
                *frame_in_flight = None;
            }
        }
        // While a pair is in flight the newest waits in its subscriber (it keeps one).
        if frame_in_flight.is_none() {
            let seq = tx.encoded[Stream::Stereo.index()] + 1;
            match frames.with_latest(|f| wire::encode_stereo(f, codec, seq, buf)) {
                Ok(Some(Ok(()))) => {
                    tx.next_seq(Stream::Stereo);
                    if tx.send(Stream::Stereo, buf, now_ns) {
                        *frame_in_flight = Some((seq, now_ns));
                    }
                }
                Ok(Some(Err(e))) => tracing::debug!("remote: stereo frame not sent: {e}"),
                _ => {}
            }
        }
        let since_ns = now_ns.saturating_sub(*state_sent_ns);
        if since_ns + *state_slack_ns >= *state_period_ns {
            let seq = tx.encoded[Stream::Proprio.index()] + 1;
            if let Ok(Some(())) = proprio.with_latest(|s| wire::encode_proprio(s, seq, buf)) {
                tx.next_seq(Stream::Proprio);
                tx.send(Stream::Proprio, buf, now_ns);
                // On the period's grid, so a loop a little late does not lower the rate.
                *state_sent_ns = if since_ns < 2 * *state_period_ns {
                    *state_sent_ns + *state_period_ns
                } else {
                    now_ns
                };
            }
        }
        let seq = tx.encoded[Stream::Executor.index()] + 1;
        if let Ok(Some(())) = executor.with_latest(|s| wire::encode_executor(s, seq, buf)) {
            tx.next_seq(Stream::Executor);
            tx.send(Stream::Executor, buf, now_ns);
        }
        if let Ok(Some(())) = instructions.with_latest(|i| instruction.copy_from(i)) {
            *have_instruction = true;
            *instruction_sent_ns = 0;
            // A new instruction is a new message; its resends repeat its seq (the policy host
            // republishes it once).
            tx.next_seq(Stream::Instruction);
        }
        if *have_instruction && now_ns.saturating_sub(*instruction_sent_ns) >= INSTRUCTION_RESEND_NS
        {
            let seq = tx.encoded[Stream::Instruction.index()];
            wire::encode_instruction(instruction, seq, buf);
            tx.send(Stream::Instruction, buf, now_ns);
            *instruction_sent_ns = now_ns;
        }
    }

    /// Policy host: the newest chunk to the link.
    fn forward_chunks(&mut self, now_ns: u64) {
        let Ports::Policy { chunks, .. } = &mut self.ports else {
            return;
        };
        let (buf, tx) = (&mut self.buf, &mut self.tx);
        let seq = tx.encoded[Stream::Chunk.index()] + 1;
        if let Ok(Some(())) = chunks.with_latest(|c| wire::encode_chunk(c, seq, buf)) {
            tx.next_seq(Stream::Chunk);
            tx.send(Stream::Chunk, buf, now_ns);
        }
    }
}

impl Role for RemoteRole {
    type Health = RemoteHealth;

    fn name(&self) -> &'static str {
        "remote"
    }

    fn read(&mut self, cycle: &Cycle) -> Result<(), RoleError> {
        while let Some((bytes, received_ns)) = self.tx.link.pong() {
            self.tx.counters.messages_received += 1;
            self.tx.counters.bytes_received += bytes.len() as u64;
            self.on_pong(&bytes, received_ns);
        }
        if self.tx.link.ping_answers().take_peer_restarted() {
            tracing::info!("remote: the peer's remote role restarted: measuring its clock again");
            self.peer.peer_restarted();
            self.tx.counters.peer_restarts += 1;
        }
        for &stream in zenoh_link::received_streams(self.side) {
            while let Some(bytes) = self.tx.link.receive(stream) {
                let now_ns = monotonic_ns();
                self.tx.counters.messages_received += 1;
                self.tx.counters.bytes_received += bytes.len() as u64;
                self.tx.received.add(now_ns, bytes.len());
                self.on_data(stream, &bytes, cycle.now_ns);
            }
        }
        Ok(())
    }

    fn update(&mut self, cycle: &Cycle) {
        if self.peer.check(cycle.now_ns) == Some(LinkEvent::Lost) {
            tracing::warn!(
                endpoints = %self.endpoints,
                "remote: the peer has not answered for {} ms: link lost (the executor drains and holds without chunks)",
                self.peer_timeout_ms
            );
        }
        let refused = tls_refusals::refused();
        if refused > self.peers_refused_logged {
            // Once per burst: a peer dialling with a bad certificate retries every second.
            if cycle.now_ns.saturating_sub(self.refusal_logged_ns) >= ERROR_LOG_PERIOD_NS {
                tracing::warn!(
                    refused = refused - self.peers_refused_logged,
                    "remote: refused a peer's TLS handshake ({}): only a certificate that [remote.tls] root_ca_certificate signed gets in",
                    tls_refusals::last_reason()
                );
                self.peers_refused_logged = refused;
                self.refusal_logged_ns = cycle.now_ns;
            }
        }
    }

    fn write(&mut self, cycle: &Cycle, out: &mut Outputs) {
        let now_ns = monotonic_ns();
        if let Some((seq, t0)) = self.peer.ping_due(monotonic_ns()) {
            wire::encode_ping(seq, t0, &mut self.buf);
            self.tx.send(Stream::Ping, &self.buf, now_ns);
        }
        self.forward_observations(cycle.now_ns);
        self.forward_chunks(cycle.now_ns);
        if let Ports::Policy {
            instructions_out, ..
        } = &self.ports
        {
            // A policy that (re)started after the instruction came still gets it.
            let _ = instructions_out.update_connections();
        }
        for _ in 0..std::mem::take(&mut self.tx.delivered) {
            out.sent(now_ns);
        }
    }

    fn report(&self, h: &mut RemoteHealth) -> RoleState {
        let now_ns = monotonic_ns();
        let mut c = self.tx.counters;
        c.peer_up = u64::from(self.peer.is_up());
        c.link_losses = self.peer.losses();
        c.reconnects = self.peer.reconnects();
        c.clock_rejected = self.peer.clock_rejected();
        c.pings_sent = self.peer.pings_sent();
        c.pongs_received = self.peer.pongs();
        c.peers_refused = tls_refusals::refused();
        // Pings the answerer (on Zenoh's thread) could not read count as refused messages.
        c.decode_errors += self
            .tx
            .link
            .ping_answers()
            .malformed
            .load(Ordering::Relaxed);
        c.bytes_sent_per_s = self.tx.sent.bytes_per_s_at(now_ns) as u64;
        c.bytes_received_per_s = self.tx.received.bytes_per_s_at(now_ns) as u64;
        for (_, seqs) in &self.seqs {
            c.messages_lost += seqs.lost();
        }
        let estimate = self.peer.estimate();
        if let Some(e) = estimate {
            c.rtt_us = (e.last_rtt_ns / 1000) as u64;
            c.rtt_min_us = (e.rtt_ns / 1000) as u64;
            c.clock_offset_us = e.offset_ns / 1000;
        }
        c.obs_to_chunk_us_p50 = self.obs_to_chunk.quantile_us(0.5) as u64;
        c.obs_to_chunk_us_p99 = self.obs_to_chunk.quantile_us(0.99) as u64;
        h.counters = c;
        report_latency(&mut h.common, &self.rtt);
        let state = match (self.peer.is_up(), estimate) {
            (true, Some(e)) => format!(
                "peer up, rtt {:.1} ms, clock {:+.3} ms",
                e.last_rtt_ns as f64 / 1e6,
                e.offset_ns as f64 / 1e6
            ),
            (false, _) if self.peer.losses() > 0 => "peer LOST".to_string(),
            _ => "waiting for the peer".to_string(),
        };
        h.common.set_detail(&format!(
            "{} side, {state}; {}; out {:.0} KB/s, in {:.0} KB/s",
            self.side.as_str(),
            self.endpoints,
            c.bytes_sent_per_s as f64 / 1000.0,
            c.bytes_received_per_s as f64 / 1000.0,
        ));
        if self.peer.is_up() && estimate.is_some() {
            RoleState::Ok
        } else {
            RoleState::Degraded
        }
    }
}
