#!/usr/bin/env bash
# tests/aarch64.sh — eatr-policy on aarch64: cross-builds the crate and runs its unit tests
# (the NEON kernels against plain products and candle's attention, the kernel selection)
# and its numpy parity test under qemu-user. Correctness only: emulated speed means nothing.
#
# Installs what it needs when missing (Debian: gcc-aarch64-linux-gnu, libc6-dev-arm64-cross,
# qemu-user; rustup: the aarch64-unknown-linux-gnu target). The linker and the qemu runner
# are set in .cargo/config.toml. Its own target directory, no debug info: it is a second,
# small build beside CI's one release build of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf 'aarch64: %s\n' "$*" >&2; }
[ "$(id -u)" = 0 ] || SUDO=sudo
SUDO="${SUDO:-}"

pkgs=(gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user)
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

# Doctests are left out (--lib --tests): each would be one more cross-linked binary.
CARGO_PROFILE_RELEASE_DEBUG=0 cargo test --release -p eatr-policy \
    --target aarch64-unknown-linux-gnu --target-dir target/aarch64 --lib --tests -- --nocapture 2>&1 \
    | grep -v '^test .* \.\.\. ok$'
