//! The bridge's transmit half: every bus that may transmit gets this cycle's frames (targets,
//! or the damping hold); a failed bus drops its transmitter and reopens it on the retry.

use super::Bridge;

impl Bridge {
    /// Sends this cycle's frames on every bus that may transmit (the damping hold everywhere
    /// with `force_hold`); returns how many replies to expect.
    pub(super) fn transmit(&mut self, now_ns: u64, force_hold: bool) -> usize {
        let fresh = self.cycle.begin(now_ns) && !force_hold;
        let mut expected = 0;
        for b in 0..self.buses.len() {
            if !self.cycle.may_transmit(b, now_ns) {
                continue;
            }
            let Some(tx) = self.transmitters[b].as_mut() else {
                // The transmitter failed earlier; reopen it on the retry.
                match self.buses[b].open_tx() {
                    Ok(tx) => self.transmitters[b] = Some(tx),
                    Err(e) => {
                        tracing::debug!(bus = self.buses[b].name(), "proprio: reopen failed: {e}")
                    }
                }
                continue;
            };
            self.frames.clear();
            let plan = self.cycle.plan_bus(b, fresh, &mut self.frames);
            let (mut sent, mut failed) = (0usize, None);
            for frame in &self.frames {
                match tx.send(frame) {
                    Ok(()) => sent += 1,
                    Err(e) => failed = Some(e),
                }
            }
            if let Err(e) = tx.flush() {
                failed = Some(e);
            }
            expected += sent.saturating_sub(plan.enter_frames);
            let transition = self.cycle.sent(b, sent, failed.as_ref(), now_ns);
            if let Some(error) = failed {
                self.log_transition(b, transition, &error.to_string());
                if self.cycle.bus_down(b) {
                    self.transmitters[b] = None;
                }
            }
        }
        self.cycle.end_transmit(now_ns);
        expected
    }
}
