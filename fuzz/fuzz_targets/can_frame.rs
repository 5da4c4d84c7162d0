//! A frame from the kernel (`can_id`, length, 8 data bytes, as SocketCAN hands it), decoded by
//! the bridge's layout on every bus, and each MIT-mode codec on its bytes.
#![no_main]

use eatr_drivers::can::{
    ActuatorRanges, BusItem, CanLayout, ImuFrame, MitCommand, MitReply, SpecialFrame,
};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

fn layout() -> &'static (CanLayout, ActuatorRanges, usize) {
    static LAYOUT: OnceLock<(CanLayout, ActuatorRanges, usize)> = OnceLock::new();
    LAYOUT.get_or_init(|| {
        let config = eatr_rt_config::Config::load(None).expect("built-in config");
        let ranges = ActuatorRanges::from(&config.robot.actuator_models[0]);
        let buses = config.proprio.buses.len();
        (
            CanLayout::from_config(&config).expect("layout"),
            ranges,
            buses,
        )
    })
}

fuzz_target!(|bytes: &[u8]| {
    if bytes.len() < 13 {
        return;
    }
    let (layout, ranges, buses) = layout();
    let can_id = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
    let len = bytes[4];
    let mut data = [0u8; 8];
    data.copy_from_slice(&bytes[5..13]);
    let item = BusItem::from_raw(can_id, len, data);
    for bus in 0..*buses {
        let _ = layout.decode(bus, &item);
    }
    let tail = &bytes[13..];
    let _ = MitReply::decode(tail, ranges);
    let _ = MitCommand::decode(tail, ranges);
    let _ = ImuFrame::decode(tail);
    let _ = SpecialFrame::decode(tail);
});
