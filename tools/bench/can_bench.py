#!/usr/bin/env python3
"""The CAN bridge under load, per transport, side by side in one run.

For each transport (the shared-memory simulation bus; kernel SocketCAN on vcan0..vcan3 where
they exist) it starts the system (`eatrd up --sim`, or `eatrd up --sim-robot` on vcan) on the
default config with the synthetic camera, lets it settle, and reports over DURATION seconds
what the bridge's health says: cycle cost, transmit cost, reply-frame -> published-state
latency, frames per second per bus, replies after the reply window, decode errors.

    tools/bench/can_bench.py [DURATION_S] [BUS_RATE_HZ] [PATIENCE]
    tests/hil/vm.sh --timeout 900 -- python3 tools/bench/can_bench.py 20 100 4   # in the VM

Needs a release build (`cargo build --release --workspace`). PATIENCE stretches the config's
staleness timeouts as the HIL run does under emulation.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.path.join(REPO, "target", "release")


def config_text(prefix, bus_rate_hz, patience, vcan):
    text = open(os.path.join(REPO, "config", "humanoid-33dof.toml")).read()
    edits = [
        ('service_prefix = "eatr"', f'service_prefix = "{prefix}"'),
        ('iceoryx2_prefix = "iox2_"', f'iceoryx2_prefix = "{prefix}_"'),
        ('source = "v4l2"', 'source = "sim"'),
        ("bus_rate_hz = 200.0", f"bus_rate_hz = {bus_rate_hz:.1f}"),
        ("reply_window_ms = 2.0",
         f"reply_window_ms = {min(2.0 * patience, 800.0 / bus_rate_hz):.2f}"),
        ("rate_hz = 30.0", f"rate_hz = {30.0 / patience:.1f}"),
    ]
    for key, value in [("joint_timeout_ms", 50.0), ("proprio_timeout_ms", 50.0),
                       ("camera_timeout_ms", 200.0), ("state_timeout_ms", 50.0),
                       ("max_skew_ms", 100.0), ("chunk_deadline_ms", 350.0),
                       ("command_timeout_ms", 300.0)]:
        edits.append((f"{key} = {value:.1f}", f"{key} = {value * patience:.1f}"))
    if vcan:
        edits += [(f'interface = "can{b}"', f'interface = "vcan{b}"') for b in range(4)]
    for old, new in edits:
        assert old in text, f"config has no {old!r}"
        text = text.replace(old, new, 1)
    return text


def status(config):
    out = subprocess.run([os.path.join(BIN, "eatrctl"), "status", "--json", "--config", config],
                         capture_output=True, text=True)
    try:
        return json.loads(out.stdout)
    except json.JSONDecodeError:
        return None


def measure(name, up_args, duration_s, bus_rate_hz, patience, vcan):
    prefix = f"canbench{os.getpid()}{name}"
    with tempfile.TemporaryDirectory() as tmp:
        config = os.path.join(tmp, "eatr.toml")
        with open(config, "w") as f:
            f.write(config_text(prefix, bus_rate_hz, patience, vcan))
        up = subprocess.Popen([os.path.join(BIN, "eatrd"), "up", "--config", config] + up_args,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.time() + 60 * patience
            first = None
            while time.time() < deadline:
                s = status(config)
                proprio = (s or {}).get("roles", {}).get("proprio", {})
                if proprio.get("counters", {}).get("valid_joints") == 33:
                    first = s
                    break
                time.sleep(0.2)
            if first is None:
                print(f"{name}: the system did not come up", file=sys.stderr)
                return None
            t0 = time.time()
            time.sleep(duration_s)
            last = status(config)
            t1 = time.time()
        finally:
            up.send_signal(2)
            up.wait(timeout=60)
    p0, p1 = first["roles"]["proprio"], last["roles"]["proprio"]
    c0, c1 = p0["counters"], p1["counters"]
    row = {
        "transport": name,
        "rate_hz": p1["rate_hz"],
        "overruns": p1["overruns"] - p0["overruns"],
        "cycle_us": (c1["cycle_cost_us_p50"], c1["cycle_cost_us_p99"]),
        "transmit_us": (c1["transmit_us_p50"], c1["transmit_us_p99"]),
        "reply_latency_us": (c1["reply_latency_us_p50"], c1["reply_latency_us_p99"]),
        "valid_joints": c1["valid_joints"],
        "buses": [],
    }
    for b in range(4):
        k = f"can{b}."
        tx = c1[k + "frames_tx"] - c0[k + "frames_tx"]
        rx = c1[k + "frames_rx"] - c0[k + "frames_rx"]
        late = c1[k + "reply_timeouts"] - c0[k + "reply_timeouts"]
        row["buses"].append({
            "bus": f"can{b}",
            "tx_per_s": tx / (t1 - t0),
            "rx_per_s": rx / (t1 - t0),
            "late_pct": 100.0 * late / max(tx, 1),
            "decode_errors": c1[k + "decode_errors"] - c0[k + "decode_errors"],
        })
    return row


def main():
    duration_s = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    bus_rate_hz = float(sys.argv[2]) if len(sys.argv) > 2 else 200.0
    patience = float(sys.argv[3]) if len(sys.argv) > 3 else 1.0
    runs = [("sim", ["--sim"], False)]
    if all(os.path.exists(f"/sys/class/net/vcan{b}") for b in range(4)):
        runs.append(("socketcan", ["--sim-robot"], True))
    rows = []
    for name, args, vcan in runs:
        row = measure(name, args, duration_s, bus_rate_hz, patience, vcan)
        if row:
            rows.append(row)
    print(f"bus_rate_hz {bus_rate_hz}, {duration_s} s per transport, patience {patience}, "
          f"{os.cpu_count()} CPUs, kernel {os.uname().release}")
    print("| transport | rate Hz | overruns | cycle p50/p99 us | transmit p50/p99 us "
          "| reply -> state p50/p99 us | frames/s can0 tx+rx | late replies can0..3 % "
          "| decode errors |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b = r["buses"]
        late = " / ".join("%.2f" % x["late_pct"] for x in b)
        print(f"| {r['transport']} | {r['rate_hz']} | {r['overruns']} "
              f"| {r['cycle_us'][0]}/{r['cycle_us'][1]} | {r['transmit_us'][0]}/{r['transmit_us'][1]} "
              f"| {r['reply_latency_us'][0]}/{r['reply_latency_us'][1]} "
              f"| {b[0]['tx_per_s'] + b[0]['rx_per_s']:.0f} "
              f"| {late} "
              f"| {sum(x['decode_errors'] for x in b)} |")
    out = os.environ.get("EATR_HIL_OUT")
    if out:
        with open(os.path.join(out, "can-bench.json"), "w") as f:
            json.dump(rows, f, indent=2)
    return 0 if len(rows) == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())
