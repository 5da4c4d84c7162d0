#!/usr/bin/env bash
# The same policy through the running system and in lockstep, on the same scenes, in one run
# (BENCHMARKS.md, "Lockstep and live"): `eatrctl sim eval --live` (each trial a whole
# `eatrd up --sim`, the sequencer and `eatr-task-monitor --sim-truth`, docs/evaluation.md),
# then `eatrctl sim eval` in lockstep on the same seeds, and the two side by side.
#
#   tools/bench/system_episodes.sh [WEIGHTS|expert] [FIRST_SEED] [SCENES] [TIMEOUT_S] [CONDITION]
#
# Defaults: models/eatr-tiny-bottle-to-basket.safetensors, seeds 0..9, 45 s per scene, clean.
# Uses target/release/{eatrd,eatrctl,eatr-task-monitor} built with --features eatr-sim/mujoco.
# Reports and each live trial's logs stay under $OUT (default: a new temporary directory).
# The live system is not deterministic (chunks meet ticks by the wall clock): compare rates,
# not scenes.
set -euo pipefail
cd "$(dirname "$0")/../.."
WEIGHTS="${1:-models/eatr-tiny-bottle-to-basket.safetensors}"
FIRST="${2:-0}"
SCENES="${3:-10}"
TIMEOUT_S="${4:-45}"
CONDITION="${5:-clean}"
OUT="${OUT:-$(mktemp -d)}"
mkdir -p "$OUT"
B=target/release
for bin in eatrd eatrctl eatr-task-monitor; do
    [[ -x $B/$bin ]] || { echo "system_episodes: $B/$bin missing: build with --features eatr-sim/mujoco" >&2; exit 2; }
done
if [[ $WEIGHTS == expert ]]; then
    policy=(--policy expert)
else
    [[ -f $WEIGHTS ]] || { echo "system_episodes: $WEIGHTS: no such weights file" >&2; exit 2; }
    policy=(--weights "$WEIGHTS")
fi
common=("${policy[@]}" --trials "$SCENES" --seed "$FIRST" --timeout-s "$TIMEOUT_S" --condition "$CONDITION")

echo "# $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs, Linux $(uname -r), $(date -u +%F)"
echo "# $WEIGHTS, $CONDITION, seeds $FIRST..$((FIRST + SCENES - 1)), $TIMEOUT_S s per scene, reports in $OUT"
"$B/eatrctl" sim eval "${common[@]}" --live --out "$OUT/live.json"
"$B/eatrctl" sim eval "${common[@]}" --jobs 2 --out "$OUT/lockstep.json"
python3 - "$OUT/live.json" "$OUT/lockstep.json" <<'PY'
import json, sys
live, lock = (json.load(open(p)) for p in sys.argv[1:3])
def done(t):
    return sum(s["done"] for s in t["subtasks"])
def fmt(x):
    return "-" if x is None else f"{x:.1f}"
print("| seed | live: subtasks, success, grasp s, total s | lockstep: subtasks, success, grasp s, total s |")
print("|---:|---|---|")
for a, b in zip(live["trials"], lock["trials"]):
    row = lambda t: f"{done(t)}/5, {'yes' if t['success'] else 'no'}, {fmt(t['t_grasp_s'])}, {fmt(t['t_total_s'])}"
    print(f"| {a['seed']} | {row(a)} | {row(b)} |")
for name, r in (("live", live), ("lockstep", lock)):
    s = r["summary"]
    f, g = s["full_task_success"], s["grasp_success"]
    print(f"{name}: full task {f['k']}/{f['n']} (95% {f['lo']:.2f}-{f['hi']:.2f}), grasp {g['k']}/{g['n']}")
PY
