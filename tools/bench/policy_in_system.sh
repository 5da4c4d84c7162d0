#!/usr/bin/env bash
# The network's rate inside the running system (issue 20): `eatrd up --sim` on the MuJoCo
# world with `policy.kind = "model"` (the config's preset, `cpu` by default) for DURATION
# seconds, alone and then with HOGS CPU-bound processes beside it, one after the other in the
# same run. Prints, per run, the policy's published rate, its observation-to-chunk latency
# (p50 / p99 over the run), its own deadline misses (inference over its period) and the
# executor's chunk-deadline misses, drains and mode, and each role's CPU share.
# Benchmark only: never a CI threshold.
#
#   tools/bench/policy_in_system.sh [DURATION_S=600] [HOGS=2]
#   (after `cargo build --workspace --release --features eatr-sim/mujoco`)
set -euo pipefail
cd "$(dirname "$0")/../.."
duration=${1:-600}
hogs=${2:-2}
dir=$(mktemp -d)
hog_pids=()
cleanup() {
    for p in "${hog_pids[@]}"; do kill "$p" 2>/dev/null || true; done
    rm -rf "$dir"
}
trap cleanup EXIT

run() { # $1 = label, $2 = number of CPU hogs beside the system
    local label=$1 n=$2 prefix="polbench-$$-$1"
    sed -e "s/^service_prefix = \"eatr\"/service_prefix = \"$prefix\"/" \
        -e "s/^iceoryx2_prefix = \"iox2_\"/iceoryx2_prefix = \"pb$$${label:0:2}_\"/" \
        config/humanoid-33dof.toml > "$dir/$label.toml"
    hog_pids=()
    for _ in $(seq 1 "$n"); do
        # A plain CPU-bound process at normal priority, as a build or a logger would be.
        sh -c 'while :; do :; done' &
        hog_pids+=("$!")
    done
    target/release/eatrd up --sim --policy model --config "$dir/$label.toml" --duration "$((duration + 2))" \
        > "$dir/$label.log" 2>&1 &
    local up=$!
    sleep 15 # start-up: the seeded network is built and cached, the world settles
    target/release/eatrctl status --json --config "$dir/$label.toml" > "$dir/$label.a.json"
    # Each role's CPU time (utime + stime) now; the difference at the end is its share.
    python3 - "$dir/$label.a.json" > "$dir/$label.a.cpu" <<'PY'
import json, sys
for name, r in json.load(open(sys.argv[1]))["roles"].items():
    pid = r.get("pid")
    if not pid:
        continue
    try:
        f = open(f"/proc/{pid}/stat").read().split(")")[1].split()
    except OSError:
        continue
    print(name, pid, int(f[11]) + int(f[12]))
PY
    local t0
    t0=$(date +%s.%N)
    sleep "$((duration - 20))"
    local t1
    t1=$(date +%s.%N)
    target/release/eatrctl status --json --config "$dir/$label.toml" > "$dir/$label.b.json"
    python3 - "$dir/$label.a.json" "$dir/$label.b.json" "$t0" "$t1" "$label" "$n" "$dir/$label.a.cpu" <<'PY'
import json, sys, os
a, b = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
wall = float(sys.argv[4]) - float(sys.argv[3])
hz = os.sysconf("SC_CLK_TCK")
def cpu_ticks(pid):
    try:
        f = open(f"/proc/{pid}/stat").read().split(")")[1].split()
        return int(f[11]) + int(f[12])
    except OSError:
        return None
pa, pb = a["roles"]["policy"], b["roles"]["policy"]
ea, eb = a["roles"]["executor"], b["roles"]["executor"]
chunks = pb["counters"]["chunks"] - pa["counters"]["chunks"]
print(f"## {sys.argv[5]}: {sys.argv[6]} CPU hog(s) beside the system, {wall:.0f} s measured")
print(f"policy: {chunks / wall:.2f} chunks/s published (rate_hz {pb.get('rate_hz')}), "
      f"latency p50 {pb.get('latency_ms_p50')} ms / p99 {pb.get('latency_ms_p99')} ms, "
      f"inference over its period {pb.get('deadline_misses', 0) - pa.get('deadline_misses', 0)}, "
      f"detail {pb.get('detail')!r}")
print(f"executor: chunk-deadline misses {eb.get('deadline_misses', 0) - ea.get('deadline_misses', 0)}, "
      f"mode {eb.get('mode')}, overruns {eb.get('overruns', 0) - ea.get('overruns', 0)}")
print(f"executor counters (end): {json.dumps(eb.get('counters', {}), sort_keys=True)}")
shares = []
for line in open(sys.argv[7]):
    name, pid, before = line.split()
    now = cpu_ticks(pid)
    if now is not None:
        shares.append(f"{name} {(now - int(before)) / hz / wall * 100:.1f}%")
print("CPU per role (% of one core): " + ", ".join(sorted(shares)))
PY
    kill "${hog_pids[@]}" 2>/dev/null || true
    hog_pids=()
    wait "$up" || true
}

echo "# $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) CPUs, $(grep -o -w -m1 'avx512f\|avx2' /proc/cpuinfo | sort -u | tr '\n' ' '), Linux $(uname -r), $(date -u +%F)"
echo "# policy: kind=model, $(sed -n 's/^preset = "\([a-z]*\)".*/preset \1/p' config/humanoid-33dof.toml | head -1), kernels per the policy role's log"
run alone 0
run hogs "$hogs"
