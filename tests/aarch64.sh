#!/usr/bin/env bash
# tests/aarch64.sh [--build-only] — eatr on aarch64: cross-builds the whole workspace (without
# MuJoCo: the robot's build) and runs under qemu-user the unit tests of every crate, the
# policy's NEON kernels and its numpy parity test among them. Correctness only: emulated speed
# means nothing. `--build-only` builds the binaries of the arm64 package and stops.
#
# Not run here: the multi-process tests of eatr-tests and the daemon's integration tests (they
# spawn eatrd, an aarch64 binary this x86-64 host runs only through qemu, with every role's
# real-time loop emulated 20x slower), and eatr-sim's MuJoCo world (no aarch64 libmujoco in
# this build; the arm64 package has none, docs/deploy.md).
#
# Installs what it needs when missing (Debian: gcc-aarch64-linux-gnu, libc6-dev-arm64-cross,
# linux-libc-dev-arm64-cross, qemu-user; rustup: the aarch64-unknown-linux-gnu target). The
# linker and the qemu runner are set in .cargo/config.toml; bindgen (iceoryx2's POSIX layer,
# the V4L2 bindings) reads the target's headers from the cross sysroot. Its own target
# directory, no debug info: a second build beside CI's one release build of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."

build_only=0
[[ ${1:-} == --build-only ]] && build_only=1
log() { printf 'aarch64: %s\n' "$*" >&2; }
[ "$(id -u)" = 0 ] || SUDO=sudo
SUDO="${SUDO:-}"

pkgs=(gcc-aarch64-linux-gnu libc6-dev-arm64-cross linux-libc-dev-arm64-cross qemu-user)
missing=()
for p in "${pkgs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
    log "installing: ${missing[*]}"
    $SUDO apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
fi
if ! rustup target list --installed | grep -qx aarch64-unknown-linux-gnu; then
    log "rustup target add aarch64-unknown-linux-gnu"
    rustup target add aarch64-unknown-linux-gnu
fi

export CARGO_PROFILE_RELEASE_DEBUG=0
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--sysroot=/usr/aarch64-linux-gnu"
cross=(--release --target aarch64-unknown-linux-gnu --target-dir target/aarch64)

# One feature resolution for every step, so the test build reuses the dependencies the
# binaries were built with. `--workspace` each time: selecting packages with `-p` resolves
# features anew and rebuilt candle and iceoryx2 twice more (45 of this script's 50 minutes in
# one CI run). And a test target in the binaries' build too: a build with tests in it turns on
# what dev-dependencies ask of shared crates (proptest's `getrandom/std`), one without them does
# not, and the two differ in getrandom → ahash → all of Zenoh, tempfile and zip → candle:
# everything was built twice (+7 minutes once Zenoh came in).
tests_built=(--test numpy_parity --test policy_runner)
# The binaries of the arm64 package, not the test tools of eatr-tests (x86-64 runs those).
package_bins=(--bin eatrd --bin eatrctl --bin eatr-task-monitor)
log "cross-building the workspace"
cargo build "${cross[@]}" --workspace "${package_bins[@]}" "${tests_built[@]}"
[[ $build_only == 1 ]] && exit 0

# Doctests are left out (`--lib`, and only the named integration tests): each would be one
# more cross-linked binary.
log "unit tests of every crate and the policy's numpy parity under qemu-aarch64"
# Left out under emulation: the trainer's optimisation runs (its 60-step test alone took 130 s
# under qemu-aarch64, the rest 45 s more) — candle's portable ops, which the x86-64 run checks;
# the policy's own kernels are in the parity test. The trainer's optimizer, schedule and data
# order tests still run here.
cargo test "${cross[@]}" --workspace --lib "${tests_built[@]}" \
    -- --nocapture --skip trainer::tests:: 2>&1 | grep -v '^test .* \.\.\. ok$'
