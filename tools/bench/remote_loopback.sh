#!/usr/bin/env bash
# tools/bench/remote_loopback.sh [SECONDS] — the policy over the remote link on one machine,
# beside the same policy run locally (BENCHMARKS.md, "The policy on another machine").
#
# Runs, one after the other, for SECONDS each (default 60): (a) `eatrd up --sim` with the
# scripted policy on this host; (b) the same robot with `[remote] side = "robot"` and a second
# system, `side = "policy"`, on its own shared memory, joined only by Zenoh over loopback TCP.
# Prints, from `eatrctl status --json` at the end of each run: the executor's chunks accepted
# and deadline misses, the policy's rate and latency, and for (b) the link's round trip, clock
# offset (one clock: its error) and bytes per second each way. Needs a release build with
# MuJoCo (tools/run-sim.sh builds one).
set -euo pipefail
cd "$(dirname "$0")/../.."
seconds="${1:-60}"
[[ $seconds =~ ^[0-9]+$ ]] && ((seconds >= 10 && seconds <= 3600)) ||
    { echo "remote_loopback: SECONDS must be in 10..=3600, got $seconds" >&2; exit 2; }
eatrd=target/release/eatrd eatrctl=target/release/eatrctl
[[ -x $eatrd && -x $eatrctl ]] || { echo "remote_loopback: build first (cargo build --release --features eatr-sim/mujoco)" >&2; exit 2; }
dir="$(mktemp -d)"
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$dir"' EXIT
port=$((20000 + RANDOM % 20000))
make_config() { # NAME PREFIX REMOTE_TABLE
    sed -e "s/^service_prefix = \"eatr\"/service_prefix = \"$2\"/" \
        -e "s/^iceoryx2_prefix = \"iox2_\"/iceoryx2_prefix = \"${2}_\"/" \
        -e 's/^kind = "model" .*/kind = "scripted"/' config/humanoid-33dof.toml >"$dir/$1.toml"
    # A policy host needs the frame-to-state skew a link adds (docs/remote.md, "Timeouts").
    [[ $3 == *'side = "policy"'* ]] && sed -i 's/^max_skew_ms = 100.0/max_skew_ms = 150.0/' "$dir/$1.toml"
    [[ -n $3 ]] && printf '\n[remote]\n%b\n' "$3" >>"$dir/$1.toml"
    return 0
}
report() { # LABEL ROBOT_CONFIG POLICY_CONFIG
    python3 - "$1" <("$eatrctl" status --json --config "$2") <("$eatrctl" status --json --config "$3") <<'PY'
import json, sys
label, robot, policy = sys.argv[1], json.load(open(sys.argv[2])), json.load(open(sys.argv[3]))
ex = robot["roles"]["executor"]; po = policy["roles"]["policy"]
line = (f"{label}: executor mode={ex['mode']} chunks_accepted={ex['counters']['chunks_accepted']} "
        f"too_late={ex['counters']['chunks_too_late']} deadline_misses={ex['deadline_misses']}; "
        f"policy rate={po['rate_hz']} Hz latency p50={po['latency_ms_p50']} ms p99={po['latency_ms_p99']} ms "
        f"refused_skew={po['counters']['refused_frame_state_skew']}")
print(line)
for side, status in (("robot", robot), ("policy host", policy)):
    r = status["roles"].get("remote")
    if r and r.get("counters"):
        c = r["counters"]
        print(f"  remote ({side}): rtt p50={r['latency_ms_p50']} ms p99={r['latency_ms_p99']} ms "
              f"min={c['rtt_min_us']} us offset={c['clock_offset_us']} us "
              f"out={c['bytes_sent_per_s']} B/s in={c['bytes_received_per_s']} B/s "
              f"lost={c['messages_lost']} stale={c['messages_stale']} overruns={r['overruns']}")
PY
}

make_config local bl ""
"$eatrd" up --sim --config "$dir/local.toml" --duration $((seconds + 5)) >"$dir/local.log" 2>&1 &
sleep "$seconds"
report "local" "$dir/local.toml" "$dir/local.toml"
wait

make_config robot br "side = \"robot\"\nlisten = [\"tcp/127.0.0.1:$port\"]"
make_config host bp "side = \"policy\"\nconnect = [\"tcp/127.0.0.1:$port\"]"
"$eatrd" up --sim --config "$dir/robot.toml" --duration $((seconds + 5)) >"$dir/robot.log" 2>&1 &
"$eatrd" up --config "$dir/host.toml" --duration $((seconds + 5)) >"$dir/host.log" 2>&1 &
sleep "$seconds"
report "remote (loopback)" "$dir/robot.toml" "$dir/host.toml"
wait
