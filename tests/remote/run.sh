#!/usr/bin/env bash
# tests/remote/run.sh [--tc-netem] [--seconds S] [--only SCENARIO]... [--out FILE] — the policy
# on another host over real networking (issue 18, docs/remote.md). Two hosts in network
# namespaces made here, on link-local addresses (169.254.87.1 and .2, a range that never routes
# off a machine):
#
# - by default three namespaces — the robot, a relay and the policy host — the relay joined to
#   each by a veth pair, and `eatr-netem` in the relay giving each scenario its one-way delay,
#   jitter and loss (this host's kernel has no sch_netem);
# - with --tc-netem two namespaces on one veth pair and the kernel's netem qdisc on each end.
#   Where this kernel has no sch_netem (this one), the script boots Debian's kernel under qemu
#   (tests/hil/vm.sh, TCG) and runs there, every timeout stretched by EATR_HIL_PATIENCE (8) as
#   in the CAN HIL.
#
# The scenarios (eatr-remote-netns): the policy on the robot (the baseline), the link without
# delay at JPEG quality 85 (the default), 50 and 95 and lossless PNG, 20 ± 5, 50 ± 10 and
# 100 ± 20 ms with 1% loss each way, and a cut and restored link. One line per scenario; exit 0
# only when all pass.
#
# Needs root (namespaces) and a release build of the workspace (tests/run-all.sh builds it
# first; alone: `cargo build --release --workspace`). Installs iproute2 and ethtool when
# missing. Everything it makes is removed on any exit; it never touches an interface or a
# namespace it did not make.
set -euo pipefail
cd "$(dirname "$0")/../.."

say() { echo "remote: $*" >&2; }
die() { echo "remote: FAILED: $*" >&2; exit 1; }
[[ $(id -u) == 0 ]] || die "run as root (network namespaces)"

