#!/usr/bin/env bash
# Training-step speed of eatr (candle) against PyTorch on the same network, weights, batch and
# threads, alternating runs (BENCHMARKS.md, "Training speed"): PyTorch twice per round, composed
# as POLICY-SPEC writes the step and with its fused kernels (SDPA attention, fused AdamW).
#
#   tools/bench/train_speed.sh PYTHON [ROUNDS] [THREADS]
#
# PYTHON is an interpreter with torch (a one-off install: python3 -m venv /tmp/torchenv &&
# /tmp/torchenv/bin/pip install torch numpy). Uses target/release/eatrctl (build it first).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY="${1:?give a python with torch}"
ROUNDS="${2:-3}"
THREADS="${3:-2}"
E=target/release/eatrctl
REF=tools/reference/eatr_ref.py
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
for preset in tiny cpu; do
    python3 "$REF" inputs --objective --out "$work/$preset-in.st" --batch 8 --tokens 300 \
        --text-tokens 10 --preset "$preset"
    "$E" model init --variant eatr --preset "$preset" --out "$work/$preset-w.st" >/dev/null
    "$E" model loss --weights "$work/$preset-w.st" --inputs "$work/$preset-in.st" \
        --out "$work/$preset-o.st" >/dev/null
    for _ in $(seq "$ROUNDS"); do
        RAYON_NUM_THREADS="$THREADS" "$E" model train-bench --weights "$work/$preset-w.st" \
            --inputs "$work/$preset-in.st" --steps 10 --warmup 2 | sed "s/^{/{\"preset\":\"$preset\",/"
        for fused in "" --fused; do
            "$PY" tools/bench/train_torch.py --weights "$work/$preset-w.st" --inputs "$work/$preset-in.st" \
                --steps 10 --warmup 2 --threads "$THREADS" --check "$work/$preset-o.st" $fused \
                | sed "s/^{/{\"preset\": \"$preset\", /"
        done
    done
done
