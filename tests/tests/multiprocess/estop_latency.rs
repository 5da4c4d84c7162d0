//! E-stop latency, request to damping on the bus: `eatr/control` e-stop sent from this
//! process (with its alarm on `eatr/control/estop`), then the first damping MIT frame of the
//! bridge on the simulated CAN bus `can0` (the alarm: the bridge's next cycle) and the first
//! damping command of the executor (its next tick). Prints the numbers (BENCHMARKS.md, "E-stop");
//! asserts only what must hold: every e-stop is answered, the executor's next command damps,
//! and damping frames (zero stiffness) reach the bus where stiff frames were before.

use eatr_shm_schema::control_port::ControlClient;
use eatr_shm_schema::ipc::{monotonic_ns, Ipc};
use eatr_shm_schema::services::{
    sim_can_service_name, ExecutorStateTopic, JointCommandTopic, SIM_CAN_QOS,
};
use eatr_shm_schema::{ControlKind, Mode, SimCanBatch};
use eatr_tests::{wait_for, TestSystem};
use std::time::Duration;

/// `kp` code of an MIT command frame (12 bits after position and velocity); 0 = no stiffness.
fn kp_code(data: &[u8; 8]) -> u16 {
    (u16::from(data[3] & 0x0F) << 8) | u16::from(data[4])
}

/// An MIT command frame to a motor (ids 1..12 on can0), not a special frame.
fn is_command(can_id: u32, len: u8, data: &[u8; 8]) -> bool {
    (1..=12).contains(&can_id) && len == 8 && data[..7] != [0xFF; 7]
}

#[test]
fn estop_reaches_the_bus_as_damping_within_one_tick() {
    let mut sys = TestSystem::new("estop-latency", |t| t);
    let ipc = Ipc::with_node_name(
        &sys.options,
        &format!("{}.test", sys.options.service_prefix),
    )
    .unwrap();
    sys.spawn_eatrd_logged(&["up", "--sim"]);
    let mut states = ipc.subscriber::<ExecutorStateTopic>().unwrap();
    let mut commands = ipc.subscriber::<JointCommandTopic>().unwrap();
    let mut bus = ipc
        .subscriber_on::<SimCanBatch>(
            &sim_can_service_name(&sys.options.service_prefix, "can0"),
            SIM_CAN_QOS,
        )
        .unwrap();
    let mut client = ControlClient::new(&ipc).unwrap();
    let running = |states: &mut eatr_shm_schema::ipc::Subscriber<_>| {
        wait_for(Duration::from_secs(30), || {
            states
                .latest()
                .unwrap()
                .filter(|s: &eatr_shm_schema::ExecutorState| s.mode() == Ok(Mode::Running))
        })
    };
    running(&mut states).unwrap_or_else(|| panic!("not running:\n{}", sys.log_tail(30)));

    let (mut to_command_us, mut to_bus_us) = (Vec::new(), Vec::new());
    for round in 0..10u64 {
        // Stiff frames on the bus before the e-stop: the check below means something.
        let mut stiff = false;
        wait_for(Duration::from_secs(2), || {
            bus.for_each(|b| {
                stiff |= b
                    .frames()
                    .iter()
                    .any(|f| is_command(f.can_id, f.len, &f.data) && kp_code(&f.data) > 0)
            })
            .unwrap();
            stiff.then_some(())
        })
        .unwrap_or_else(|| panic!("round {round}: no stiff command frames while running"));
        // Spread the requests over the tick (the loop above ends just after a bus cycle that
        // follows an executor tick): a phase from a fixed sequence over 0..100 ms.
        std::thread::sleep(Duration::from_micros((round * 37_003 + 11_000) % 100_000));
        let _ = commands.for_each(|_| {});
        let requested_ns = monotonic_ns();
        let answer = client
            .request(ControlKind::Estop, "", Duration::from_secs(2))
            .unwrap();
        assert_eq!(answer.accepted, 1, "{:?}", answer.message());
        // The bridge damps on the requester's alarm, before the executor's next tick.
        let bus_ns = wait_for(Duration::from_secs(2), || {
            let mut at = None;
            bus.for_each(|b| {
                let damping = b
                    .frames()
                    .iter()
                    .any(|f| is_command(f.can_id, f.len, &f.data) && kp_code(&f.data) == 0);
                if at.is_none() && damping && b.header.t_ns >= requested_ns {
                    at = Some(b.header.t_ns);
                }
            })
            .unwrap();
            at
        })
        .expect("damping frames on can0");
        let command_ns = wait_for(Duration::from_secs(2), || {
            let mut at = None;
            commands
                .for_each(|c| {
                    if at.is_none() && c.mode() == Ok(Mode::Estop) {
                        assert!(c.kp_nm_per_rad[..33].iter().all(|&kp| kp == 0.0));
                        at = Some(c.header.t_ns);
                    }
                })
                .unwrap();
            at
        })
        .expect("a damping command");
        to_command_us.push(command_ns.saturating_sub(requested_ns) / 1000);
        to_bus_us.push(bus_ns.saturating_sub(requested_ns) / 1000);
        let answer = client
            .request(ControlKind::Resume, "", Duration::from_secs(2))
            .unwrap();
        assert_eq!(answer.accepted, 1, "{:?}", answer.message());
        running(&mut states).expect("running again after resume");
    }
    to_command_us.sort_unstable();
    to_bus_us.sort_unstable();
    let tick_us = 1e6 / 10.0;
    println!(
        "e-stop latency over {} e-stops (tick {tick_us:.0} us): request -> damping command \
         p50 {} us max {} us; request -> damping frame on can0 p50 {} us max {} us",
        to_bus_us.len(),
        to_command_us[to_command_us.len() / 2],
        to_command_us.last().unwrap(),
        to_bus_us[to_bus_us.len() / 2],
        to_bus_us.last().unwrap()
    );
}
