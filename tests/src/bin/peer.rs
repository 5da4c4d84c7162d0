//! Test peer: echoes every sample of one payload type from `<prefix>/roundtrip/<type>` to
//! `<prefix>/echo/<type>`, byte for byte, until its standard input closes.
//!
//! Usage: `eatr-test-peer SERVICE_PREFIX ICEORYX2_PREFIX TYPE`

use eatr_shm_schema::ipc::{HasHeader, Ipc, IpcOptions};
use eatr_shm_schema::services::Qos;
use eatr_shm_schema::*;
use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

fn echo<P>(ipc: &Ipc, type_name: &str, done: &AtomicBool)
where
    P: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + ZeroValid + HasHeader + 'static,
{
    let prefix = &ipc.options().service_prefix;
    let mut input = ipc
        .subscriber_on::<P>(&format!("{prefix}/roundtrip/{type_name}"), Qos::LATEST)
        .expect("subscribe");
    let mut output = ipc
        .publisher_on::<P>(&format!("{prefix}/echo/{type_name}"), Qos::LATEST)
        .expect("publish");
    while !done.load(Ordering::Relaxed) {
        let mut received: Vec<Box<P>> = Vec::new();
        input
            .for_each(|sample| {
                let mut copy = P::zeroed_box();
                // SAFETY: P is plain data (ZeroValid); both pointers are valid for one P.
                unsafe { std::ptr::copy_nonoverlapping(sample, &mut *copy, 1) };
                received.push(copy);
            })
            .expect("receive");
        for sample in received {
            let t_ns = sample.header().t_ns;
            output
                .send_with(t_ns, |out| {
                    // SAFETY: as above.
                    unsafe { std::ptr::copy_nonoverlapping(&*sample, out, 1) };
                })
                .expect("send");
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let [_, service_prefix, iceoryx2_prefix, type_name] = &args[..] else {
        eprintln!("usage: eatr-test-peer SERVICE_PREFIX ICEORYX2_PREFIX TYPE");
        std::process::exit(2);
    };
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let options = IpcOptions::new(service_prefix, iceoryx2_prefix);
    let ipc = Ipc::with_node_name(&options, &format!("{service_prefix}.peer")).expect("node");
    let done = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&done);
    std::thread::spawn(move || {
        let _ = std::io::stdin().read_to_end(&mut Vec::new());
        flag.store(true, Ordering::Relaxed);
    });
    match type_name.as_str() {
        "StereoFrame" => echo::<StereoFrame>(&ipc, type_name, &done),
        "ProprioState" => echo::<ProprioState>(&ipc, type_name, &done),
        "ActionChunk" => echo::<ActionChunk>(&ipc, type_name, &done),
        "JointCommand" => echo::<JointCommand>(&ipc, type_name, &done),
        "ExecutorState" => echo::<ExecutorState>(&ipc, type_name, &done),
        "TaskInstruction" => echo::<TaskInstruction>(&ipc, type_name, &done),
        "ControlRequest" => echo::<ControlRequest>(&ipc, type_name, &done),
        "ControlResponse" => echo::<ControlResponse>(&ipc, type_name, &done),
        "ExecutorHealth" => echo::<health::ExecutorHealth>(&ipc, type_name, &done),
        "ProprioHealth" => echo::<health::ProprioHealth>(&ipc, type_name, &done),
        "CaptureHealth" => echo::<health::CaptureHealth>(&ipc, type_name, &done),
        "SimCanBatch" => echo::<SimCanBatch>(&ipc, type_name, &done),
        other => {
            eprintln!("unknown type {other}");
            std::process::exit(2);
        }
    }
}
