#!/usr/bin/env bash
# tools/bench/kernel_paths.sh BEFORE AFTER [ROUNDS] — `eatrctl model bench --preset cpu` of a
# baseline binary against a new one, side by side in the same run: for each round and thread
# count (1, 2), BEFORE with its default kernels, AFTER with the widest path this CPU runs
# (auto) and AFTER with EATR_POLICY_KERNELS=candle, alternating. One JSON line per bench
# (p50/p99, kernels, CPU, steal time). Benchmark only: never a CI threshold.
#
# PATHS="avx512 avx2 candle" (default "auto candle") picks AFTER's kernel paths: on an AVX-512
# machine, "avx512 avx2 candle" times every x86 path of one binary (BEFORE "-": no baseline
# binary).
#
# With TORCH_PYTHON set (a Python with PyTorch: `python3 -m venv /tmp/torchenv &&
# /tmp/torchenv/bin/pip install torch numpy`), PyTorch runs the same network in each round too
# (tools/bench/policy_torch.py on one weights file; both binaries then time that file).
set -euo pipefail
before="$1"; after="$2"; rounds="${3:-3}"
weights=()
if [[ -n ${TORCH_PYTHON:-} ]]; then
    dir=$(mktemp -d)
    trap 'rm -rf "$dir"' EXIT
    w=$dir/cpu.safetensors
    "$after" model init --variant eatr --preset cpu --out "$w" >/dev/null
    weights=(--weights "$w")
fi
for round in $(seq 1 "$rounds"); do
    for threads in 1 2; do
        read -ra candidates <<<"${PATHS:-auto candle}"
        [[ $before == - ]] || candidates=(before "${candidates[@]}")
        for cand in "${candidates[@]}"; do
            case $cand in
                before) bin="$before"; kernels=auto ;;
                *) bin="$after"; kernels=$cand ;;
            esac
            out=$(EATR_POLICY_KERNELS=$kernels RAYON_NUM_THREADS=$threads "$bin" model bench \
                --preset cpu "${weights[@]}" --steps 100 --warmup 10 --json 2>/dev/null | tail -1)
            echo "round=$round threads=$threads candidate=$cand $out"
        done
        if [[ -n ${TORCH_PYTHON:-} ]]; then
            out=$("$TORCH_PYTHON" "$(dirname "$0")/policy_torch.py" --weights "$w" \
                --threads "$threads" --steps 100 --warmup 10 2>/dev/null | tail -1)
            echo "round=$round threads=$threads candidate=torch $out"
        fi
    done
done
