#!/usr/bin/env bash
# Runs the simulated system on the default config for DURATION seconds (default 20) and
# reports what `eatrctl status --json` saw: every role alive, the executor's tick rate measured
# from tick counts and wall time, overruns, deadline misses, chunks consumed, the CAN bridge's
# cycle cost, reply latency and frames per second per bus, and that SIGINT
# left no process and no shared-memory entry behind. Prints a summary and exits non-zero when
# a role was missing.
#
# Usage: tools/scripts/sim-check.sh [DURATION_S]     (needs a release build: cargo build --release)
set -euo pipefail
cd "$(dirname "$0")/../.."
duration=${1:-20}
bin=target/release
workdir=$(mktemp -d)
trap 'rm -rf "$workdir"' EXIT

"$bin/eatrd" up --sim >"$workdir/up.log" 2>&1 &
up_pid=$!
# Wait until the system reports running.
for _ in $(seq 1 150); do
  if "$bin/eatrctl" status --json >"$workdir/first.json" 2>/dev/null; then break; fi
  sleep 0.1
done
t_first=$(date +%s.%N)
sleep "$duration"
"$bin/eatrctl" status --json >"$workdir/last.json" || true
t_last=$(date +%s.%N)
"$bin/eatrctl" status
kill -INT "$up_pid"
wait "$up_pid"
up_exit=$?
left_shm=$(ls /dev/shm | grep -c '^iox2_' || true)
left_proc=$(pgrep -c -f "$bin/eatrd (capture|proprio|policy|executor|simrobot)" || true)

python3 - "$workdir/first.json" "$workdir/last.json" "$t_first" "$t_last" "$up_exit" "$left_shm" "$left_proc" <<'PY'
import json, sys
first, last = (json.load(open(p)) for p in sys.argv[1:3])
t0, t1 = float(sys.argv[3]), float(sys.argv[4])
up_exit, left_shm, left_proc = (int(x) for x in sys.argv[5:8])
roles = last["roles"]
ok = all(roles[r]["alive"] for r in ("capture", "proprio", "policy", "executor"))
e0, e1 = first["roles"]["executor"], roles["executor"]
ticks = e1["tick"] - e0["tick"]
rate = ticks / (t1 - t0)
print(f"roles alive: {ok}; state: {last['state']}")
print(f"executor: {ticks} ticks in {t1 - t0:.2f} s = {rate:.3f} Hz "
      f"({100 * (rate - 10) / 10:+.2f}% of 10 Hz); overruns {e1['overruns']}, "
      f"missed ticks {e1['missed_ticks']}, deadline misses {e1['deadline_misses']}, "
      f"jitter p50/p99/max {e1['jitter_us_p50']}/{e1['jitter_us_p99']}/{e1['jitter_us_max']} us, mode {e1['mode']}")
c0, c1 = e0["counters"]["chunks_accepted"], e1["counters"]["chunks_accepted"]
p = roles["policy"]
print(f"chunks consumed by the executor: {c1 - c0} in the window ({c1} total); "
      f"policy chunks {p['chunks']}, latency p50/p99 {p['latency_ms_p50']}/{p['latency_ms_p99']} ms")
for name in ("capture", "proprio", "simrobot"):
    if name in roles:
        r = roles[name]
        print(f"{name}: {r['rate_hz']} Hz, overruns {r['overruns']}, jitter p99 {r['jitter_us_p99']} us")
pr0, pr1 = first["roles"]["proprio"]["counters"], roles["proprio"]["counters"]
print(f"CAN bridge: cycle cost p50/p99 {pr1['cycle_cost_us_p50']}/{pr1['cycle_cost_us_p99']} us "
      f"(transmit {pr1['transmit_us_p50']}/{pr1['transmit_us_p99']} us), reply frame -> published "
      f"state p50/p99 {pr1['reply_latency_us_p50']}/{pr1['reply_latency_us_p99']} us, "
      f"{pr1['valid_joints']} joints valid, rx queue overflows {pr1['rx_queue_overflow']}")
for b in range(4):
    k = f"can{b}."
    tx = pr1[k + "frames_tx"] - pr0[k + "frames_tx"]
    rx = pr1[k + "frames_rx"] - pr0[k + "frames_rx"]
    late = pr1[k + "reply_timeouts"] - pr0[k + "reply_timeouts"]
    print(f"  can{b}: {tx / (t1 - t0):.0f} frames/s sent, {rx / (t1 - t0):.0f} received, "
          f"load {pr1[k + 'load_permille'] / 10:.1f}%, decode errors {pr1[k + 'decode_errors']}, "
          f"replies after the window {late} ({100 * late / max(tx, 1):.2f}% of commands)")
print(f"after SIGINT: eatrd up exit {up_exit}, role processes left {left_proc}, iox2_ entries in /dev/shm {left_shm}")
sys.exit(0 if ok and up_exit == 0 and left_proc == 0 and left_shm == 0 else 1)
PY
