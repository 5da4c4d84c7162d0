#!/usr/bin/env bash
# One chunk transition for 33 joints: the executor's Rust code (criterion) beside the same
# transition written with scipy, in one run on one machine. Needs numpy and scipy
# (pip install numpy scipy) and a release build of eatrctl.
set -euo pipefail
cd "$(dirname "$0")/../.."
out=$(mktemp)
trap 'rm -f "$out"' EXIT
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores, Linux $(uname -r)"
cargo build --release --bin eatrctl -q
target/release/eatrctl stitch --input docs/stitch-example.json > "$out"
python3 tools/bench/stitch_scipy.py docs/stitch-example.json "$out"
cargo bench -q -p eatr-daemon --bench stitch 2>&1 | grep -E "^[a-z_0-9]+ +time:|^ +time:|^[a-z_0-9]+$" | sed 's/^/rust: /'
