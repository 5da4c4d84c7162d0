#!/usr/bin/env bash
# tests/hil/run.sh — eatr's hardware-in-the-loop suite over real kernel drivers.
#
#   tests/hil/run.sh            # after `cargo build --release --workspace` (or cargo test)
#
# 1. `target/release/eatr-hil can` (see tests/src/bin/hil.rs): the bridge, the simulated
#    actuators, the executor and a scripted policy on vcan0..vcan3 for a 30 s nominal run, the
#    fault cases (corrupt frames, a dead motor, bus-off, an interface outage) and a can-utils
#    check. Where this host's kernel has SocketCAN and vcan0..vcan3 are up (or can be created:
#    root and the vcan module), it runs here; otherwise in Debian's stock kernel under qemu
#    (tests/hil/vm.sh, installed by tests/hil/setup.sh).
# 2. `eatr-hil camera`: V4L2 capture through two `vivid` virtual cameras (side by side, dual,
#    a device removal and its return), always in the VM: vivid on a robot computer would add
#    cameras next to the real ones.
# Results land in target/hil/results.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
bin="$repo/target/release/eatr-hil"
results="${EATR_HIL_RESULTS:-$repo/target/hil/results}"

if [[ ! -x "$bin" ]]; then
    echo "hil: $bin is missing; build it first: cargo build --release --workspace" >&2
    exit 2
fi

have_vcan() {
    for i in 0 1 2 3; do
        [[ -e /sys/class/net/vcan$i ]] || return 1
    done
}

make_vcan() {
    # Only where the kernel has CAN: creating vcan needs root and the vcan module.
    [[ $(id -u) == 0 ]] || return 1
    modprobe vcan 2>/dev/null || return 1
    for i in 0 1 2 3; do
        [[ -e /sys/class/net/vcan$i ]] || ip link add dev "vcan$i" type vcan || return 1
        ip link set up "vcan$i" || return 1
    done
}

# One results folder for both runs (each VM run would otherwise replace the default one).
rm -rf "$results"
mkdir -p "$results"
can_rc=0
if have_vcan || make_vcan; then
    echo "hil: this kernel has SocketCAN; running on the host's vcan0..vcan3"
    mkdir -p "$results"
    EATR_HIL_OUT="$results" EATR_HIL_PATIENCE="${EATR_HIL_PATIENCE:-1}" "$bin" can || can_rc=$?
else
    echo "hil: no SocketCAN on this host; booting Debian's kernel under qemu (tests/hil/vm.sh)"
    # The VM emulates about 20x slower than the host and stalls for ~100 ms at times: every
    # wait and staleness timeout is stretched by EATR_HIL_PATIENCE (joint timeout 400 ms at 8).
    EATR_HIL_RESULTS="$results" "$here/vm.sh" --timeout "${EATR_HIL_TIMEOUT_S:-1500}" --modules vcan \
        --env "EATR_HIL_NOMINAL_S=${EATR_HIL_NOMINAL_S:-30}" \
        --env "EATR_HIL_BUS_RATE_HZ=${EATR_HIL_BUS_RATE_HZ:-100}" \
        --env "EATR_HIL_PATIENCE=${EATR_HIL_PATIENCE:-8}" \
        --env "EATR_LOG=${EATR_LOG:-warn}" \
        -- "$bin" can || can_rc=$?
fi

echo "hil: V4L2 capture through vivid (two virtual cameras) in the VM"
camera_rc=0
EATR_HIL_RESULTS="$results" "$here/vm.sh" --timeout "${EATR_HIL_TIMEOUT_S:-1500}" --modules vivid \
    --modopt "vivid n_devs=2 node_types=0x1,0x1" \
    --env "EATR_HIL_CAMERA_S=${EATR_HIL_CAMERA_S:-10}" \
    --env "EATR_HIL_PATIENCE=${EATR_HIL_PATIENCE:-8}" \
    --env "EATR_LOG=${EATR_LOG:-warn}" \
    -- "$bin" camera || camera_rc=$?
echo "hil: can exit $can_rc, camera exit $camera_rc"
[ "$can_rc" = 0 ] && [ "$camera_rc" = 0 ]
