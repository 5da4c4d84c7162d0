//! `eatr-netem`: a user-space network link between two interfaces, with delay, jitter and loss —
//! what `tc qdisc add … netem` does where the kernel has no `sch_netem` (this CI host's). It
//! reads every Ethernet frame arriving on one interface through a packet socket and sends it
//! out of the other when its time comes (`eatr_tests::netem` decides: seeded, bounded, never
//! reordering). Meant for a namespace of its own between two others, joined to each by a veth
//! pair, with no address of its own (tests/remote/run.sh builds that).
//!
//! It ends on SIGTERM or SIGINT, when the process that started it dies, and after
//! `--duration-s` whatever happens, and prints each direction's counts as one JSON line.
//!
//! Segmentation offloads must be off on the interfaces (`ethtool -K … tso off gso off gro off`):
//! a packet socket sees a 64 KB TCP segment as one frame, which the other interface cannot send.
//! Such frames are counted as `send_errors`, not silently lost.

use clap::Parser;
use eatr_tests::netem::{Fate, LinkCounts, LinkModel, LinkParams};
use std::collections::VecDeque;
use std::ffi::CString;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// linux/if_packet.h: a frame this host sent, seen by a packet socket on the same interface.
const PACKET_OUTGOING: u8 = 4;
/// Larger than any frame of a 1500-byte MTU; a larger one means offloads are on.
const FRAME_BUF_BYTES: usize = 65_536;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Relays Ethernet frames between two interfaces with delay, jitter and loss"
)]
struct Args {
    /// First interface (its frames go out of --b).
    #[arg(long)]
    a: String,
    /// Second interface (its frames go out of --a).
    #[arg(long)]
    b: String,
    /// One-way delay of each direction, ms (0..=2000).
    #[arg(long, default_value_t = 0.0)]
    delay_ms: f64,
    /// Half-width of the uniform jitter around the delay, ms (0..=delay).
    #[arg(long, default_value_t = 0.0)]
    jitter_ms: f64,
    /// Probability that a frame is lost, each direction (0..=0.5).
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Seed of the draws (direction b→a uses seed + 1).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Frames that may wait in each direction (1..=65536); more are dropped.
    #[arg(long, default_value_t = 4096)]
    max_queue_frames: usize,
    /// Ends after this long whatever happens, s (1..=3600).
    #[arg(long, default_value_t = 900, value_parser = clap::value_parser!(u64).range(1..=3600))]
    duration_s: u64,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// A raw packet socket bound to one interface, non-blocking.
fn packet_socket(interface: &str) -> io::Result<OwnedFd> {
    let name = CString::new(interface)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "interface name has a NUL"))?;
    // SAFETY: a NUL-terminated name.
    let index = unsafe { libc::if_nametoindex(name.as_ptr()) };
    if index == 0 {
        return Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!("no interface {interface} in this network namespace"),
        ));
    }
    let protocol = (libc::ETH_P_ALL as u16).to_be();
    // SAFETY: plain socket(2); the descriptor is owned below.
    let raw = unsafe {
        libc::socket(
            libc::AF_PACKET,
            libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
            protocol as libc::c_int,
        )
    };
    if raw < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: `raw` is a fresh descriptor nobody else owns.
    let fd = unsafe { OwnedFd::from_raw_fd(raw) };
    // SAFETY: sockaddr_ll is plain data; zero is a valid start.
    let mut address: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
    address.sll_family = libc::AF_PACKET as u16;
    address.sll_protocol = protocol;
    address.sll_ifindex = index as i32;
    // SAFETY: a valid sockaddr_ll and its size.
    let bound = unsafe {
        libc::bind(
            fd.as_raw_fd(),
            &address as *const libc::sockaddr_ll as *const libc::sockaddr,
            std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
        )
    };
    if bound < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(fd)
}

/// One direction: frames from `from` waiting to go out of `to`.
struct Direction {
    name: &'static str,
    model: LinkModel,
    waiting: VecDeque<(u64, Vec<u8>)>,
    oversize: u64,
    send_errors: u64,
}

impl Direction {
    fn new(name: &'static str, model: LinkModel) -> Self {
        Self {
            name,
            model,
            waiting: VecDeque::new(),
            oversize: 0,
            send_errors: 0,
        }
    }

