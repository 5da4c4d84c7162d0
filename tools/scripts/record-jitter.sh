#!/usr/bin/env bash
# Does recording disturb the executor? Runs the simulated system on the default config
# (the EATR-Stereo network, cpu preset) ROUNDS x 2 times for DURATION_S each, alternating
# without and with `eatrctl record` of every stream for the whole run, and prints the
# executor's wake-up lateness (p50/p99/p99.9/max since start), overruns and deadline misses
# for each run, plus what the recorder wrote and lost.
#
# Usage: tools/scripts/record-jitter.sh [DURATION_S=40] [ROUNDS=2]   (after cargo build --release)
set -euo pipefail
cd "$(dirname "$0")/../.."
duration=${1:-40}
rounds=${2:-2}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
warmup=8
run() { # $1 = label, $2 = record yes/no
    local prefix="recjit-$$-$1"
    sed -e "s/^service_prefix = \"eatr\"/service_prefix = \"$prefix\"/" \
        -e "s/^iceoryx2_prefix = \"iox2_\"/iceoryx2_prefix = \"rj$$$1_\"/" \
        -e "s/^engine = \"mujoco\"/engine = \"first-order\"/" \
        config/humanoid-33dof.toml > "$dir/eatr.toml"
    target/release/eatrd up --sim --config "$dir/eatr.toml" --duration "$((duration + warmup + 3))" > "$dir/up.log" 2>&1 &
    local up=$!
    sleep "$warmup"
    local rec=""
    if [ "$2" = yes ]; then
        target/release/eatrctl record --config "$dir/eatr.toml" --out "$dir/run.mcap" --duration "$duration" > "$dir/record.txt" 2>&1 &
        rec=$!
    fi
    sleep "$duration"
    [ -n "$rec" ] && wait "$rec" || true
    target/release/eatrctl status --json --config "$dir/eatr.toml" > "$dir/status.json"
    wait "$up" || true
    python3 - "$dir/status.json" "$1" "$2" <<'PY'
import json, sys
e = json.load(open(sys.argv[1]))["roles"]["executor"]
print(f"{sys.argv[2]:>6} record={sys.argv[3]:<3} ticks {e['tick']:>4} overruns {e['overruns']} "
      f"deadline misses {e['deadline_misses']} lateness p50 {e['jitter_us_p50']} us "
      f"p99 {e['jitter_us_p99']} us p99.9 {e['jitter_us_p999']} us max {e['jitter_us_max']} us")
PY
    if [ "$2" = yes ]; then sed 's/^/         /' "$dir/record.txt"; fi
}
for r in $(seq 1 "$rounds"); do
    run "a$r" no
    run "b$r" yes
done
