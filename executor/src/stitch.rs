//! Chunk transitions: a local cubic B-spline that carries the committed trajectory into a new
//! chunk (DESIGN §5).
//!
//! For a chunk accepted at tick `now`, with `s = now + commit_ticks` and `e = s + blend_steps`:
//!
//! 1. Ticks before `s` are committed and never change.
//! 2. The seam conditions come from the committed trajectory at `s - 1`: position `c(s-1)` and
//!    velocity `c(s-1) - c(s-2)` (per tick). The end conditions come from the chunk at `e`:
//!    position `a(e)` and its central finite-difference velocity `(a(e+1) - a(e-1)) / 2`
//!    (backward difference when the chunk ends at `e`).
//! 3. **Hermite adjustment**: the chunk over `[s-1, e]` (linear between rows) plus a cubic
//!    Hermite correction that starts at the committed position and velocity offset and fades to
//!    zero offset and zero slope at `e`. It keeps the chunk's shape and matches both ends.
//! 4. **Uniform waypoint sampling**: `waypoints` points of the adjusted curve, equally spaced
//!    over `[s-1, e]`, both endpoints included.
//! 5. **B-spline**: the uniform cubic B-spline through the waypoints with the seam velocity at
//!    `s-1` and the chunk's velocity at `e` as end conditions; sampled at ticks `s..e` it
//!    replaces the window. Ticks from `e` on take the chunk rows unchanged.
//!
//! Every step is linear in the inputs, so for a fixed geometry the whole window is one matrix
//! times `[c(s-2), c(s-1), a(s-1), ..., a(e+1)]` per joint. [`Stitcher::new`] computes that
//! matrix once (by running the construction above on unit inputs); a transition is then a
//! small matrix-vector product per joint, with no allocation.
//!
//! ```
//! use eatr_executor::stitch::{StitchGeometry, StitchInput, Stitcher};
//! let stitcher = Stitcher::new(StitchGeometry { commit_ticks: 1, blend_steps: 8, waypoints: 8 });
//! // One joint: committed at rest at 0.0; the chunk (observed at tick 10) sits at 0.1.
//! let chunk = vec![0.1; 30];
//! let mut out = vec![0.0; 64];
//! let rows = stitcher.stitch(&StitchInput { start_tick: 12, committed_prev2: &[0.0], committed_prev1: &[0.0], obs_tick: 10, chunk: &chunk, rows: 30, dof: 1 }, &mut out).unwrap();
//! assert_eq!(rows, 28);                      // ticks 12..40
//! assert!(out[0] > 0.0 && out[0] < 0.02);    // the window starts gently from the seam
//! assert_eq!(out[8], 0.1);                   // from tick e = 20 on: the chunk, unchanged
//! ```

use nalgebra::{DMatrix, DVector};

/// What a transition joins: the committed seam and the new chunk.
#[derive(Debug, Clone, Copy)]
pub struct StitchInput<'a> {
    /// `s`: the first tick the transition may change (`now + commit_ticks`).
    pub start_tick: u64,
    /// The committed rows at ticks `s - 2` and `s - 1` (the same row twice when there is no
    /// history: zero seam velocity).
    pub committed_prev2: &'a [f64],
    pub committed_prev1: &'a [f64],
    /// Row k of `chunk` targets tick `obs_tick + k`.
    pub obs_tick: u64,
    /// `rows` rows of `dof` values, row-major.
    pub chunk: &'a [f64],
    pub rows: usize,
    pub dof: usize,
}

/// Shape of a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StitchGeometry {
    /// Ticks after the current one that a transition may not change (>= 1).
    pub commit_ticks: usize,
    /// Ticks replaced by the blending spline.
    pub blend_steps: usize,
    /// Waypoints sampled from the adjusted chunk (>= 2, endpoints included).
    pub waypoints: usize,
}

/// Why a chunk cannot be stitched in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StitchReject {
    #[error("the chunk ends at tick {last_tick}, before the end of the blending window at tick {window_end}")]
    TooLate { last_tick: u64, window_end: u64 },
    #[error("the chunk starts at tick {obs_tick}, after the blending window starts at tick {window_start}")]
    FromTheFuture { obs_tick: u64, window_start: u64 },
    #[error("the output holds {capacity} values, the transition needs {needed}")]
    OutputTooSmall { capacity: usize, needed: usize },
}

