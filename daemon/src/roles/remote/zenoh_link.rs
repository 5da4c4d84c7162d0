//! The Zenoh side of the remote role: the session built from `[remote]`, one publisher per
//! stream this host sends and one subscriber per stream it receives.
//!
//! Key expressions are `<key_prefix>/remote/<stream>/<sender>`: `eatr/remote/stereo/robot`,
//! `eatr/remote/chunk/policy`, and for the clock `eatr/remote/ping/<pinger>` answered on
//! `eatr/remote/pong/<pinger>`. Subscribers keep only the newest few messages (Zenoh's ring
//! channel): a stereo pair that waits is replaced by the next one, never queued behind it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crossbeam::channel::{Receiver, TrySendError};
use eatr_remote::link::{SeqTracker, Verdict};
use eatr_remote::wire;
use eatr_rt_config::{RemoteConfig, RemoteSide};
use eatr_shm_schema::ipc::monotonic_ns;
use serde_json::{json, Value};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Wait;

/// Every Zenoh runtime (`app`, `acc`, `tx`, `rx`, `net`) on one worker thread, in RON as
/// Zenoh reads `ZENOH_RUNTIME`. Zenoh's TLS link reads and writes one rustls connection from
/// its `rx` and `tx` tasks through an `UnsafeCell` (eclipse-zenoh/zenoh#2557): on two threads
/// the polls race and the role aborts, on one they take turns, each poll leaving the
/// connection whole. The link carries ~1 MB/s at most, which one thread serves.
pub const ONE_THREAD_ZENOH_RUNTIME: &str = "(app: (worker_threads: 1), acc: (handover: app), \
     tx: (handover: app), rx: (handover: app), net: (handover: app))";

/// Sets `ZENOH_RUNTIME` to [`ONE_THREAD_ZENOH_RUNTIME`] unless the environment sets it.
/// Call it first thing in `main`, before any thread exists: the environment is process-wide
/// and Zenoh reads it once, at its first use.
pub fn zenoh_on_one_thread() {
    if std::env::var_os(ZENOH_RUNTIME_ENV).is_none() {
        std::env::set_var(ZENOH_RUNTIME_ENV, ONE_THREAD_ZENOH_RUNTIME);
    }
}

/// Whether Zenoh's runtimes are [`ONE_THREAD_ZENOH_RUNTIME`] (`Err` with the environment's
/// own setting otherwise).
pub fn zenoh_runtime_setting() -> Result<(), String> {
    match std::env::var(ZENOH_RUNTIME_ENV) {
        Ok(value) if value == ONE_THREAD_ZENOH_RUNTIME => Ok(()),
        Ok(value) => Err(value),
        Err(_) => Err("(Zenoh's default: several threads)".to_string()),
    }
}

/// The environment variable Zenoh reads its runtimes' threads from.
pub const ZENOH_RUNTIME_ENV: &str = "ZENOH_RUNTIME";

/// One kind of message on the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Stereo,
    Proprio,
    Executor,
    Instruction,
    Chunk,
    Ping,
    Pong,
    FrameAck,
}

impl Stream {
    pub const ALL: [Stream; 8] = [
        Stream::Stereo,
        Stream::Proprio,
        Stream::Executor,
        Stream::Instruction,
        Stream::Chunk,
        Stream::Ping,
        Stream::Pong,
        Stream::FrameAck,
    ];

    /// Its index in [`Stream::ALL`].
    pub fn index(&self) -> usize {
        *self as usize
    }

