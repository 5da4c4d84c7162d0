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
//! Then, in the same run, iceoryx2's own benchmark method: a round trip back to back with both
//! sides spinning (half of it reported), through iceoryx2's ports directly and through eatr's.
//!
//! Run: `cargo bench -p eatr-tests --bench ipc [-- --sizes 1024,460800] [--touch page|all]`
//! (about 5 minutes). Prints Markdown tables. `EATR_BENCH_RECEIVER_CPU=0` puts the receiver on
//! the sender's CPU.

use eatr_shm_schema::ipc::{cleanup_domain, monotonic_ns, Ipc, IpcOptions};
use eatr_shm_schema::services::Qos;
use eatr_shm_schema::SampleHeader;
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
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

/// Pins this process to `cpu` (modulo the CPUs online). The count comes from the system, not
/// from this process's affinity: a receiver inherits the sender's single-CPU mask, and counting
/// within it would pin both sides to the same CPU, where the spinning receiver must be
/// preempted for the sender to run (what this benchmark measured until 2026-12-18).
fn pin_to_cpu(cpu: usize) {
    let cpu = cpu % eatr_rt_config::rt::cpus_online();
    // SAFETY: a zeroed cpu_set_t is the empty set; cpu is below the online count.
    let pinned = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    };
    assert!(pinned, "cannot pin to CPU {cpu}");
    // SAFETY: sched_getcpu has no preconditions.
    assert_eq!(
        unsafe { libc::sched_getcpu() },
        cpu as i32,
        "not running on CPU {cpu}"
    );
}

