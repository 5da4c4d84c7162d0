//! IPC latency benchmark: publish → receive between two processes, through eatr's transport
//! (iceoryx2 shared memory, `eatr_shm_schema::ipc::BytesPublisher`) and, in the same run,
//! through a Unix domain stream socket carrying the same bytes.
//!
//! The sender (pinned to CPU 0) produces one message every interval: into a loaned sample for
//! shared memory (zero-copy, as the capture role renders frames), into its own buffer for the
//! socket. It stamps `t_send` (`CLOCK_MONOTONIC`) after producing and just before the send
//! call. The receiver (pinned to CPU 1) waits for the message, touches the payload, and only
//! then takes `t_recv`; the latency is `t_recv - t_send`.
//!
//! Two ways of touching: `page` reads one byte of every 4 KiB page (the payload is mapped and
//! readable, as a consumer that uses part of a frame); `all` reads every byte (a checksum,
//! bounded by memory bandwidth for large payloads). The socket is measured with the receiver
//! spinning on a non-blocking socket (the shared-memory receiver's waiting strategy) and
//! blocking in `read`.
//!
//! Run: `cargo bench -p eatr-tests --bench ipc` (about 3 minutes). Prints a Markdown table.

use eatr_shm_schema::ipc::{cleanup_domain, monotonic_ns, Ipc, IpcOptions};
use eatr_shm_schema::services::Qos;
use hdrhistogram::Histogram;
use std::io::{BufRead, BufReader, ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};

const SIZES: [usize; 4] = [1024, 65_536, 460_800, 4_194_304];
const WARMUP: u64 = 100;
const COUNT: u64 = 2000;
const UDS_HEADER: usize = 16;

const QOS: Qos = Qos {
    history_size: 0,
    subscriber_buffer: 4,
    safe_overflow: true,
    max_publishers: 1,
    max_subscribers: 1,
    max_nodes: 4,
};

fn pin_to_cpu(cpu: usize) {
    let online = std::thread::available_parallelism().map_or(1, |n| n.get());
    // SAFETY: a zeroed cpu_set_t is the empty set; cpu is checked against the online count.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu % online, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

fn interval_ns(size: usize) -> u64 {
    if size > 1_000_000 {
        6_000_000
    } else {
        2_000_000
    }
}

fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: valid timespec, absolute time, no remainder needed.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// Reads one byte of every 4 KiB page, and the last byte.
fn touch_pages(bytes: &[u8]) -> u64 {
    let mut sum: u64 = bytes.iter().step_by(4096).map(|&b| u64::from(b)).sum();
    sum += bytes.last().map_or(0, |&b| u64::from(b));
    sum
}

fn touch(bytes: &[u8], all: bool) -> u64 {
    if all {
        touch_all(bytes)
    } else {
        touch_pages(bytes)
    }
}

/// Reads every byte (so all the data reaches this core).
fn touch_all(bytes: &[u8]) -> u64 {
    let mut sum = 0u64;
    for chunk in bytes.chunks_exact(8) {
        sum = sum.wrapping_add(u64::from_le_bytes(chunk.try_into().unwrap()));
    }
    for &b in bytes.chunks_exact(8).remainder() {
        sum = sum.wrapping_add(u64::from(b));
    }
    sum
}

#[derive(Debug, Clone, Copy)]
struct Result {
    p50_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
    received: u64,
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).unwrap()
}

fn summary(h: &Histogram<u64>) -> String {
    format!(
        "{} {} {} {} {}",
        h.value_at_quantile(0.5),
        h.value_at_quantile(0.99),
        h.value_at_quantile(0.999),
        h.max(),
        h.len()
    )
}

fn parse_summary(line: &str) -> Result {
    let v: Vec<f64> = line
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    Result {
        p50_us: v[0] / 1000.0,
        p99_us: v[1] / 1000.0,
        p999_us: v[2] / 1000.0,
        max_us: v[3] / 1000.0,
        received: v[4] as u64,
    }
}

// ---- receivers (child processes) ----

fn receive_iceoryx2(service_prefix: &str, iox_prefix: &str, size: usize, all: bool) {
    pin_to_cpu(1);
    let options = IpcOptions::new(service_prefix, iox_prefix);
    let ipc = Ipc::with_node_name(&options, &format!("{service_prefix}.receiver")).unwrap();
    let mut sub = ipc
        .bytes_subscriber(&format!("{service_prefix}/bench"), QOS)
        .unwrap();
    println!("ready");
    let mut h = histogram();
    let mut checksum = 0u64;
    let deadline = monotonic_ns() + 120_000_000_000;
    loop {
        let mut last = false;
        let got = sub
            .receive_with(|header, bytes| {
                assert_eq!(bytes.len(), size);
                checksum = checksum.wrapping_add(touch(bytes, all));
                let t_recv = monotonic_ns();
                if header.seq > WARMUP {
                    h.saturating_record(t_recv.saturating_sub(header.t_ns).max(1));
                }
                last = header.seq == WARMUP + COUNT;
            })
            .unwrap();
        if last || (!got && monotonic_ns() > deadline) {
            break;
        }
    }
    eprintln!("checksum {checksum}");
    println!("{}", summary(&h));
}

fn read_exact_spin(stream: &mut UnixStream, buf: &mut [u8], spin: bool) {
    let mut filled = 0;
    while filled < buf.len() {
        match stream.read(&mut buf[filled..]) {
            Ok(0) => panic!("socket closed"),
            Ok(n) => filled += n,
            Err(e) if spin && e.kind() == ErrorKind::WouldBlock => std::hint::spin_loop(),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => panic!("read: {e}"),
        }
    }
}

