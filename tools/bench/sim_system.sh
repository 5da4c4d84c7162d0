#!/usr/bin/env bash
# What the running simulated system costs and sustains, per engine, in one run: for each of
# `mujoco` (with the expert and the sim-truth monitor) and `first-order` (the scripted policy,
# the baseline), `eatrd up --sim` for DURATION seconds, then each role's CPU (utime + stime
# from /proc over the middle of the run), its rate and loop counters from `eatrctl status
# --json`, and for MuJoCo the simulated time against the wall time.
#
#   tools/bench/sim_system.sh [DURATION_S]     (after a release build with eatr-sim/mujoco)
set -euo pipefail
cd "$(dirname "$0")/../.."
duration=${1:-60}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT

run() { # $1 = engine, $2 = policy kind
    local engine=$1 kind=$2 prefix="simbench-$$-$1"
    sed -e "s/^service_prefix = \"eatr\"/service_prefix = \"$prefix\"/" \
        -e "s/^iceoryx2_prefix = \"iox2_\"/iceoryx2_prefix = \"sb$$${engine:0:2}_\"/" \
        -e "s/^engine = \"mujoco\"/engine = \"$engine\"/" \
        -e "s/^kind = \"model\" /kind = \"$kind\" /" \
        config/humanoid-33dof.toml > "$dir/$engine.toml"
    target/release/eatrd up --sim --config "$dir/$engine.toml" --duration "$((duration + 2))" \
        > "$dir/$engine.log" 2>&1 &
    local up=$!
    local monitor=""
    if [[ $engine == mujoco ]]; then
        target/release/eatr-task-monitor --sim-truth --config "$dir/$engine.toml" \
            --timeout-s "$duration" > "$dir/monitor.log" 2>&1 &
        monitor=$!
    fi
    sleep 8
    target/release/eatrctl status --json --config "$dir/$engine.toml" > "$dir/$engine.a.json"
    python3 - "$dir/$engine.a.json" > "$dir/$engine.a.cpu" <<'PY'
import json, sys, os
s = json.load(open(sys.argv[1]))
for name, r in s["roles"].items():
    pid = r.get("pid")
    if not pid: continue
    f = open(f"/proc/{pid}/stat").read().split(")")[1].split()
    print(name, pid, int(f[11]) + int(f[12]))
PY
    local t0=$(date +%s.%N)
    sleep "$((duration - 12))"
    local t1=$(date +%s.%N)
    target/release/eatrctl status --json --config "$dir/$engine.toml" > "$dir/$engine.b.json"
    python3 - "$dir/$engine.a.cpu" "$dir/$engine.b.json" "$t0" "$t1" "$engine" <<'PY'
import json, sys, os
hz = os.sysconf("SC_CLK_TCK")
before = {l.split()[0]: (int(l.split()[1]), int(l.split()[2])) for l in open(sys.argv[1])}
s = json.load(open(sys.argv[2]))
wall = float(sys.argv[4]) - float(sys.argv[3])
print(f"## engine {sys.argv[5]}: {wall:.1f} s measured")
total = 0.0
for name, r in sorted(s["roles"].items()):
    if name not in before: continue
    pid, ticks = before[name]
    f = open(f"/proc/{pid}/stat").read().split(")")[1].split()
    cpu = (int(f[11]) + int(f[12]) - ticks) / hz / wall * 100
    total += cpu
    c = r.get("counters", {})
    print(f"{name:10} cpu={cpu:5.1f}%  rate_hz={r.get('rate_hz')}  overruns={r.get('overruns')}  "
          f"deadline_misses={r.get('deadline_misses')}  detail={r.get('detail')!r}")
print(f"total cpu={total:.1f}% of one core")
PY
    [[ -n $monitor ]] && { wait "$monitor" || true; cat "$dir/monitor.log"; }
    wait "$up" || true
}

echo "# $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs, Linux $(uname -r), $(date -u +%F)"
run first-order scripted
run mujoco expert
