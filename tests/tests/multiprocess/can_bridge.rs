//! The CAN scenario (see `eatr_tests::can_scenario`) on the shared-memory simulation bus: the
//! bridge, the simulated actuators and every fault case, through the same codec path the HIL
//! run takes over kernel SocketCAN.

use eatr_tests::can_scenario::{CanSystem, Report, Settings, Transport};

#[test]
fn bridge_tracks_commands_and_survives_corrupt_frames_a_dead_motor_and_bus_off() {
    let nominal_s = std::env::var("EATR_CAN_NOMINAL_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8.0);
    let system = CanSystem::start(
        "can",
        Settings {
            transport: Transport::Sim,
            nominal_s,
            bus_rate_hz: 200.0,
            patience: 1.0,
        },
    );
    let mut report = Report::default();
    system.run(&mut report);
    assert!(
        report.all_passed(),
        "failed checks:\n{}",
        report.failures().join("\n")
    );
}
