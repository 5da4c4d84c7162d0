#!/usr/bin/env bash
# tools/bench/kernel_paths.sh BEFORE AFTER [ROUNDS] — `eatrctl model bench --preset cpu` of a
# baseline binary against a new one, side by side in the same run: for each round and thread
# count (1, 2), BEFORE with its default kernels, AFTER with the widest path this CPU runs
# (auto) and AFTER with EATR_POLICY_KERNELS=candle, alternating. One JSON line per bench
# (p50/p99, kernels, CPU, steal time). Benchmark only: never a CI threshold.
set -euo pipefail
before="$1"; after="$2"; rounds="${3:-3}"
for round in $(seq 1 "$rounds"); do
    for threads in 1 2; do
        for cand in before auto candle; do
            case $cand in
                before) bin="$before"; kernels=auto ;;
                auto) bin="$after"; kernels=auto ;;
                candle) bin="$after"; kernels=candle ;;
            esac
            out=$(EATR_POLICY_KERNELS=$kernels RAYON_NUM_THREADS=$threads "$bin" model bench \
                --preset cpu --steps 100 --warmup 10 --json 2>/dev/null | tail -1)
            echo "round=$round threads=$threads candidate=$cand $out"
        done
    done
done
