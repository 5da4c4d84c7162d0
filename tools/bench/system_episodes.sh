#!/usr/bin/env bash
# Trained weights in the running system, scene by scene, beside the same scenes in lockstep
# (BENCHMARKS.md, "The trained network in the running system"): for each seed, `eatrd up --sim`
# on the default config with `simrobot.seed` set to it and `--policy model --weights W`, the
# bottle-to-basket sequencer and `eatr-task-monitor --sim-truth` judging each subtask, until
# the task finishes or TIMEOUT_S pass; then `eatrctl sim episode --policy model` on the same
# seeds. One line per scene and a summary of each.
#
#   tools/bench/system_episodes.sh [WEIGHTS] [FIRST_SEED] [SCENES] [TIMEOUT_S]
#
# Defaults: models/eatr-tiny-bottle-to-basket.safetensors, seeds 0..9, 45 s per scene. Uses
# target/release/{eatrd,eatrctl,eatr-task-monitor} built with --features eatr-sim/mujoco.
# Logs stay under $OUT (default: a new temporary directory). The running system's sampler
# noise is `policy.model.noise_seed` (0), the lockstep's `noise_seed ^ seed`: the two draw
# different chunks from the same network, so compare rates, not scenes.
set -euo pipefail
cd "$(dirname "$0")/../.."
WEIGHTS="${1:-models/eatr-tiny-bottle-to-basket.safetensors}"
FIRST="${2:-0}"
SCENES="${3:-10}"
TIMEOUT_S="${4:-45}"
OUT="${OUT:-$(mktemp -d)}"
mkdir -p "$OUT"
B=target/release
for bin in eatrd eatrctl eatr-task-monitor; do
    [[ -x $B/$bin ]] || { echo "system_episodes: $B/$bin missing: build with --features eatr-sim/mujoco" >&2; exit 2; }
done
[[ -f $WEIGHTS ]] || { echo "system_episodes: $WEIGHTS: no such weights file" >&2; exit 2; }
up=""
monitor=""
cleanup() {
    [[ -n $monitor ]] && kill "$monitor" 2>/dev/null || true
    [[ -n $up ]] && { kill -INT "$up" 2>/dev/null || true; wait "$up" 2>/dev/null || true; }
}
trap cleanup EXIT INT TERM

echo "# $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs, Linux $(uname -r), $(date -u +%F)"
echo "# weights $WEIGHTS, seeds $FIRST..$((FIRST + SCENES - 1)), $TIMEOUT_S s per scene, logs in $OUT"
system_ok=0
for ((seed = FIRST; seed < FIRST + SCENES; seed++)); do
    dir="$OUT/system-$seed"
    mkdir -p "$dir"
    # Its own service names, so nothing else running on the machine is touched.
    sed -e "s/^service_prefix = \"eatr\"/service_prefix = \"sysep-$$-$seed\"/" \
        -e "s/^iceoryx2_prefix = \"iox2_\"/iceoryx2_prefix = \"se$$s${seed}_\"/" \
        -e "/^\[simrobot\]/,/^\[/ s/^seed = .*/seed = $seed/" \
        config/humanoid-33dof.toml > "$dir/config.toml"
    grep -q "^seed = $seed\$" "$dir/config.toml" || { echo "system_episodes: could not set simrobot.seed" >&2; exit 1; }
    "$B/eatrd" up --sim --config "$dir/config.toml" --policy model --weights "$WEIGHTS" \
        --duration "$((TIMEOUT_S + 30))" > "$dir/up.log" 2>&1 &
    up=$!
    start=$(date +%s.%N)
    status=0
    "$B/eatr-task-monitor" --sim-truth --config "$dir/config.toml" --timeout-s "$TIMEOUT_S" \
        > "$dir/monitor.log" 2>&1 || status=$?
    took=$(python3 -c "import time; print(f'{time.time() - $start:.1f}')")
    kill -INT "$up" 2>/dev/null || true
    wait "$up" 2>/dev/null || true
    up=""
    done_count=$(grep -c ' done — ' "$dir/monitor.log" || true)
    if grep -q 'finished after' "$dir/monitor.log"; then
        verdict="success"
        system_ok=$((system_ok + 1))
    else
        verdict="failed (exit $status): $(tail -1 "$dir/monitor.log" | cut -c1-150)"
    fi
    echo "system seed $seed: $done_count/5 subtasks done in ${took} s wall, $verdict"
done
echo "system: $system_ok/$SCENES succeeded"
RAYON_NUM_THREADS=1 "$B/eatrctl" sim episode --policy model --weights "$WEIGHTS" \
    --seed "$FIRST" --episodes "$SCENES" --timeout-s "$TIMEOUT_S" 2>&1 | sed 's/^/lockstep /'