    pub fn as_str(&self) -> &'static str {
        match self {
            Stream::Stereo => "stereo",
            Stream::Proprio => "proprio",
            Stream::Executor => "executor",
            Stream::Instruction => "instruction",
            Stream::Chunk => "chunk",
            Stream::Ping => "ping",
            Stream::Pong => "pong",
            Stream::FrameAck => "frame_ack",
        }
    }

    /// Messages a subscriber keeps unread: the newest pair only; a few of the small ones, so a
    /// loop that came late still sees each state in order.
    fn ring(&self) -> usize {
        match self {
            Stream::Stereo => 1,
            Stream::Chunk | Stream::FrameAck => 2,
            Stream::Proprio | Stream::Executor | Stream::Instruction => 8,
            Stream::Ping | Stream::Pong => 8,
        }
    }

    fn priority(&self) -> Priority {
        match self {
            // Chunks and the clock decide whether the robot moves: ahead of the pixels.
            Stream::Chunk | Stream::Ping | Stream::Pong | Stream::FrameAck => Priority::RealTime,
            Stream::Proprio | Stream::Executor | Stream::Instruction => Priority::InteractiveHigh,
            Stream::Stereo => Priority::DataHigh,
        }
    }
}

/// The data streams `side` receives, in the order a cycle reads them (the executor's state
/// first: the policy's gate needs the newest one beside the newest state and frame).
pub fn received_streams(side: RemoteSide) -> &'static [Stream] {
    match side {
        RemoteSide::Policy => &[
            Stream::Executor,
            Stream::Proprio,
            Stream::Instruction,
            Stream::Stereo,
        ],
        // The acks pace the pairs: one in flight at a time.
        _ => &[Stream::Chunk, Stream::FrameAck],
    }
}

/// The data streams `side` sends.
pub fn sent_streams(side: RemoteSide) -> &'static [Stream] {
    received_streams(match side {
        RemoteSide::Policy => RemoteSide::Robot,
        _ => RemoteSide::Policy,
    })
}

fn other(side: RemoteSide) -> &'static str {
    match side {
        RemoteSide::Robot => "policy",
        _ => "robot",
    }
}

/// The key of `stream` as sent by `sender` (for pongs: answering `sender`'s pings).
pub fn key(prefix: &str, stream: Stream, sender: &str) -> String {
    format!("{prefix}/remote/{}/{sender}", stream.as_str())
}

/// The Zenoh configuration of `[remote]`, as JSON: a peer that listens and connects only
/// where the config says (no multicast or gossip scouting, no default listener), retries its
/// peer every second, and with `[remote.tls]` authenticates both ends (mutual TLS).
pub fn zenoh_config(remote: &RemoteConfig) -> Value {
    let mut config = json!({
        "mode": "peer",
        "listen": { "endpoints": remote.listen },
        "connect": {
            "endpoints": remote.connect,
            // Never give up, retry in the background: a policy host that is not up yet, or
            // a link that went down, is tried again without restarting anything.
            "timeout_ms": -1,
            "exit_on_failure": false,
            "retry": { "period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2.0 },
        },
        "scouting": {
            "multicast": { "enabled": false },
            // Gossip between the two linked peers only (it de-duplicates data on the link);
            // never connecting to a locator it hears of.
            "gossip": { "enabled": true, "multihop": false, "autoconnect": { "peer": [] } },
        },
        "adminspace": { "enabled": false },
    });
    if let Some(tls) = &remote.tls {
        let path = |p: &std::path::Path| p.display().to_string();
        config["transport"] = json!({ "link": { "tls": {
            "root_ca_certificate": path(&tls.root_ca_certificate),
            "listen_certificate": path(&tls.certificate),
            "listen_private_key": path(&tls.private_key),
            "connect_certificate": path(&tls.certificate),
            "connect_private_key": path(&tls.private_key),
            "enable_mtls": true,
            "verify_name_on_connect": true,
        }}});
    }
    config
}

/// Why the link could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("remote: the Zenoh configuration built from [remote] was refused: {0}")]
    Config(String),
    #[error(
        "remote: cannot open the Zenoh session (listen {listen:?}, connect {connect:?}): {reason}"
    )]
    Open {
        listen: Vec<String>,
        connect: Vec<String>,
        reason: String,
    },
    #[error("remote: cannot declare {key}: {reason}")]
    Declare { key: String, reason: String },
}

/// What the ping answerer (on Zenoh's own thread) counts for the loop.
#[derive(Debug, Default)]
pub struct PingAnswers {
    pub malformed: AtomicU64,
    /// The peer's pings started again from 1: another remote role, maybe another clock.
    peer_restarted: AtomicBool,
    seqs: Mutex<SeqTracker>,
}

