#!/usr/bin/env python3
"""The executor's chunk transition written with numpy/scipy, for a side-by-side benchmark.

Same construction as daemon/src/executor/stitch.rs: seam position and velocity from the
committed trajectory at s-1, chunk velocity (central difference) at e = s + B; a cubic-Hermite
correction fading the offset to zero over [s-1, e]; W uniformly spaced waypoints (endpoints
included) of the corrected chunk; the clamped cubic spline through them
(scipy.interpolate.make_interp_spline, k=3, first derivatives at both ends) sampled at ticks
s..e-1. Vectorised over the 33 joints.

Usage: stitch_scipy.py CASE.json EATRCTL_OUTPUT.json
  checks that the result equals `eatrctl stitch` on the case, then times one transition.
"""
import json
import sys
import timeit

import numpy as np
from scipy.interpolate import CubicHermiteSpline, make_interp_spline


def transition(c2, c1, a, blend_steps, waypoints):
    """c2, c1: committed rows at s-2, s-1 (shape (dof,)); a: chunk rows at ticks s-1 .. e+1
    (shape (B+3, dof)). Returns the window rows for ticks s .. e-1 (shape (B, dof))."""
    b = blend_steps
    t0, te = -1.0, float(b)
    chunk_ticks = np.arange(-1, b + 2, dtype=float)
    v0 = c1 - c2
    v1 = (a[b + 2] - a[b]) / 2.0
    d0 = c1 - a[0]
    dv0 = v0 - (a[1] - a[0])
    zeros = np.zeros_like(d0)
    correction = CubicHermiteSpline([t0, te], np.stack([d0, zeros]), np.stack([dv0, zeros]))
    u = np.linspace(t0, te, waypoints)
    # Linear interpolation of the chunk rows at the waypoints (all joints at once).
    index = np.clip(np.floor(u).astype(int), -1, b - 1)
    frac = (u - index)[:, None]
    lower = a[index + 1]
    upper = a[index + 2]
    points = lower * (1.0 - frac) + upper * frac + correction(u)
    spline = make_interp_spline(u, points, k=3, bc_type=([(1, v0)], [(1, v1)]))
    return spline(np.arange(0, b, dtype=float))


def main():
    case = json.load(open(sys.argv[1]))
    expected = json.load(open(sys.argv[2]))
    b, w = case["blend_steps"], case["waypoints"]
    s = case["now_tick"] + case["commit_ticks"]
    committed = np.array(case["committed"])
    chunk = np.array(case["chunk"])
    c_start, obs = case["committed_start_tick"], case["chunk_obs_tick"]
    c2, c1 = committed[s - 2 - c_start], committed[s - 1 - c_start]
    a = chunk[s - 1 - obs : s + b + 2 - obs]
    window = transition(c2, c1, a, b, w)
    rust = np.array(expected["trajectory"])[s - expected["start_tick"] : s - expected["start_tick"] + b]
    max_diff = float(np.abs(window - rust).max())
    print(f"scipy vs eatrctl stitch on {sys.argv[1]}: max |difference| = {max_diff:.3e} rad")
    if max_diff > 1e-9:
        sys.exit("the two implementations disagree")
    runs = 2000
    seconds = min(timeit.repeat(lambda: transition(c2, c1, a, b, w), number=runs, repeat=5)) / runs
    import scipy

    print(f"scipy {scipy.__version__} / numpy {np.__version__}: one transition of {a.shape[1]} joints: {seconds * 1e6:.1f} us (best of 5 x {runs})")


if __name__ == "__main__":
    main()
