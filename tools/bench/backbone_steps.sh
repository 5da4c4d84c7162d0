#!/usr/bin/env bash
# tools/bench/backbone_steps.sh BEFORE AFTER [ROUNDS] — the policy step on the pretrained
# backbone (EfficientNet-Lite0 stride 16 and MiniLM; `tools/fetch-encoders.sh` first) of a
# baseline `eatrctl` against a new one, side by side in the same run: for each round, thread
# count (1, 2) and preset (tiny, cpu), BEFORE then AFTER. One line per bench: p50 / p99 ms and
# the steps during which VM steal time rose. Benchmark only: never a CI threshold.
set -euo pipefail
before="$1"; after="$2"; rounds="${3:-3}"
for round in $(seq 1 "$rounds"); do
    for threads in 1 2; do
        for preset in tiny cpu; do
            for cand in before after; do
                bin=$before; [[ $cand == after ]] && bin=$after
                out=$(RAYON_NUM_THREADS=$threads "$bin" model bench --preset "$preset" \
                    --backbone pretrained --steps 40 --warmup 5 --json 2>/dev/null | tail -1)
                echo "round=$round threads=$threads preset=$preset candidate=$cand $out"
            done
        done
    done
done