    /// Reads every frame waiting on `from` and decides each one's fate.
    fn receive(&mut self, from: &OwnedFd, buf: &mut [u8], now_ns: u64) {
        loop {
            // SAFETY: sockaddr_ll is plain data.
            let mut address: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
            let mut address_len = std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t;
            // SAFETY: `buf` and `address` are valid for the lengths given.
            let len = unsafe {
                libc::recvfrom(
                    from.as_raw_fd(),
                    buf.as_mut_ptr().cast(),
                    buf.len(),
                    libc::MSG_TRUNC,
                    &mut address as *mut libc::sockaddr_ll as *mut libc::sockaddr,
                    &mut address_len,
                )
            };
            if len < 0 {
                // EAGAIN: drained; anything else: the next poll says so again.
                return;
            }
            if address.sll_pkttype == PACKET_OUTGOING {
                continue;
            }
            let len = len as usize;
            if len > buf.len() {
                self.oversize += 1;
                continue;
            }
            if let Fate::Deliver { at_ns } = self.model.admit(now_ns) {
                self.waiting.push_back((at_ns, buf[..len].to_vec()));
            }
        }
    }

    /// Sends out of `to` every frame whose time has come.
    fn send_due(&mut self, to: &OwnedFd, now_ns: u64) {
        while self.waiting.front().is_some_and(|(at, _)| *at <= now_ns) {
            let (_, frame) = self.waiting.pop_front().expect("checked");
            // SAFETY: `frame` is valid for its length.
            let sent = unsafe { libc::send(to.as_raw_fd(), frame.as_ptr().cast(), frame.len(), 0) };
            if sent < 0 {
                // ENETDOWN while a test has the link cut; EMSGSIZE with offloads on.
                self.send_errors += 1;
            }
            self.model.delivered();
        }
    }

    fn next_due_ns(&self) -> Option<u64> {
        self.waiting.front().map(|(at, _)| *at)
    }

    fn json(&self) -> String {
        let LinkCounts {
            delivered,
            lost,
            queue_full,
        } = self.model.counts();
        format!(
            "\"{}\":{{\"delivered\":{delivered},\"lost\":{lost},\"queue_full\":{queue_full},\"oversize\":{},\"send_errors\":{}}}",
            self.name, self.oversize, self.send_errors
        )
    }
}

fn run(args: &Args) -> Result<(), String> {
    let params = |seed| LinkParams {
        delay_ms: args.delay_ms,
        jitter_ms: args.jitter_ms,
        loss: args.loss,
        max_queue_frames: args.max_queue_frames,
        seed,
    };
    let model = |seed| LinkModel::new(params(seed)).map_err(|e| format!("--{e}").replace('_', "-"));
    let mut a_to_b = Direction::new("a_to_b", model(args.seed)?);
    let mut b_to_a = Direction::new("b_to_a", model(args.seed.wrapping_add(1))?);
    let a = packet_socket(&args.a).map_err(|e| format!("--a {}: {e}", args.a))?;
    let b = packet_socket(&args.b).map_err(|e| format!("--b {}: {e}", args.b))?;
    eprintln!(
        "eatr-netem: {} <-> {}: {} ms ± {} ms one way, loss {}, seed {}",
        args.a, args.b, args.delay_ms, args.jitter_ms, args.loss, args.seed
    );
    let start = Instant::now();
    let end = start + Duration::from_secs(args.duration_s);
    let mut buf = vec![0u8; FRAME_BUF_BYTES];
    while !STOP.load(Ordering::Relaxed) && Instant::now() < end {
        let now_ns = start.elapsed().as_nanos() as u64;
        // Wake for the next frame due, and at least every 100 ms to see a stop.
        let wait_ns = [a_to_b.next_due_ns(), b_to_a.next_due_ns()]
            .into_iter()
            .flatten()
            .map(|due| due.saturating_sub(now_ns))
            .min()
            .unwrap_or(100_000_000)
            .min(100_000_000);
        let mut fds = [
            libc::pollfd {
                fd: a.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            },
            libc::pollfd {
                fd: b.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            },
        ];
        // ppoll: a frame's time to the nanosecond (poll(2)'s ms would add up to 1 ms, or spin).
        let timeout = libc::timespec {
            tv_sec: (wait_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (wait_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: two valid pollfds and a valid timespec; no signal mask change.
        unsafe { libc::ppoll(fds.as_mut_ptr(), 2, &timeout, std::ptr::null()) };
        let now_ns = start.elapsed().as_nanos() as u64;
        if fds[0].revents & libc::POLLIN != 0 {
            a_to_b.receive(&a, &mut buf, now_ns);
        }
        if fds[1].revents & libc::POLLIN != 0 {
            b_to_a.receive(&b, &mut buf, now_ns);
        }
        a_to_b.send_due(&b, now_ns);
        b_to_a.send_due(&a, now_ns);
    }
    println!("{{{},{}}}", a_to_b.json(), b_to_a.json());
    Ok(())
}

fn main() {
    let args = Args::parse();
    // SAFETY: the handler only stores to an atomic; PDEATHSIG ties this relay to its starter.
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    if let Err(e) = run(&args) {
        eprintln!("eatr-netem: error: {e}");
        std::process::exit(2);
    }
}