shaper=relay
args=()
out=""
while (($#)); do
    case "$1" in
        --tc-netem) shaper=tc; shift ;;
        --out) [[ $# -ge 2 ]] || die "--out needs a file"; out="$2"; args+=("$1" "$2"); shift 2 ;;
        *) args+=("$1"); shift ;;
    esac
done

missing=()
command -v ip >/dev/null || missing+=(iproute2)
command -v ethtool >/dev/null || missing+=(ethtool)
if ((${#missing[@]})); then
    say "installing ${missing[*]}"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null \
        || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null; } \
        || die "apt-get install ${missing[*]} failed"
fi

target="${CARGO_TARGET_DIR:-target}/release"
for bin in eatrd eatrctl eatr-netem eatr-remote-netns; do
    [[ -x $target/$bin ]] || die "$target/$bin is missing: build first (cargo build --release --workspace)"
done

if [[ $shaper == tc && ! -d /sys/module/sch_netem ]] && ! modprobe sch_netem 2>/dev/null; then
    [[ -z ${EATR_HIL_VM:-} ]] || die "no sch_netem in the VM's kernel"
    say "this kernel has no sch_netem: booting Debian's kernel under qemu (tests/hil/vm.sh)"
    vm_args=()
    for ((i = 0; i < ${#args[@]}; i++)); do
        if [[ ${args[i]} == --out ]]; then
            # The guest sees this machine read-only: it writes to its results folder.
            vm_args+=(--out /run/eatr-hil/out/remote-tc.json)
            i=$((i + 1))
        else
            vm_args+=("${args[i]}")
        fi
    done
    results="$(mktemp -d)"
    vm_rc=0
    EATR_HIL_RESULTS="$results" tests/hil/vm.sh --timeout "${EATR_REMOTE_VM_TIMEOUT_S:-1200}" \
        --modules "veth sch_netem" --env "EATR_LOG=${EATR_LOG:-warn}" \
        -- "$0" --tc-netem --patience "${EATR_HIL_PATIENCE:-8}" "${vm_args[@]}" || vm_rc=$?
    if [[ -n $out ]]; then
        if ! cp "$results/remote-tc.json" "$out"; then
            say "the VM wrote no results for $out"
            [[ $vm_rc != 0 ]] || vm_rc=1
        fi
    fi
    rm -rf "$results"
    exit "$vm_rc"
fi

# Names of this run only (the pid), short enough for interface names (15 characters).
tag=$$
robot_ns="eatr-robot-$tag" relay_ns="eatr-relay-$tag" policy_ns="eatr-policy-$tag"
robot_if="er$tag" relay_robot_if="err$tag" relay_policy_if="erp$tag" policy_if="ep$tag"
robot_addr=169.254.87.1 policy_addr=169.254.87.2

cleanup() {
    local rc=$?
    # Whatever still runs in the namespaces goes first (a scenario interrupted mid-way).
    for ns in "$robot_ns" "$relay_ns" "$policy_ns"; do
        if ip netns list | grep -qw "$ns"; then
            ip netns pids "$ns" 2>/dev/null | xargs -r kill -TERM 2>/dev/null || true
        fi
    done
    sleep 0.5
    for ns in "$robot_ns" "$relay_ns" "$policy_ns"; do
        if ip netns list | grep -qw "$ns"; then
            ip netns pids "$ns" 2>/dev/null | xargs -r kill -KILL 2>/dev/null || true
            ip netns delete "$ns" 2>/dev/null || true
        fi
    done
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

if [[ $shaper == tc ]]; then
    for ns in "$robot_ns" "$policy_ns"; do ip netns add "$ns"; done
    ip link add "$robot_if" netns "$robot_ns" type veth peer name "$policy_if" netns "$policy_ns"
    ip -n "$robot_ns" addr add "$robot_addr/24" dev "$robot_if"
    ip -n "$policy_ns" addr add "$policy_addr/24" dev "$policy_if"
    for pair in "$robot_ns:$robot_if" "$policy_ns:$policy_if"; do
        ip -n "${pair%%:*}" link set dev "${pair#*:}" up
        ip -n "${pair%%:*}" link set dev lo up
    done
    say "namespaces $robot_ns ($robot_addr) <-> $policy_ns ($policy_addr), netem on both ends"
    exec_args=(--shaper tc --robot-if "$robot_if" --policy-if "$policy_if")
else
    for ns in "$robot_ns" "$relay_ns" "$policy_ns"; do ip netns add "$ns"; done
    ip link add "$robot_if" netns "$robot_ns" type veth peer name "$relay_robot_if" netns "$relay_ns"
    ip link add "$policy_if" netns "$policy_ns" type veth peer name "$relay_policy_if" netns "$relay_ns"
    ip -n "$robot_ns" addr add "$robot_addr/24" dev "$robot_if"
    ip -n "$policy_ns" addr add "$policy_addr/24" dev "$policy_if"
    # A packet socket would see a 64 KB TCP segment as one frame the other side cannot send: the
    # relay needs frames of the link's MTU, as a real cable carries them.
    ip netns exec "$robot_ns" ethtool -K "$robot_if" tso off gso off gro off tx off >/dev/null
    ip netns exec "$policy_ns" ethtool -K "$policy_if" tso off gso off gro off tx off >/dev/null
    ip netns exec "$relay_ns" ethtool -K "$relay_robot_if" tso off gso off gro off tx off >/dev/null
    ip netns exec "$relay_ns" ethtool -K "$relay_policy_if" tso off gso off gro off tx off >/dev/null
    for pair in "$robot_ns:$robot_if" "$relay_ns:$relay_robot_if" "$relay_ns:$relay_policy_if" "$policy_ns:$policy_if"; do
        ip -n "${pair%%:*}" link set dev "${pair#*:}" up
        ip -n "${pair%%:*}" link set dev lo up
    done
    say "namespaces $robot_ns ($robot_addr) <-> $relay_ns <-> $policy_ns ($policy_addr)"
    exec_args=(--shaper relay --relay-ns "$relay_ns" --relay-robot-if "$relay_robot_if" \
        --relay-policy-if "$relay_policy_if")
fi

"$target/eatr-remote-netns" --robot-ns "$robot_ns" --policy-ns "$policy_ns" "${exec_args[@]}" \
    --robot-addr "$robot_addr" --policy-addr "$policy_addr" "${args[@]}"
