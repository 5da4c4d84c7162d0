#!/usr/bin/env bash
# Run the whole system in simulation on the default config: the MuJoCo task world (the
# humanoid on its stand, the table, the bottle, a red and a blue basket), every role, the
# bottle-to-basket task sequencer, the trained network as the policy
# (models/eatr-tiny-bottle-to-basket.safetensors on its pretrained encoders, fetched on the
# first run; `--policy expert` runs the scripted expert instead) and the task monitor judging
# each subtask from the world's task truth.
#
#   tools/run-sim.sh [eatrd up options: --duration S, --config FILE, --policy KIND, ...]
#
# On a fresh Debian/Ubuntu machine with only Rust, the first run installs what the build and
# the world need (libclang for the V4L2 bindings, a C compiler, python3-pip, EGL and Mesa's
# software renderer, MuJoCo 3.17's library from PyPI: tools/fetch-mujoco.sh) and builds in
# release; later runs only run. Ctrl-C stops everything cleanly. In another terminal:
#   target/release/eatrctl watch       # roles, executor, the task's subtasks
#   target/release/eatrctl status
#   target/release/eatrctl record --out run.mcap --duration-s 30
set -euo pipefail
cd "$(dirname "$0")/.."

say() { echo "run-sim: $*" >&2; }
die() { echo "run-sim: error: $*" >&2; exit 1; }

sudo=()
[[ $(id -u) != 0 ]] && sudo=(sudo)
apt_install() {
    command -v apt-get >/dev/null || die "missing $* and no apt-get: install them by hand"
    say "installing $* (first run only)"
    DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -q --no-install-recommends "$@" >&2 \
        || { "${sudo[@]}" apt-get update -q >&2 \
             && DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -q --no-install-recommends "$@" >&2; } \
        || die "apt-get install $* failed"
}
installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }

if command -v dpkg-query >/dev/null; then
    missing=()
    # bindgen (v4l2-sys-mit, the V4L2 camera's bindings) loads libclang at build time.
    installed libclang-dev || missing+=(libclang-dev)
    command -v cc >/dev/null || missing+=(gcc libc6-dev)
    [[ ${#missing[@]} == 0 ]] || apt_install "${missing[@]}"
fi
MUJOCO_DYNAMIC_LINK_DIR="$(tools/fetch-mujoco.sh)" || die "tools/fetch-mujoco.sh failed (see above)"
export MUJOCO_DYNAMIC_LINK_DIR

command -v cargo >/dev/null || die "cargo not found: install Rust (https://rustup.rs)"
say "building (release, with MuJoCo; a no-op once built)"
cargo build --release --features eatr-sim/mujoco \
    --bin eatrd --bin eatrctl --bin eatr-task-monitor >&2

# The monitor talks to the same system: the same --config.
config_args=()
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
    case "${args[i]}" in
        --config) config_args=(--config "${args[i + 1]:-}") ;;
        --config=*) config_args=("${args[i]}") ;;
    esac
done
has_policy=no network=no
for a in "$@"; do
    [[ $a == --policy || $a == --policy=* ]] && has_policy=yes
    [[ $a == model || $a == --policy=model || $a == --weights || $a == --weights=* ]] && network=yes
done
# By default the shipped trained network; `--policy KIND` or `--weights W` choose otherwise.
policy_args=()
if [[ $has_policy == no && $network == no ]]; then
    policy_args=(--policy model --weights models/eatr-tiny-bottle-to-basket.safetensors)
    network=yes
fi
# The shipped weights sit on the pretrained backbone: the policy role loads its encoders.
if [[ $network == yes ]]; then
    # The converter of tools/fetch-encoders.sh runs on python3 with pip and numpy.
    if command -v dpkg-query >/dev/null; then
        missing=()
        python3 -m pip --version >/dev/null 2>&1 || missing+=(python3-pip)
        python3 -c "import numpy" 2>/dev/null || missing+=(python3-numpy)
        [[ ${#missing[@]} == 0 ]] || apt_install "${missing[@]}"
    fi
    say "fetching the pretrained encoders (first run only)"
    tools/fetch-encoders.sh >&2 || die "tools/fetch-encoders.sh failed (see above)"
fi

target/release/eatrd up --sim "${policy_args[@]}" "$@" &
up=$!
monitor=""
cleanup() {
    [[ -n "$monitor" ]] && kill "$monitor" 2>/dev/null || true
    kill -INT "$up" 2>/dev/null || true
    wait "$up" 2>/dev/null || true
}
trap cleanup INT TERM
trap '[[ -n "$monitor" ]] && kill "$monitor" 2>/dev/null || true' EXIT
# The monitor waits for the sequencer by itself (and gives up after a day).
target/release/eatr-task-monitor --sim-truth --timeout-s 86400 "${config_args[@]}" &
monitor=$!
status=0
wait "$up" || status=$?
exit "$status"
