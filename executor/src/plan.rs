//! The executor's tick-indexed plan: one row of joint targets per tick, from a few
//! ticks of history (the seam velocity of the next transition) to the end of the plan.
//! Fixed capacity, allocated once; nothing allocates per tick.

use eatr_shm_schema::{MAX_DOF, MAX_HORIZON};

/// Ticks of history kept behind the current tick.
pub const HISTORY_TICKS: u64 = 4;

/// Rows the buffer can hold: history, a full chunk and room for the committed prefix.
pub const CAPACITY_ROWS: usize = HISTORY_TICKS as usize + 2 * MAX_HORIZON + 8;

/// Planned joint targets by tick.
#[derive(Debug, Clone)]
pub struct TickPlan {
    dof: usize,
    start_tick: u64,
    rows: usize,
    data: Vec<f64>,
}

impl TickPlan {
    pub fn new(dof: usize) -> Self {
        assert!(dof <= MAX_DOF);
        Self {
            dof,
            start_tick: 0,
            rows: 0,
            data: vec![0.0; CAPACITY_ROWS * dof],
        }
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// First tick held.
    pub fn start_tick(&self) -> u64 {
        self.start_tick
    }

    /// One past the last tick held.
    pub fn end_tick(&self) -> u64 {
        self.start_tick + self.rows as u64
    }

    /// The row of `tick`.
    pub fn row(&self, tick: u64) -> Option<&[f64]> {
        let index = tick.checked_sub(self.start_tick)? as usize;
        (index < self.rows).then(|| &self.data[index * self.dof..(index + 1) * self.dof])
    }

    /// Empties the buffer.
    pub fn clear(&mut self) {
        self.rows = 0;
    }

    /// Makes `row` the only row, at `tick`.
    pub fn reset(&mut self, tick: u64, row: &[f64]) {
        self.start_tick = tick;
        self.rows = 1;
        self.data[..self.dof].copy_from_slice(&row[..self.dof]);
    }

    /// Appends a row at `end_tick()`; drops the oldest when full.
    pub fn push(&mut self, row: &[f64]) {
        if self.rows == CAPACITY_ROWS {
            self.drop_before(self.start_tick + 1);
        }
        let at = self.rows * self.dof;
        self.data[at..at + self.dof].copy_from_slice(&row[..self.dof]);
        self.rows += 1;
    }

    /// Drops rows of ticks before `tick`.
    pub fn drop_before(&mut self, tick: u64) {
        if tick <= self.start_tick {
            return;
        }
        let drop = ((tick - self.start_tick) as usize).min(self.rows);
        self.data
            .copy_within(drop * self.dof..self.rows * self.dof, 0);
        self.rows -= drop;
        self.start_tick += drop as u64;
    }

    /// Keeps the rows before `from_tick` and replaces everything from it on with `rows`
    /// (`dof` values per tick). `from_tick` must be within or right after the held rows.
    pub fn replace_from(&mut self, from_tick: u64, rows: &[f64]) {
        assert!(from_tick >= self.start_tick && from_tick <= self.end_tick());
        let keep = (from_tick - self.start_tick) as usize;
        let new_rows = rows.len() / self.dof;
        let overflow = (keep + new_rows).saturating_sub(CAPACITY_ROWS);
        if overflow > 0 {
            self.drop_before(self.start_tick + overflow as u64);
        }
        let keep = (from_tick - self.start_tick) as usize;
        let at = keep * self.dof;
        self.data[at..at + rows.len()].copy_from_slice(rows);
        self.rows = keep + new_rows;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_found_by_tick() {
        let mut t = TickPlan::new(2);
        t.reset(10, &[1.0, 2.0]);
        t.push(&[3.0, 4.0]);
        assert_eq!(t.row(11), Some(&[3.0, 4.0][..]));
        assert_eq!(t.row(9), None);
        assert_eq!(t.row(12), None);
        t.replace_from(11, &[5.0, 6.0, 7.0, 8.0]);
        assert_eq!(t.end_tick(), 13);
        assert_eq!(t.row(10), Some(&[1.0, 2.0][..]));
        assert_eq!(t.row(12), Some(&[7.0, 8.0][..]));
        t.drop_before(12);
        assert_eq!(t.start_tick(), 12);
        assert_eq!(t.row(12), Some(&[7.0, 8.0][..]));
    }

    #[test]
    fn a_full_buffer_drops_its_oldest_rows() {
        let mut t = TickPlan::new(1);
        t.reset(0, &[0.0]);
        for i in 1..(CAPACITY_ROWS as u64 + 10) {
            t.push(&[i as f64]);
        }
        assert_eq!(t.end_tick() - t.start_tick(), CAPACITY_ROWS as u64);
        let last = t.end_tick() - 1;
        assert_eq!(t.row(last), Some(&[last as f64][..]));
    }
}
