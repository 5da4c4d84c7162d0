//! Estimated load of each CAN bus from the configured layout and rates.
//!
//! Each bus cycle sends every joint one MIT-mode command (8 data bytes) and gets one reply
//! (6 data bytes); the IMU adds one unsolicited 8-byte frame per IMU period on its bus. Frame
//! lengths are those of classic CAN with an 11-bit identifier, including worst-case bit
//! stuffing and the 3-bit interframe space, so the estimate errs on the safe side.

use crate::model::Config;

/// Bits on the wire of one classic CAN data frame with an 11-bit id and `data_bytes` bytes,
/// worst-case stuffing and interframe space included.
pub fn frame_bits(data_bytes: u32) -> u32 {
    // SOF, id, RTR, IDE, r0, DLC, data, CRC: the stuffed region.
    let stuffed = 1 + 11 + 1 + 1 + 1 + 4 + 8 * data_bytes + 15;
    let worst_case_stuff_bits = (stuffed - 1) / 4;
    // CRC delimiter, ACK slot and delimiter, EOF, interframe space.
    stuffed + worst_case_stuff_bits + 1 + 2 + 7 + 3
}

/// Load of one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    pub bus_index: usize,
    pub bus: String,
    pub joints: usize,
    pub carries_imu: bool,
    /// Bits per second the layout puts on the bus.
    pub bits_per_s: f64,
    /// `bits_per_s` as a percentage of the bus bit rate.
    pub load_pct: f64,
}

/// The estimated load of every configured bus.
pub fn estimate(config: &Config) -> Vec<BusLoad> {
    let per_joint_bits = f64::from(frame_bits(8) + frame_bits(6));
    let imu_bits = f64::from(frame_bits(8));
    config
        .proprio
        .buses
        .iter()
        .enumerate()
        .map(|(bus_index, bus)| {
            let joints = config
                .robot
                .joints
                .iter()
                .filter(|j| j.bus == bus.name)
                .count();
            let carries_imu = config.proprio.imu_bus == bus.name;
            let mut bits_per_s = joints as f64 * per_joint_bits * config.proprio.bus_rate_hz;
            if carries_imu {
                bits_per_s += imu_bits * config.proprio.imu_rate_hz;
            }
            let load_pct = 100.0 * bits_per_s / f64::from(bus.bitrate_bps.max(1));
            BusLoad {
                bus_index,
                bus: bus.name.clone(),
                joints,
                carries_imu,
                bits_per_s,
                load_pct,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_lengths_match_the_can_standard() {
        // 47 fixed bits + 8 per data byte before stuffing (ISO 11898-1, standard frame).
        assert_eq!(frame_bits(0), 47 + 8);
        assert_eq!(frame_bits(8), 111 + 24);
        assert_eq!(frame_bits(6), 95 + 20);
    }
}
