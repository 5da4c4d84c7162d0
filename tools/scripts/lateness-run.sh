#!/usr/bin/env bash
# Wake-up lateness of the executor's 10 Hz loop over DURATION seconds, with the policy role
# burning COMPUTE_MS of CPU per inference (policy.scripted.compute_ms; 0 = an idle policy).
# Prints the executor's own lateness percentiles (since start) from `eatrctl status --json`.
#
# Usage: tools/scripts/lateness-run.sh DURATION_S COMPUTE_MS    (after cargo build --release)
set -euo pipefail
cd "$(dirname "$0")/../.."
duration=${1:?duration in s}
compute=${2:?compute ms per inference}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
prefix="lateness-$$"
sed -e "s/^service_prefix = \"eatr\"/service_prefix = \"$prefix\"/" \
    -e "s/^iceoryx2_prefix = \"iox2_\"/iceoryx2_prefix = \"lat$$_\"/" \
    -e "s/^engine = \"mujoco\"/engine = \"first-order\"/" \
    -e "s/^compute_ms = 0.0/compute_ms = $compute/" config/humanoid-33dof.toml > "$dir/eatr.toml"
target/release/eatrd up --sim --config "$dir/eatr.toml" --duration "$((duration + 3))" > "$dir/up.log" 2>&1 &
up=$!
sleep "$duration"
target/release/eatrctl status --json --config "$dir/eatr.toml" > "$dir/status.json"
wait "$up"
python3 - "$dir/status.json" "$duration" "$compute" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
e, p = s["roles"]["executor"], s["roles"]["policy"]
print(f"duration {sys.argv[2]} s, policy compute {sys.argv[3]} ms per inference "
      f"(policy latency p50 {p['latency_ms_p50']} ms); executor ticks {e['tick']}, overruns {e['overruns']}, "
      f"missed ticks {e['missed_ticks']}, deadline misses {e['deadline_misses']}")
print(f"executor wake-up lateness: p50 {e['jitter_us_p50']} us, p99 {e['jitter_us_p99']} us, "
      f"p99.9 {e['jitter_us_p999']} us, max {e['jitter_us_max']} us")
PY
