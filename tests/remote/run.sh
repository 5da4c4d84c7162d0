#!/usr/bin/env bash
# tests/remote/run.sh [--seconds S] [--only SCENARIO]... [--out FILE] — the policy on another
# host over real networking (issue 18, docs/remote.md): three network namespaces made here —
# the robot, a relay and the policy host — the relay joined to each by a veth pair, the two
# hosts on link-local addresses (169.254.87.1 and .2, a range that never routes off a
# machine), and `eatr-netem` in the relay giving each scenario its one-way delay, jitter and
# loss (this host's kernel has no sch_netem). The scenarios (eatr-remote-netns): the policy on
# the robot (the baseline), the link without delay, 20 ± 5, 50 ± 10 and 100 ± 20 ms with 1%
# loss each way, and a cut and restored link. One line per scenario; exit 0 only when all pass.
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

"$target/eatr-remote-netns" \
    --robot-ns "$robot_ns" --policy-ns "$policy_ns" --relay-ns "$relay_ns" \
    --relay-robot-if "$relay_robot_if" --relay-policy-if "$relay_policy_if" \
    --robot-addr "$robot_addr" --policy-addr "$policy_addr" "$@"
