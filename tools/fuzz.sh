#!/usr/bin/env bash
# tools/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]: runs eatr's coverage-guided fuzz targets
# (fuzz/, cargo-fuzz + libFuzzer on the nightly toolchain) for a bounded time each, from seeds
# made from the repository's own files (config, task file, stitch case, a candump log, a small
# recording, a weights file's header) plus fuzz/regressions/<target>/ — every input that once
# crashed a target, checked in. Installs the nightly toolchain and cargo-fuzz the first time.
#
# Prints executions per target; exits 1 when a target crashed, timed out or ran out of memory,
# with the input under fuzz/artifacts/<target>/ (add it to fuzz/regressions/<target>/ with the
# fix). Default: 20 s per target, every target.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds="${1:-20}"
shift || true
targets=("$@")
if [ "${#targets[@]}" -eq 0 ]; then
    targets=(can_frame candump_log mcap_reader weights_file config_toml task_file stitch_case shm_messages remote_wire)
fi
if ! [[ "$seconds" =~ ^[0-9]+$ ]] || [ "$seconds" -lt 1 ] || [ "$seconds" -gt 86400 ]; then
    echo "fuzz: SECONDS_PER_TARGET must be a whole number in 1..=86400, got '$seconds'" >&2
    exit 2
fi

case "${EATR_FUZZ_PROFILE:-release}" in
    release) profile=(-O) ;;
    dev) profile=(--dev) ;;
    *)
        echo "fuzz: EATR_FUZZ_PROFILE must be release or dev, got '$EATR_FUZZ_PROFILE'" >&2
        exit 2
        ;;
esac

CARGO_FUZZ_VERSION=0.13.2
if ! rustup toolchain list | grep -q '^nightly'; then
    echo "fuzz: installing the nightly toolchain (cargo-fuzz needs it)"
    rustup toolchain install nightly --profile minimal
fi
if ! cargo fuzz --version 2>/dev/null | grep -q "$CARGO_FUZZ_VERSION"; then
    echo "fuzz: installing cargo-fuzz $CARGO_FUZZ_VERSION"
    cargo install cargo-fuzz --version "$CARGO_FUZZ_VERSION" --locked
fi

# Seeds, from files the repository already has (a stable-toolchain build writes the two
# binary ones).
seeds="$(mktemp -d)"
trap 'rm -rf "$seeds"' EXIT
for target in "${targets[@]}"; do
    mkdir -p "$seeds/$target"
done
copy_seed() { [ -d "$seeds/$1" ] && cp "$2" "$seeds/$1/" || true; }
copy_seed config_toml config/humanoid-33dof.toml
copy_seed task_file config/tasks/bottle-to-basket.toml
copy_seed stitch_case docs/stitch-example.json
if [ -d "$seeds/candump_log" ]; then
    cat > "$seeds/candump_log/traffic.log" <<'EOF'
(1797229503.201096) can0 007#7CED7FF4CD999800
(1797229503.201200) can0 000#0107801080100800
(1797229503.201300) can3 07A#3FFF000000000000
(1797229504.450707) can0 000#0102
EOF
fi
if [ -d "$seeds/can_frame" ]; then
    printf '\x07\x00\x00\x00\x08\x7c\xed\x7f\xf4\xcd\x99\x98\x00\x01\x07\x80\x10\x80\x10' \
        > "$seeds/can_frame/reply"
fi
if [ -d "$seeds/remote_wire" ]; then
    # A proprio body of two joints (the target wraps bodies in a valid envelope itself).
    printf '\x02\x02\x00\x00\x00\x00\x00\x00\x00\x03\x00\x00\x00\x00\x00\x00\x00' > "$seeds/remote_wire/proprio"
fi
if [ -d "$seeds/shm_messages" ]; then
    head -c 512 /dev/zero > "$seeds/shm_messages/zeroed"
fi
if [ -d "$seeds/mcap_reader" ] || [ -d "$seeds/weights_file" ]; then
    # The release build of the tests has both (tests/run-all.sh runs this after it).
    [ -x target/release/examples/seed_recording ] ||
        cargo build --release -q -p eatr-recording --example seed_recording
    [ -x target/release/eatrctl ] || cargo build --release -q -p eatr-tools --bin eatrctl
    if [ -d "$seeds/mcap_reader" ]; then
        target/release/examples/seed_recording "$seeds/mcap_reader/seed.mcap"
    fi
    if [ -d "$seeds/weights_file" ]; then
        target/release/eatrctl model init --variant eatr --preset tiny --seed 0 \
            --out "$seeds/weights.safetensors" > /dev/null
        # The header and the first tensors: what a reader parses before it trusts anything.
        head -c 65536 "$seeds/weights.safetensors" > "$seeds/weights_file/head.safetensors"
        rm "$seeds/weights.safetensors"
    fi
fi

cd fuzz
echo "fuzz: building the targets"
cargo +nightly fuzz build "${profile[@]}" --sanitizer none 2>&1 | tail -3
failed=()
for target in "${targets[@]}"; do
    corpus="$seeds/$target"
    if [ -d "regressions/$target" ]; then
        cp regressions/"$target"/* "$corpus"/ 2>/dev/null || true
    fi
    mkdir -p "artifacts/$target"
    log="$seeds/$target.log"
    # -rss_limit_mb: no input may allocate without bound; -timeout: none may hang.
    if cargo +nightly fuzz run "${profile[@]}" --sanitizer none "$target" "$corpus" -- \
        -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -max_len=65536 \
        -print_final_stats=1 > "$log" 2>&1; then
        runs="$(grep -o 'Done [0-9]* runs' "$log" | grep -o '[0-9]*' || echo '?')"
        cov="$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo '?')"
        echo "fuzz: $target: $runs executions in ${seconds} s, coverage $cov edges, no crash"
    else
        echo "fuzz: $target: FAILED (input in fuzz/artifacts/$target/):"
        tail -30 "$log"
        failed+=("$target")
    fi
done
if [ "${#failed[@]}" -gt 0 ]; then
    echo "fuzz: crashed: ${failed[*]}" >&2
    exit 1
fi
