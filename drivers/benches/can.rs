//! Costs of the CAN path per bus cycle of the 33-joint robot:
//! - `codec/encode_33_commands` and `codec/decode_33_replies`: the MIT codec and the bridge's
//!   frame logic for every joint;
//! - `sim_bus/can0_cycle_12_frames`: the shared-memory simulation bus carrying one can0 cycle
//!   (12 frames sent as one batch, woken and received frame by frame), beside
//!   `sim_bus/baseline_one_sample`: one typed iceoryx2 sample of the same size sent and
//!   received, the floor of any shared-memory transport.
//!
//! `cargo bench -p eatr-drivers --bench can`

use criterion::{criterion_group, criterion_main, Criterion};
use eatr_drivers::can::{BusItem, CanBus, CanFrame, CanLayout, MitReply, RxFilter, SimCanBus};
use eatr_rt_config::Config;
use eatr_shm_schema::ipc::{cleanup_domain, Ipc, IpcOptions};
use eatr_shm_schema::services::SIM_CAN_QOS;
use eatr_shm_schema::{JointCommand, SimCanBatch, ZeroValid};
use std::hint::black_box;
use std::time::Duration;

fn codec(c: &mut Criterion) {
    let config = Config::load(None).expect("built-in config");
    let layout = CanLayout::from_config(&config).unwrap();
    let mut command = JointCommand::zeroed_box();
    command.n_joints = 33;
    for j in 0..33 {
        command.q_target_rad[j] = 0.1 * j as f32;
        command.kp_nm_per_rad[j] = 50.0;
        command.kd_nm_s_per_rad[j] = 1.0;
    }
    c.bench_function("codec/encode_33_commands", |b| {
        b.iter(|| {
            for bus in &layout.buses {
                for slot in &bus.joints {
                    black_box(CanLayout::command_frame(slot, Some(&command), 0.0, 2.0));
                }
            }
        })
    });
    let replies: Vec<(usize, BusItem)> = layout
        .buses
        .iter()
        .enumerate()
        .flat_map(|(b, bus)| {
            bus.joints.iter().map(move |slot| {
                let data = MitReply {
                    motor_id: slot.motor_id,
                    q_rad: 0.3,
                    dq_rad_s: 0.1,
                    tau_nm: 1.0,
                }
                .encode(&slot.ranges);
                (b, BusItem::Frame(CanFrame::new(0, &data).unwrap()))
            })
        })
        .collect();
    c.bench_function("codec/decode_33_replies", |b| {
        b.iter(|| {
            for (bus, item) in &replies {
                black_box(layout.decode(*bus, item));
            }
        })
    });
}

fn sim_bus(c: &mut Criterion) {
    let options = IpcOptions::isolated_for_test("bench-simbus");
    {
        let bus = SimCanBus::new(&options, "can0");
        let mut rx = bus.open_rx(RxFilter::All).unwrap();
        let mut tx = bus.open_tx().unwrap();
        let frames: Vec<CanFrame> = (1..=12u16)
            .map(|id| CanFrame::new(id, &[id as u8; 8]).unwrap())
            .collect();
        c.bench_function("sim_bus/can0_cycle_12_frames", |b| {
            b.iter(|| {
                for frame in &frames {
                    tx.send(frame).unwrap();
                }
                tx.flush().unwrap();
                for _ in 0..12 {
                    black_box(rx.recv(Duration::from_secs(1)).unwrap().expect("frame"));
                }
            })
        });

        let ipc = Ipc::with_node_name(&options, "bench-simbus.baseline").unwrap();
        let mut publisher = ipc
            .publisher_on::<SimCanBatch>("bench-simbus/baseline", SIM_CAN_QOS)
            .unwrap();
        let mut subscriber = ipc
            .subscriber_on::<SimCanBatch>("bench-simbus/baseline", SIM_CAN_QOS)
            .unwrap();
        c.bench_function("sim_bus/baseline_one_sample", |b| {
            b.iter(|| {
                publisher.send_with(1, |batch| batch.n_frames = 12).unwrap();
                black_box(subscriber.latest().unwrap().expect("sample"));
            })
        });
    }
    let _ = cleanup_domain(&options);
}

criterion_group!(benches, codec, sim_bus);
criterion_main!(benches);
