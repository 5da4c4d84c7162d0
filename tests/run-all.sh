#!/usr/bin/env bash
# tests/run-all.sh — every eatr test, on a fresh machine: what CI runs (.ci/run).
#
# 1. installs what the HIL tests need (qemu, busybox, can-utils, Debian's kernel package;
#    tests/hil/setup.sh — needs root and apt the first time, a no-op afterwards);
# 2. builds once in release and runs every unit, property and multi-process test;
# 3. runs the hardware-in-the-loop suite over real kernel SocketCAN (tests/hil/run.sh: on
#    this host's vcan where the kernel has CAN, otherwise in a qemu VM).
set -euo pipefail
cd "$(dirname "$0")/.."

tests/hil/setup.sh
cargo --version
cargo test --workspace --release
tests/hil/run.sh