impl PingAnswers {
    /// Whether the peer restarted since the last call.
    pub fn take_peer_restarted(&self) -> bool {
        self.peer_restarted.swap(false, Ordering::Relaxed)
    }
}

/// Pongs kept until the loop reads them.
const PONG_QUEUE: usize = 16;

/// A publisher of `stream` on `key`.
fn publisher(
    session: &zenoh::Session,
    stream: Stream,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, LinkError> {
    session
        .declare_publisher(key.clone())
        // A message the link cannot take now is dropped, never waited for: the next one is
        // newer, and the loop must not block on the network.
        .congestion_control(CongestionControl::Drop)
        .priority(stream.priority())
        .express(true)
        .wait()
        .map_err(|e| LinkError::Declare {
            key,
            reason: e.to_string(),
        })
}

/// The session and its ports.
pub struct ZenohLink {
    // Dropped last: the ports below belong to it.
    session: zenoh::Session,
    publishers: Vec<(Stream, zenoh::pubsub::Publisher<'static>)>,
    subscribers: Vec<(
        Stream,
        zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>,
    )>,
    /// The clock's two subscribers run callbacks on Zenoh's threads, so a ping is answered
    /// and a pong stamped the moment it arrives, not at the loop's next cycle (which would
    /// add up to a period to the round trip, unevenly: a biased offset).
    _clock_subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    pongs: Receiver<(Vec<u8>, u64)>,
    ping_answers: Arc<PingAnswers>,
}

impl ZenohLink {
    /// Opens the session of `remote` and declares the ports of its side.
    pub fn open(remote: &RemoteConfig) -> Result<Self, LinkError> {
        let text = zenoh_config(remote).to_string();
        let config =
            zenoh::Config::from_json5(&text).map_err(|e| LinkError::Config(e.to_string()))?;
        let session = zenoh::open(config).wait().map_err(|e| LinkError::Open {
            listen: remote.listen.clone(),
            connect: remote.connect.clone(),
            reason: e.to_string(),
        })?;
        let me = remote.side.as_str();
        let peer = other(remote.side);
        let (sends, receives) = (sent_streams(remote.side), received_streams(remote.side));
        let prefix = &remote.key_prefix;
        let (pong_tx, pongs) = crossbeam::channel::bounded(PONG_QUEUE);
        let mut link = Self {
            session,
            publishers: Vec::new(),
            subscribers: Vec::new(),
            _clock_subscribers: Vec::new(),
            pongs,
            ping_answers: Arc::new(PingAnswers::default()),
        };
        for &stream in sends {
            link.declare_publisher(stream, key(prefix, stream, me))?;
        }
        link.declare_publisher(Stream::Ping, key(prefix, Stream::Ping, me))?;
        for &stream in receives {
            link.declare_subscriber(stream, key(prefix, stream, peer))?;
        }

        let pong_key = key(prefix, Stream::Pong, peer);
        let declare_error = |key: &str, e: zenoh::Error| LinkError::Declare {
            key: key.to_string(),
            reason: e.to_string(),
        };
        let pong_publisher = publisher(&link.session, Stream::Pong, pong_key)?;
        let answers = Arc::clone(&link.ping_answers);
        let ping_key = key(prefix, Stream::Ping, peer);
        let answerer = link
            .session
            .declare_subscriber(ping_key.clone())
            .callback(move |sample: Sample| {
                let t1_ns = monotonic_ns();
                let bytes = sample.payload().to_bytes();
                let Ok(ping) = wire::decode_ping(&bytes) else {
                    answers.malformed.fetch_add(1, Ordering::Relaxed);
                    return;
                };
                if let Ok(mut seqs) = answers.seqs.lock() {
                    if seqs.take(ping.seq, ping.t_ns) == Verdict::Restarted {
                        answers.peer_restarted.store(true, Ordering::Relaxed);
                    }
                }
                let mut pong = Vec::with_capacity(wire::ENVELOPE_BYTES + 16);
                wire::encode_pong(&ping, t1_ns, monotonic_ns(), &mut pong);
                // A pong the link cannot take is a lost round trip: the next ping measures again.
                let _ = pong_publisher.put(pong).wait();
            })
            .wait()
            .map_err(|e| declare_error(&ping_key, e))?;
        let my_pongs = key(prefix, Stream::Pong, me);
        let timer = link
            .session
            .declare_subscriber(my_pongs.clone())
            .callback(move |sample: Sample| {
                let t3_ns = monotonic_ns();
                let bytes = sample.payload().to_bytes().into_owned();
                // A full queue: the loop is far behind, and an old pong is worth nothing.
                if let Err(TrySendError::Full(_)) = pong_tx.try_send((bytes, t3_ns)) {}
            })
            .wait()
            .map_err(|e| declare_error(&my_pongs, e))?;
        link._clock_subscribers = vec![answerer, timer];
        Ok(link)
    }

    /// The next pong received, with the time it arrived.
    pub fn pong(&self) -> Option<(Vec<u8>, u64)> {
        self.pongs.try_recv().ok()
    }

    /// What the ping answerer counted.
    pub fn ping_answers(&self) -> &PingAnswers {
        &self.ping_answers
    }

    fn declare_publisher(&mut self, stream: Stream, key: String) -> Result<(), LinkError> {
        let publisher = publisher(&self.session, stream, key)?;
        self.publishers.push((stream, publisher));
        Ok(())
    }

    fn declare_subscriber(&mut self, stream: Stream, key: String) -> Result<(), LinkError> {
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .with(RingChannel::new(stream.ring()))
            .wait()
            .map_err(|e| LinkError::Declare {
                key,
                reason: e.to_string(),
            })?;
        self.subscribers.push((stream, subscriber));
        Ok(())
    }

    /// Sends `bytes` on `stream`; `Err` when Zenoh refused it.
    pub fn send(&self, stream: Stream, bytes: &[u8]) -> Result<(), String> {
        let Some((_, publisher)) = self.publishers.iter().find(|(s, _)| *s == stream) else {
            return Err(format!("this side sends no {} messages", stream.as_str()));
        };
        publisher
            .put(bytes.to_vec())
            .wait()
            .map_err(|e| e.to_string())
    }

    /// The next waiting message of `stream`, if any.
    pub fn receive(&self, stream: Stream) -> Option<Vec<u8>> {
        let (_, subscriber) = self.subscribers.iter().find(|(s, _)| *s == stream)?;
        match subscriber.try_recv() {
            Ok(Some(sample)) => Some(sample.payload().to_bytes().into_owned()),
            _ => None,
        }
    }

    /// Peers this session is connected to now.
    pub fn peers(&self) -> usize {
        self.session.info().peers_zid().wait().count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_zenoh_config_listens_and_connects_only_where_asked_and_zenoh_takes_it() {
        let mut remote = RemoteConfig {
            side: RemoteSide::Robot,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            ..RemoteConfig::default()
        };
        let config = zenoh_config(&remote);
        assert_eq!(config["listen"]["endpoints"], json!(["tcp/127.0.0.1:7447"]));
        assert_eq!(config["connect"]["endpoints"], json!([]));
        assert_eq!(config["scouting"]["multicast"]["enabled"], json!(false));
        assert!(config.get("transport").is_none());
        zenoh::Config::from_json5(&config.to_string()).unwrap();

        remote.tls = Some(eatr_rt_config::RemoteTlsConfig {
            root_ca_certificate: "/etc/eatr/ca.pem".into(),
            certificate: "/etc/eatr/robot.pem".into(),
            private_key: "/etc/eatr/robot.key".into(),
        });
        let config = zenoh_config(&remote);
        let tls = &config["transport"]["link"]["tls"];
        assert_eq!(tls["enable_mtls"], json!(true));
        assert_eq!(tls["connect_certificate"], json!("/etc/eatr/robot.pem"));
        zenoh::Config::from_json5(&config.to_string()).unwrap();
        assert_eq!(key("eatr", Stream::Pong, "robot"), "eatr/remote/pong/robot");
    }
}
