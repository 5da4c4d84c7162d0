//! One bus's health: state transitions after bus-off or a dead interface, when a failed bus
//! is probed again, frame counters and the measured bus load.

use eatr_shm_schema::BusCounters;

use super::bridge::Decoded;

/// Where a bus stands, as [`BusCounters::bus_state`] reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum BusState {
    Active = 0,
    ErrorPassive = 1,
    BusOff = 2,
    Down = 3,
}

/// One bus's health: state transitions, retry timing after a failure, counters and load.
#[derive(Debug, Clone)]
pub struct BusMonitor {
    pub state: BusState,
    retry_ns: u64,
    retry_at_ns: u64,
    bitrate_bps: u32,
    /// Bits on the wire in the current load window and when it began.
    window_bits: u64,
    window_start_ns: u64,
    pub counters: BusCounters,
    /// Times the bus came back after a bus-off or an outage.
    pub recoveries: u64,
    /// Times the bus went bus-off or down.
    pub failures: u64,
    /// Sends refused because the transmit queue was full.
    pub tx_queue_full: u64,
}

/// What happened to a bus in one event, for the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusTransition {
    None,
    Failed(BusState),
    Recovered,
}

impl BusMonitor {
    pub fn new(bitrate_bps: u32, retry_ms: f64, now_ns: u64) -> Self {
        Self {
            state: BusState::Active,
            retry_ns: (retry_ms * 1e6) as u64,
            retry_at_ns: 0,
            bitrate_bps,
            window_bits: 0,
            window_start_ns: now_ns,
            counters: BusCounters::default(),
            recoveries: 0,
            failures: 0,
            tx_queue_full: 0,
        }
    }

    /// Whether this cycle should transmit: always when the bus works, once per retry period
    /// after a failure (the probe that finds out whether it is back).
    pub fn should_transmit(&mut self, now_ns: u64) -> bool {
        match self.state {
            BusState::Active | BusState::ErrorPassive => true,
            BusState::BusOff | BusState::Down => {
                if now_ns >= self.retry_at_ns {
                    self.retry_at_ns = now_ns + self.retry_ns;
                    true
                } else {
                    false
                }
            }
        }
    }

    fn fail(&mut self, state: BusState, now_ns: u64) -> BusTransition {
        let was_failed = matches!(self.state, BusState::BusOff | BusState::Down);
        self.state = state;
        self.retry_at_ns = now_ns + self.retry_ns;
        if was_failed {
            BusTransition::None
        } else {
            self.failures += 1;
            BusTransition::Failed(state)
        }
    }

    fn recover(&mut self) -> BusTransition {
        if matches!(self.state, BusState::BusOff | BusState::Down) {
            self.state = BusState::Active;
            self.recoveries += 1;
            BusTransition::Recovered
        } else {
            self.state = BusState::Active;
            BusTransition::None
        }
    }

    /// A frame of `data_bytes` went out.
    pub fn sent(&mut self, data_bytes: usize) {
        self.counters.frames_tx += 1;
        self.window_bits += u64::from(eatr_rt_config::busload::frame_bits(data_bytes as u32));
    }

    /// The interface refused a send.
    pub fn send_failed(&mut self, error: &super::TxError, now_ns: u64) -> BusTransition {
        match error {
            super::TxError::QueueFull => {
                self.tx_queue_full += 1;
                BusTransition::None
            }
            super::TxError::Down(_) | super::TxError::Other(_) => self.fail(BusState::Down, now_ns),
        }
    }

    /// The receive side lost the interface.
    pub fn receive_failed(&mut self, now_ns: u64) -> BusTransition {
        self.fail(BusState::Down, now_ns)
    }

    /// Accounts for one received item.
    pub fn received(&mut self, decoded: &Decoded, data_bytes: usize, now_ns: u64) -> BusTransition {
        match decoded {
            Decoded::Error(error) => {
                self.counters.error_frames += 1;
                if error.is_bus_off() {
                    self.fail(BusState::BusOff, now_ns)
                } else if error.is_restarted() {
                    self.recover()
                } else if error.is_error_passive() {
                    if self.state == BusState::Active {
                        self.state = BusState::ErrorPassive;
                    }
                    BusTransition::None
                } else {
                    BusTransition::None
                }
            }
            Decoded::Invalid(_) => {
                self.counters.frames_rx += 1;
                self.counters.decode_errors += 1;
                self.window_bits +=
                    u64::from(eatr_rt_config::busload::frame_bits(data_bytes as u32));
                BusTransition::None
            }
            Decoded::Reply { .. } | Decoded::Imu { .. } | Decoded::Ignored => {
                self.counters.frames_rx += 1;
                self.window_bits +=
                    u64::from(eatr_rt_config::busload::frame_bits(data_bytes as u32));
                // A reply proves the bus carries traffic again.
                if matches!(decoded, Decoded::Reply { .. }) {
                    self.recover()
                } else {
                    BusTransition::None
                }
            }
        }
    }

