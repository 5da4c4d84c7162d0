#!/usr/bin/env bash
# A trained network against the untrained one in lockstep episodes of the MuJoCo task
# (BENCHMARKS.md, "Trained against untrained"): expert demonstrations from seed 1000 up, a
# training run, then both networks on evaluation seeds 0.. that no demonstration used.
#
#   tools/bench/trained_vs_untrained.sh [PRESET] [EPISODES] [STEPS] [EVAL_EPISODES] [TIMEOUT_S]
#
# Defaults: tiny, 40 demonstrations, 4000 steps (batch 16, lr 1e-3), 10 evaluation episodes
# of at most 60 s. Uses target/release/eatrctl built with --features eatr-sim/mujoco. Writes
# everything under $OUT (default: a new temporary directory, kept) and prints a summary.
set -euo pipefail
cd "$(dirname "$0")/../.."
PRESET="${1:-tiny}"
EPISODES="${2:-40}"
STEPS="${3:-4000}"
EVAL="${4:-10}"
TIMEOUT_S="${5:-60}"
E=target/release/eatrctl
OUT="${OUT:-$(mktemp -d)}"
mkdir -p "$OUT"
echo "trained_vs_untrained: $PRESET, $EPISODES demonstrations, $STEPS steps -> $OUT" >&2
[ -d "$OUT/demo" ] || "$E" demo --episodes "$EPISODES" --seed 1000 --out "$OUT/demo"
"$E" dataset info "$OUT/demo"
[ -f "$OUT/trained.safetensors" ] || /usr/bin/time -f "train: %e s wall" "$E" train \
    --dataset "$OUT/demo" --variant eatr --preset "$PRESET" --steps "$STEPS" --batch 16 \
    --lr 1e-3 --seed 0 --log "$OUT/train.jsonl" --log-every 20 --out "$OUT/trained.safetensors"
"$E" model init --variant eatr --preset "$PRESET" --seed 0 --out "$OUT/untrained.safetensors" >/dev/null
# Both at once, one thread each (the machine's two cores).
for which in untrained trained; do
    RAYON_NUM_THREADS=1 "$E" sim episode --policy model --weights "$OUT/$which.safetensors" \
        --seed 0 --episodes "$EVAL" --timeout-s "$TIMEOUT_S" --json >"$OUT/eval-$which.jsonl" \
        2>"$OUT/eval-$which.err" &
done
wait
cat "$OUT"/eval-*.err >&2
python3 - "$OUT" <<'EOF'
import json, sys
out = sys.argv[1]
for which in ("untrained", "trained"):
    rows = [json.loads(line) for line in open(f"{out}/eval-{which}.jsonl")]
    done = {}
    for r in rows:
        for s in r["subtasks"]:
            done[s["name"]] = done.get(s["name"], 0) + int(s["done"])
    clamps = sum(r["executor_clamps"] for r in rows) / max(1, sum(r["sim_s"] for r in rows))
    near = sorted(r["min_hand_to_bottle_m"] for r in rows)
    print(json.dumps({
        "weights": which, "episodes": len(rows),
        "success": sum(r["success"] for r in rows), "grasp": sum(r["grasp"] for r in rows),
        "subtasks_done": done, "clamps_per_s": round(clamps, 1),
        "min_hand_to_bottle_m": {"median": near[len(near) // 2], "best": near[0]},
        "max_bottle_lift_m": max(r["max_bottle_lift_m"] for r in rows),
    }))
EOF