/// The receiver's CPU: 1, or `EATR_BENCH_RECEIVER_CPU` (0 puts it beside the sender, which
/// reproduces this benchmark's figures before 2026-12-18: a context switch per message).
fn receiver_cpu() -> usize {
    std::env::var("EATR_BENCH_RECEIVER_CPU")
        .ok()
        .map(|v| {
            v.parse()
                .expect("EATR_BENCH_RECEIVER_CPU takes a CPU number")
        })
        .unwrap_or(1)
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
    pin_to_cpu(receiver_cpu());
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

/// The same receiver on iceoryx2's own ports, without eatr's wrapper: what the wrapper costs.
fn receive_iceoryx2_direct(service_prefix: &str, iox_prefix: &str, size: usize, all: bool) {
    pin_to_cpu(receiver_cpu());
    let options = IpcOptions::new(service_prefix, iox_prefix);
    let node = direct_node(&options, "receiver");
    let service = direct_service(
        &node,
        &format!("{service_prefix}/bench"),
        QOS.subscriber_buffer,
    );
    let sub = service.subscriber_builder().create().unwrap();
    println!("ready");
    let mut h = histogram();
    let mut checksum = 0u64;
    let deadline = monotonic_ns() + 120_000_000_000;
    loop {
        match sub.receive().unwrap() {
            Some(sample) => {
                let header = *sample.user_header();
                assert_eq!(sample.payload().len(), size);
                checksum = checksum.wrapping_add(touch(sample.payload(), all));
                let t_recv = monotonic_ns();
                if header.seq > WARMUP {
                    h.saturating_record(t_recv.saturating_sub(header.t_ns).max(1));
                }
                if header.seq == WARMUP + COUNT {
                    break;
                }
            }
            None if monotonic_ns() > deadline => break,
            None => std::hint::spin_loop(),
        }
    }
    eprintln!("checksum {checksum}");
    println!("{}", summary(&h));
}

type DirectService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    [u8],
    SampleHeader,
>;

/// A node on iceoryx2's API directly, in the same isolated domain as eatr's ports.
fn direct_node(options: &IpcOptions, role: &str) -> Node<ipc::Service> {
    let name: NodeName = format!("{}.{role}", options.service_prefix)
        .as_str()
        .try_into()
        .unwrap();
    NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(&options.iceoryx2_config().unwrap())
        .create::<ipc::Service>()
        .unwrap()
}

/// The benchmark's service on iceoryx2's API: eatr's QoS, no attributes.
fn direct_service(node: &Node<ipc::Service>, name: &str, buffer: usize) -> DirectService {
    node.service_builder(&ServiceName::new(name).unwrap())
        .publish_subscribe::<[u8]>()
        .user_header::<SampleHeader>()
        .max_publishers(QOS.max_publishers)
        .max_subscribers(QOS.max_subscribers)
        .max_nodes(QOS.max_nodes)
        .history_size(QOS.history_size)
        .subscriber_max_buffer_size(buffer)
        .enable_safe_overflow(QOS.safe_overflow)
        .open_or_create()
        .unwrap()
}

type DirectPublisher = iceoryx2::port::publisher::Publisher<ipc::Service, [u8], SampleHeader>;

/// A publisher of up to `len` bytes on iceoryx2's API, allocated as eatr's are.
fn direct_publisher(service: &DirectService, len: usize) -> DirectPublisher {
    service
        .publisher_builder()
        .initial_max_slice_len(len)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .unwrap()
}

/// Produces `len` bytes in a loaned sample, stamps the header with the time after producing
/// and sends; returns that time.
fn direct_send(publisher: &DirectPublisher, len: usize, seq: u64) -> u64 {
    let mut sample = publisher.loan_slice_uninit(len).unwrap();
    for byte in sample.payload_mut() {
        byte.write(seq as u8);
    }
    // SAFETY: every byte of the payload was written just above.
    let mut sample = unsafe { sample.assume_init() };
    let t_ns = monotonic_ns();
    *sample.user_header_mut() = SampleHeader::new(seq, t_ns);
    sample.send().unwrap();
    t_ns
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
    pin_to_cpu(receiver_cpu());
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

fn bench_iceoryx2_direct(size: usize, all: bool) -> Result {
    let options = IpcOptions::isolated_for_test(&format!("bench-ipc-direct-{size}"));
    let result = {
        let node = direct_node(&options, "sender");
        let service = direct_service(
            &node,
            &format!("{}/bench", options.service_prefix),
            QOS.subscriber_buffer,
        );
        let publisher = direct_publisher(&service, size);
        let (child, out) = spawn_receiver(&[
            "iceoryx2-direct",
            &options.service_prefix,
            &options.iceoryx2_prefix,
            &size.to_string(),
            mode(all),
        ]);
        let mut next = monotonic_ns() + 50_000_000;
        for seq in 1..=WARMUP + COUNT {
            sleep_until(next);
            next += interval_ns(size);
            direct_send(&publisher, size, seq);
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

// ---- round trip back to back: iceoryx2's own benchmark method ----

const PING_WARMUP: u64 = 1_000;
const PING_COUNT: u64 = 100_000;
const PONG_LEN: usize = 16;

/// Which ports a round trip goes through.
#[derive(Clone, Copy, PartialEq)]
enum Ports {
    /// iceoryx2's publisher and subscriber, as its benchmark uses them.
    Direct,
    /// eatr's `BytesPublisher` and `BytesSubscriber`.
    Eatr,
}

impl Ports {
    fn name(self) -> &'static str {
        match self {
            Ports::Direct => "direct",
            Ports::Eatr => "eatr",
        }
    }
}

/// Either side's pair of ports: one service each way, queues of one sample as in iceoryx2's
/// benchmark (`subscriber_max_buffer_size(1)`, safe overflow).
enum PingPorts {
    Direct {
        _node: Node<ipc::Service>,
        publisher: DirectPublisher,
        subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], SampleHeader>,
        _services: (DirectService, DirectService),
    },
    Eatr {
        _ipc: Box<Ipc>,
        publisher: eatr_shm_schema::ipc::BytesPublisher,
        subscriber: eatr_shm_schema::ipc::BytesSubscriber,
    },
}

const PING_QOS: Qos = Qos {
    subscriber_buffer: 1,
    ..QOS
};

impl PingPorts {
    fn open(
        ports: Ports,
        options: &IpcOptions,
        role: &str,
        send: &str,
        receive: &str,
        len: usize,
    ) -> Self {
        let send = format!("{}/{send}", options.service_prefix);
        let receive = format!("{}/{receive}", options.service_prefix);
        match ports {
            Ports::Direct => {
                let node = direct_node(options, role);
                let out = direct_service(&node, &send, 1);
                let inp = direct_service(&node, &receive, 1);
                let publisher = direct_publisher(&out, len);
                let subscriber = inp.subscriber_builder().create().unwrap();
                PingPorts::Direct {
                    _node: node,
                    publisher,
                    subscriber,
                    _services: (out, inp),
                }
            }
            Ports::Eatr => {
                let ipc =
                    Ipc::with_node_name(options, &format!("{}.{role}", options.service_prefix))
                        .unwrap();
                let publisher = ipc.bytes_publisher(&send, len, PING_QOS).unwrap();
                let subscriber = ipc.bytes_subscriber(&receive, PING_QOS).unwrap();
                PingPorts::Eatr {
                    _ipc: Box::new(ipc),
                    publisher,
                    subscriber,
                }
            }
        }
    }

    /// Produces `len` bytes, stamps the header with the time after producing and sends;
    /// returns that time.
    fn send(&mut self, len: usize, seq: u64) -> u64 {
        match self {
            PingPorts::Direct { publisher, .. } => direct_send(publisher, len, seq),
            PingPorts::Eatr { publisher, .. } => {
                let mut t_send = 0;
                publisher
                    .send_produced(
                        len,
                        |bytes| produce(bytes, seq),
                        || {
                            t_send = monotonic_ns();
                            t_send
                        },
                    )
                    .unwrap();
                t_send
            }
        }
    }

    /// Spins until a sample arrives; touches one byte of it.
    fn receive(&mut self) -> u64 {
        let deadline = monotonic_ns() + 10_000_000_000;
        loop {
            let got = match self {
                PingPorts::Direct { subscriber, .. } => subscriber
                    .receive()
                    .unwrap()
                    .map(|sample| u64::from(sample.payload()[0]) + sample.user_header().seq),
                PingPorts::Eatr { subscriber, .. } => {
                    let mut seen = None;
                    subscriber
                        .receive_with(|header, bytes| seen = Some(u64::from(bytes[0]) + header.seq))
                        .unwrap();
                    seen
                }
            };
            if let Some(value) = got {
                return value;
            }
            assert!(monotonic_ns() < deadline, "no answer within 10 s");
            std::hint::spin_loop();
        }
    }
}

/// The answering side: receives every ping and answers with a 16-byte pong.
fn pong(ports: Ports, service_prefix: &str, iox_prefix: &str) {
    pin_to_cpu(receiver_cpu());
    let options = IpcOptions::new(service_prefix, iox_prefix);
    let mut ports = PingPorts::open(ports, &options, "pong", "b2a", "a2b", PONG_LEN);
    println!("ready");
    for seq in 1..=PING_WARMUP + PING_COUNT {
        std::hint::black_box(ports.receive());
        ports.send(PONG_LEN, seq);
    }
    println!("done");
}

/// Mean, p50 and p99 of half the round trip, in µs.
fn ping(ports_kind: Ports, size: usize) -> (f64, f64, f64) {
    let options =
        IpcOptions::isolated_for_test(&format!("bench-ping-{}-{size}", ports_kind.name()));
    let result = {
        let mut ports = PingPorts::open(ports_kind, &options, "ping", "a2b", "b2a", size);
        let (child, mut out) = spawn_receiver(&[
            &format!("pong-{}", ports_kind.name()),
            &options.service_prefix,
            &options.iceoryx2_prefix,
        ]);
        let mut h = histogram();
        let mut total_ns = 0u64;
        for seq in 1..=PING_WARMUP + PING_COUNT {
            let t_send = ports.send(size, seq);
            std::hint::black_box(ports.receive());
            let half_ns = (monotonic_ns() - t_send) / 2;
            if seq > PING_WARMUP {
                h.saturating_record(half_ns.max(1));
                total_ns += half_ns;
            }
        }
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        assert_eq!(line.trim(), "done");
        let mut child = child;
        child.wait().unwrap();
        (
            total_ns as f64 / PING_COUNT as f64 / 1000.0,
            h.value_at_quantile(0.5) as f64 / 1000.0,
            h.value_at_quantile(0.99) as f64 / 1000.0,
        )
    };
    cleanup_domain(&options).unwrap();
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
        // A receiver spins; it must not outlive a sender that was killed or timed out.
        // SAFETY: prctl(PR_SET_PDEATHSIG) takes a signal number and has no memory effects.
        unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
        let rest = &args[pos + 1..];
        match rest[0].as_str() {
            "iceoryx2" => receive_iceoryx2(
                &rest[1],
                &rest[2],
                rest[3].parse().unwrap(),
                rest[4] == "all",
            ),
            "iceoryx2-direct" => receive_iceoryx2_direct(
                &rest[1],
                &rest[2],
                rest[3].parse().unwrap(),
                rest[4] == "all",
            ),
            "pong-direct" => pong(Ports::Direct, &rest[1], &rest[2]),
            "pong-eatr" => pong(Ports::Eatr, &rest[1], &rest[2]),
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
    // `--sizes 1024,460800` and `--touch page|all` narrow the table (for looking into one row).
    let value_of = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .map(|i| args.get(i + 1).cloned().unwrap_or_default())
    };
    let sizes: Vec<usize> = match value_of("--sizes") {
        Some(list) => list
            .split(',')
            .map(|x| {
                x.parse()
                    .expect("--sizes takes byte counts separated by commas")
            })
            .collect(),
        None => SIZES.to_vec(),
    };
    let touches: Vec<bool> = match value_of("--touch").as_deref() {
        Some("page") => vec![false],
        Some("all") => vec![true],
        None => vec![false, true],
        Some(other) => panic!("--touch takes page or all, not {other:?}"),
    };
    let machine = machine();
    pin_to_cpu(0);
    println!("IPC latency, publish → receive, {COUNT} messages per row after {WARMUP} warm-up");
    println!("Machine: {machine}\n");
    println!("| payload (B) | touch | transport | p50 (µs) | p99 (µs) | p99.9 (µs) | max (µs) | received | socket p99 / shm p99 |");
    println!("|---:|---|---|---:|---:|---:|---:|---:|---:|");
    for &all in &touches {
        for &size in &sizes {
            let shm = bench_iceoryx2(size, all);
            let direct = bench_iceoryx2_direct(size, all);
            let spin = bench_socket(size, true, all);
            let block = bench_socket(size, false, all);
            for (name, r, ratio) in [
                ("eatr shm (iceoryx2), spin", shm, String::new()),
                (
                    "iceoryx2 direct (no eatr wrapper), spin",
                    direct,
                    String::new(),
                ),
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
    println!();
    println!("Round trip back to back, iceoryx2's benchmark method ({PING_COUNT} round trips after {PING_WARMUP}, both sides spinning, a {PONG_LEN}-byte answer; half the round trip):");
    println!();
    println!("| payload (B) | ports | mean (µs) | p50 (µs) | p99 (µs) |");
    println!("|---:|---|---:|---:|---:|");
    for size in [1024, 8192, 460_800] {
        for ports in [Ports::Direct, Ports::Eatr] {
            let (mean, p50, p99) = ping(ports, size);
            let name = match ports {
                Ports::Direct => "iceoryx2 direct",
                Ports::Eatr => "eatr `BytesPublisher`/`BytesSubscriber`",
            };
            println!("| {size} | {name} | {mean:.2} | {p50:.2} | {p99:.2} |");
        }
    }
}