    /// Closes the load window once a second; returns the counters to publish.
    pub fn counters(&mut self, now_ns: u64) -> BusCounters {
        let elapsed_ns = now_ns.saturating_sub(self.window_start_ns);
        if elapsed_ns >= 1_000_000_000 {
            let capacity_bits = f64::from(self.bitrate_bps.max(1)) * elapsed_ns as f64 / 1e9;
            self.counters.load_permille =
                (1000.0 * self.window_bits as f64 / capacity_bits).round() as u32;
            self.window_bits = 0;
            self.window_start_ns = now_ns;
        }
        self.counters.bus_state = self.state as u32;
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[allow(unused_imports)]
    use crate::can::bridge::*;
    use crate::can::frame::BusError;
    #[allow(unused_imports)]
    use crate::can::frame::{err_class, BusItem, CanFrame};
    use crate::can::mit::MitReply;
    use eatr_rt_config::Config;
    #[allow(unused_imports)]
    use eatr_shm_schema::ZeroValid;

    fn config() -> Config {
        Config::load(None).expect("built-in config")
    }

    fn reply_frame(layout: &CanLayout, bus: usize, motor_id: u8, q_rad: f64) -> BusItem {
        let slot = layout.buses[bus].slot(motor_id).expect("configured motor");
        let data = MitReply {
            motor_id,
            q_rad,
            dq_rad_s: 0.5,
            tau_nm: -1.0,
        }
        .encode(&slot.ranges);
        BusItem::Frame(CanFrame::new(layout.feedback_id, &data).unwrap())
    }

    #[test]
    fn a_failed_bus_is_probed_each_retry_period_and_recovers_on_a_reply() {
        let layout = CanLayout::from_config(&config()).unwrap();
        let ms = 1_000_000u64;
        let mut monitor = BusMonitor::new(1_000_000, 500.0, 0);
        assert!(monitor.should_transmit(0));
        let off = Decoded::Error(BusError::bus_off());
        assert_eq!(
            monitor.received(&off, 8, 10 * ms),
            BusTransition::Failed(BusState::BusOff)
        );
        assert_eq!(monitor.counters.error_frames, 1);
        assert!(!monitor.should_transmit(20 * ms));
        assert!(
            monitor.should_transmit(510 * ms),
            "probe after the retry period"
        );
        assert!(!monitor.should_transmit(520 * ms), "one probe per period");
        let reply = layout.decode(0, &reply_frame(&layout, 0, 1, 0.0));
        assert_eq!(
            monitor.received(&reply, 6, 600 * ms),
            BusTransition::Recovered
        );
        assert_eq!(
            (monitor.state, monitor.recoveries, monitor.failures),
            (BusState::Active, 1, 1)
        );
        // A dead interface: down, then back with a restart frame.
        assert_eq!(
            monitor.send_failed(&crate::can::TxError::Down("gone".into()), 700 * ms),
            BusTransition::Failed(BusState::Down)
        );
        assert_eq!(monitor.counters(800 * ms).bus_state, BusState::Down as u32);
        let restarted = Decoded::Error(BusError {
            class: err_class::RESTARTED,
            data: [0; 8],
        });
        assert_eq!(
            monitor.received(&restarted, 8, 900 * ms),
            BusTransition::Recovered
        );
        // A full queue is counted, not a failure.
        assert_eq!(
            monitor.send_failed(&crate::can::TxError::QueueFull, 950 * ms),
            BusTransition::None
        );
        assert_eq!(monitor.tx_queue_full, 1);
    }

    #[test]
    fn bus_load_is_measured_over_one_second_windows() {
        let mut monitor = BusMonitor::new(1_000_000, 500.0, 0);
        // 12 commands and 12 replies per cycle at 200 Hz, as can0 of the default layout.
        let layout = CanLayout::from_config(&config()).unwrap();
        let reply = layout.decode(0, &reply_frame(&layout, 0, 1, 0.0));
        for _ in 0..200 * 12 {
            monitor.sent(8);
            monitor.received(&reply, 6, 0);
        }
        let counters = monitor.counters(1_000_000_000);
        // (135 + 115) bits x 2400 = 600 kbit/s.
        assert_eq!(counters.load_permille, 600);
        assert_eq!(counters.frames_tx, 2400);
    }
}