/// Precomputed transition for one geometry.
#[derive(Debug, Clone)]
pub struct Stitcher {
    geometry: StitchGeometry,
    /// `blend_steps x (blend_steps + 5)`, row-major: end velocity from a central difference.
    central: Vec<f64>,
    /// `blend_steps x (blend_steps + 4)`, row-major: end velocity from a backward difference.
    backward: Vec<f64>,
}

impl Stitcher {
    /// Precomputes the window matrices.
    ///
    /// # Panics
    /// When `blend_steps == 0` or `waypoints < 2` (the config check rejects both).
    pub fn new(geometry: StitchGeometry) -> Self {
        assert!(geometry.blend_steps >= 1 && geometry.waypoints >= 2);
        let b = geometry.blend_steps;
        let matrix = |central: bool| {
            let inputs = if central { b + 5 } else { b + 4 };
            let mut m = vec![0.0; b * inputs];
            for j in 0..inputs {
                let mut x = vec![0.0; inputs];
                x[j] = 1.0;
                let column = window_reference(&geometry, &x, central);
                for (k, v) in column.iter().enumerate() {
                    m[k * inputs + j] = *v;
                }
            }
            m
        };
        Self {
            geometry,
            central: matrix(true),
            backward: matrix(false),
        }
    }

    pub fn geometry(&self) -> StitchGeometry {
        self.geometry
    }

    /// Builds the trajectory from tick `input.start_tick` (`s`, the first uncommitted tick)
    /// to the chunk's last row into `out` (row-major, `dof` values per tick, row r = tick
    /// `s + r`); returns the number of rows written.
    pub fn stitch(&self, input: &StitchInput, out: &mut [f64]) -> Result<usize, StitchReject> {
        let StitchInput {
            start_tick: s,
            committed_prev2,
            committed_prev1,
            obs_tick,
            chunk,
            rows: chunk_rows,
            dof,
        } = *input;
        let b = self.geometry.blend_steps as u64;
        let window_end = s + b;
        let last_tick = obs_tick + chunk_rows as u64 - 1;
        if chunk_rows == 0 || last_tick < window_end {
            return Err(StitchReject::TooLate {
                last_tick: if chunk_rows == 0 { obs_tick } else { last_tick },
                window_end,
            });
        }
        if obs_tick > s {
            return Err(StitchReject::FromTheFuture {
                obs_tick,
                window_start: s,
            });
        }
        let rows = (last_tick + 1 - s) as usize;
        let needed = rows * dof;
        if out.len() < needed {
            return Err(StitchReject::OutputTooSmall {
                capacity: out.len(),
                needed,
            });
        }
        let central = last_tick > window_end;
        let (m, inputs) = if central {
            (&self.central, self.geometry.blend_steps + 5)
        } else {
            (&self.backward, self.geometry.blend_steps + 4)
        };
        // Input i as a row over joints: c(s-2), c(s-1), then the chunk at ticks s-1, s, ...
        // (before the chunk's first row, when obs_tick == s, its first row holds).
        let input_row = |i: usize| -> &[f64] {
            match i {
                0 => &committed_prev2[..dof],
                1 => &committed_prev1[..dof],
                _ => {
                    let tick = s - 1 + (i - 2) as u64;
                    let k = tick.saturating_sub(obs_tick) as usize;
                    &chunk[k * dof..(k + 1) * dof]
                }
            }
        };
        // Window row k = sum over inputs of coefficient x input row: a few saxpys over the
        // joints, which the compiler vectorises.
        for k in 0..self.geometry.blend_steps {
            let window_row = &mut out[k * dof..(k + 1) * dof];
            window_row.fill(0.0);
            for (i, &coefficient) in m[k * inputs..(k + 1) * inputs].iter().enumerate() {
                for (o, x) in window_row.iter_mut().zip(input_row(i)) {
                    *o += coefficient * x;
                }
            }
        }
        // The suffix: chunk rows from the window end on, unchanged.
        let suffix_from = (window_end - obs_tick) as usize;
        let window_rows = self.geometry.blend_steps;
        out[window_rows * dof..needed]
            .copy_from_slice(&chunk[suffix_from * dof..(suffix_from + rows - window_rows) * dof]);
        Ok(rows)
    }
}