fn receive_socket(path: &str, size: usize, spin: bool, all: bool) {
    pin_to_cpu(1);
    let mut stream = UnixStream::connect(path).unwrap();
    stream.set_nonblocking(spin).unwrap();
    println!("ready");
    let mut header = [0u8; UDS_HEADER];
    let mut payload = vec![0u8; size];
    let mut h = histogram();
    let mut checksum = 0u64;
    for _ in 0..WARMUP + COUNT {
        read_exact_spin(&mut stream, &mut header, spin);
        let t_send = u64::from_le_bytes(header[..8].try_into().unwrap());
        let seq = u64::from_le_bytes(header[8..].try_into().unwrap());
        read_exact_spin(&mut stream, &mut payload, spin);
        checksum = checksum.wrapping_add(touch(&payload, all));
        let t_recv = monotonic_ns();
        if seq > WARMUP {
            h.saturating_record(t_recv.saturating_sub(t_send).max(1));
        }
    }
    eprintln!("checksum {checksum}");
    println!("{}", summary(&h));
}

// ---- senders (this process) ----

fn spawn_receiver(args: &[&str]) -> (std::process::Child, BufReader<std::process::ChildStdout>) {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .arg("--receiver")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "ready");
    (child, out)
}

fn finish(mut child: std::process::Child, mut out: BufReader<std::process::ChildStdout>) -> Result {
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    child.wait().unwrap();
    parse_summary(&line)
}

/// What the sender writes: a pattern that changes with every message.
fn produce(bytes: &mut [u8], seq: u64) {
    bytes.fill(seq as u8);
}

fn mode(all: bool) -> &'static str {
    if all {
        "all"
    } else {
        "page"
    }
}

fn bench_iceoryx2(size: usize, all: bool) -> Result {
    let options = IpcOptions::isolated_for_test(&format!("bench-ipc-{size}"));
    let result = {
        let ipc =
            Ipc::with_node_name(&options, &format!("{}.sender", options.service_prefix)).unwrap();
        let mut publisher = ipc
            .bytes_publisher(&format!("{}/bench", options.service_prefix), size, QOS)
            .unwrap();
        let (child, out) = spawn_receiver(&[
            "iceoryx2",
            &options.service_prefix,
            &options.iceoryx2_prefix,
            &size.to_string(),
            mode(all),
        ]);
        let mut next = monotonic_ns() + 50_000_000;
        for seq in 0..WARMUP + COUNT {
            sleep_until(next);
            next += interval_ns(size);
            publisher
                .send_produced(size, |bytes| produce(bytes, seq), monotonic_ns)
                .unwrap();
        }
        finish(child, out)
    };
    cleanup_domain(&options).unwrap();
    result
}

fn bench_socket(size: usize, spin: bool, all: bool) -> Result {
    let path = std::env::temp_dir().join(format!("eatr-bench-{}-{size}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).unwrap();
    let path_text = path.display().to_string();
    let (child, out) = spawn_receiver(&[
        if spin { "uds-spin" } else { "uds-block" },
        &path_text,
        &size.to_string(),
        mode(all),
    ]);
    let (mut stream, _) = listener.accept().unwrap();
    let mut data = vec![0u8; UDS_HEADER + size];
    let mut next = monotonic_ns() + 50_000_000;
    for seq in 1..=WARMUP + COUNT {
        sleep_until(next);
        next += interval_ns(size);
        produce(&mut data[UDS_HEADER..], seq);
        data[8..16].copy_from_slice(&seq.to_le_bytes());
        let t_send = monotonic_ns();
        data[..8].copy_from_slice(&t_send.to_le_bytes());
        stream.write_all(&data).unwrap();
    }
    let result = finish(child, out);
    let _ = std::fs::remove_file(&path);
    result
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{cpu}, {cores} cores, Linux {}", kernel.trim())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    if let Some(pos) = args.iter().position(|a| a == "--receiver") {
        let rest = &args[pos + 1..];
        match rest[0].as_str() {
            "iceoryx2" => receive_iceoryx2(
                &rest[1],
                &rest[2],
                rest[3].parse().unwrap(),
                rest[4] == "all",
            ),
            "uds-spin" => {
                receive_socket(&rest[1], rest[2].parse().unwrap(), true, rest[3] == "all")
            }
            "uds-block" => {
                receive_socket(&rest[1], rest[2].parse().unwrap(), false, rest[3] == "all")
            }
            other => panic!("unknown receiver {other}"),
        }
        return;
    }
    if args.iter().any(|a| a == "--list") {
        return;
    }
    let machine = machine();
    pin_to_cpu(0);
    println!("IPC latency, publish → receive, {COUNT} messages per row after {WARMUP} warm-up");
    println!("Machine: {machine}\n");
    println!("| payload (B) | touch | transport | p50 (µs) | p99 (µs) | p99.9 (µs) | max (µs) | received | socket p99 / shm p99 |");
    println!("|---:|---|---|---:|---:|---:|---:|---:|---:|");
    for all in [false, true] {
        for size in SIZES {
            let shm = bench_iceoryx2(size, all);
            let spin = bench_socket(size, true, all);
            let block = bench_socket(size, false, all);
            for (name, r, ratio) in [
                ("eatr shm (iceoryx2), spin", shm, String::new()),
                (
                    "Unix socket, spin",
                    spin,
                    format!("{:.1}x", spin.p99_us / shm.p99_us),
                ),
                (
                    "Unix socket, blocking read",
                    block,
                    format!("{:.1}x", block.p99_us / shm.p99_us),
                ),
            ] {
                println!(
                    "| {size} | {} | {name} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {ratio} |",
                    mode(all),
                    r.p50_us,
                    r.p99_us,
                    r.p999_us,
                    r.max_us,
                    r.received
                );
            }
        }
    }
}