/// The window values (ticks `s..s+B`) of one joint, computed step by step as the module doc
/// describes. `x = [c(s-2), c(s-1), a(s-1), a(s), ..., a(e), (a(e+1) if central)]`.
///
/// This is the reference the precomputed matrices are built from, and what tests compare
/// the fast path against.
pub fn window_reference(geometry: &StitchGeometry, x: &[f64], central: bool) -> Vec<f64> {
    let b = geometry.blend_steps as f64;
    let w = geometry.waypoints;
    // Time in ticks relative to s: the spline spans [t0, te] = [-1, B].
    let t0 = -1.0;
    let te = b;
    let span = te - t0;
    let c2 = x[0];
    let c1 = x[1];
    let chunk = |k: i64| x[(k + 3) as usize]; // k = -1 ..= B (+1)
    let chunk_linear = |t: f64| {
        let k = t.floor().min(b - 1.0).max(-1.0);
        let frac = t - k;
        let k = k as i64;
        chunk(k) * (1.0 - frac) + chunk(k + 1) * frac
    };
    let v0 = c1 - c2;
    let v1 = if central {
        (chunk(geometry.blend_steps as i64 + 1) - chunk(geometry.blend_steps as i64 - 1)) / 2.0
    } else {
        chunk(geometry.blend_steps as i64) - chunk(geometry.blend_steps as i64 - 1)
    };
    // Hermite correction: offset d0 and slope dv0 at t0, fading to 0 and 0 at te.
    let d0 = c1 - chunk(-1);
    let dv0 = v0 - (chunk(0) - chunk(-1));
    let correction = |t: f64| {
        let tau = (t - t0) / span;
        let h00 = 2.0 * tau.powi(3) - 3.0 * tau.powi(2) + 1.0;
        let h10 = tau.powi(3) - 2.0 * tau.powi(2) + tau;
        h00 * d0 + h10 * span * dv0
    };
    let spacing = span / (w - 1) as f64;
    let waypoints: Vec<f64> = (0..w)
        .map(|i| {
            let t = t0 + spacing * i as f64;
            chunk_linear(t) + correction(t)
        })
        .collect();

    // Uniform cubic B-spline through the waypoints: control points b_{-1} ..= b_{w}.
    let n = w + 2;
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut rhs = DVector::<f64>::zeros(n);
    for i in 0..w {
        a[(i, i)] = 1.0 / 6.0;
        a[(i, i + 1)] = 4.0 / 6.0;
        a[(i, i + 2)] = 1.0 / 6.0;
        rhs[i] = waypoints[i];
    }
    a[(w, 0)] = -1.0 / (2.0 * spacing);
    a[(w, 2)] = 1.0 / (2.0 * spacing);
    rhs[w] = v0;
    a[(w + 1, w - 1)] = -1.0 / (2.0 * spacing);
    a[(w + 1, w + 1)] = 1.0 / (2.0 * spacing);
    rhs[w + 1] = v1;
    let control = a
        .lu()
        .solve(&rhs)
        .expect("the B-spline interpolation system is non-singular");

    (0..geometry.blend_steps)
        .map(|k| {
            let u = (k as f64 - t0) / spacing;
            let segment = (u.floor() as usize).min(w - 2);
            let f = u - segment as f64;
            let basis = [
                (1.0 - f).powi(3) / 6.0,
                (3.0 * f.powi(3) - 6.0 * f.powi(2) + 4.0) / 6.0,
                (-3.0 * f.powi(3) + 3.0 * f.powi(2) + 3.0 * f + 1.0) / 6.0,
                f.powi(3) / 6.0,
            ];
            (0..4).map(|j| basis[j] * control[segment + j]).sum()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const GEOMETRY: StitchGeometry = StitchGeometry {
        commit_ticks: 1,
        blend_steps: 8,
        waypoints: 8,
    };

    #[test]
    fn the_matrix_reproduces_the_step_by_step_construction() {
        let stitcher = Stitcher::new(GEOMETRY);
        let x: Vec<f64> = (0..13).map(|i| (i as f64 * 0.37).sin()).collect();
        let reference = window_reference(&GEOMETRY, &x, true);
        // Lay x out as committed rows and a chunk observed at s - 1.
        let s = 100;
        let chunk = &x[2..];
        let mut out = vec![0.0; 64];
        let rows = stitcher
            .stitch(
                &StitchInput {
                    start_tick: s,
                    committed_prev2: &x[0..1],
                    committed_prev1: &x[1..2],
                    obs_tick: s - 1,
                    chunk,
                    rows: chunk.len(),
                    dof: 1,
                },
                &mut out,
            )
            .unwrap();
        assert_eq!(rows, chunk.len() - 1);
        for (k, r) in reference.iter().enumerate() {
            assert!((out[k] - r).abs() < 1e-12, "row {k}: {} vs {r}", out[k]);
        }
    }

    #[test]
    fn a_chunk_that_continues_the_trajectory_is_reproduced() {
        // Committed and chunk are the same straight line: the window must be that line.
        let stitcher = Stitcher::new(GEOMETRY);
        let line = |tick: u64| 0.01 * tick as f64;
        let s = 50;
        let obs = 45;
        let chunk: Vec<f64> = (0..30).map(|k| line(obs + k)).collect();
        let mut out = vec![0.0; 64];
        stitcher
            .stitch(
                &StitchInput {
                    start_tick: s,
                    committed_prev2: &[line(s - 2)],
                    committed_prev1: &[line(s - 1)],
                    obs_tick: obs,
                    chunk: &chunk,
                    rows: 30,
                    dof: 1,
                },
                &mut out,
            )
            .unwrap();
        for k in 0..8 {
            assert!(
                (out[k] - line(s + k as u64)).abs() < 1e-12,
                "tick {}",
                s + k as u64
            );
        }
    }

    #[test]
    fn the_window_meets_both_ends() {
        let stitcher = Stitcher::new(GEOMETRY);
        let s = 10;
        let chunk: Vec<f64> = (0..30).map(|k| 0.5 + 0.02 * k as f64).collect();
        let mut out = vec![0.0; 64];
        stitcher
            .stitch(
                &StitchInput {
                    start_tick: s,
                    committed_prev2: &[0.0],
                    committed_prev1: &[0.0],
                    obs_tick: 9,
                    chunk: &chunk,
                    rows: 30,
                    dof: 1,
                },
                &mut out,
            )
            .unwrap();
        // Starts from rest at 0: the first step is small.
        assert!(out[0].abs() < 0.05, "{}", out[0]);
        // The last window row leads into the chunk with the chunk's slope.
        let last_window = out[7];
        let first_suffix = out[8];
        assert_eq!(first_suffix, chunk[(s + 8 - 9) as usize]);
        assert!(
            (first_suffix - last_window - 0.02).abs() < 0.02,
            "{last_window} {first_suffix}"
        );
    }

    #[test]
    fn late_and_future_chunks_are_rejected() {
        let stitcher = Stitcher::new(GEOMETRY);
        let chunk = vec![0.0; 30];
        let mut out = vec![0.0; 64];
        assert_eq!(
            stitcher.stitch(
                &StitchInput {
                    start_tick: 30,
                    committed_prev2: &[0.0],
                    committed_prev1: &[0.0],
                    obs_tick: 0,
                    chunk: &chunk,
                    rows: 30,
                    dof: 1
                },
                &mut out
            ),
            Err(StitchReject::TooLate {
                last_tick: 29,
                window_end: 38
            })
        );
        assert_eq!(
            stitcher.stitch(
                &StitchInput {
                    start_tick: 30,
                    committed_prev2: &[0.0],
                    committed_prev1: &[0.0],
                    obs_tick: 31,
                    chunk: &chunk,
                    rows: 30,
                    dof: 1
                },
                &mut out
            ),
            Err(StitchReject::FromTheFuture {
                obs_tick: 31,
                window_start: 30
            })
        );
    }
}
