#!/usr/bin/env bash
# The method's study (issue 17, docs/results.md): the nine configurations trained on the same
# demonstrations with identical settings and steps, two training seeds each, every one
# evaluated on the same lockstep trials with the expert beside them, then the four tables.
#
#   tools/study/run.sh [--scale local|paper] [--table main|ablation|position|occlusion|all]
#                      [--backbone pretrained|seeded] [--dir DIR] [--seeds "0 1"] [--jobs J]
#                      [--train-jobs T] [--report-only] [--publish]
#
# `--jobs J`: trials run at once in an evaluation. `--train-jobs T`: configurations trained
# at once, each on its share of the CPUs (default: one per CPU, as many as the memory holds
# at ~10 GiB each). A `tiny` training step does not get faster with a second thread (on
# 2 Zen 5 vCPUs 9-10 steps/s on one, 5.5-9.6 on two, BENCHMARKS.md), so two runs side by
# side on two cores do about twice the work of one.
#
# Every step writes its output under a temporary name and renames it when done, and is skipped
# when its output exists: stop the study at any point (Ctrl-C, a machine's time limit) and the
# same command goes on where it stopped — a training run resumes from its newest checkpoint
# with its data order and optimizer state (eatrctl train --resume). Between machines the
# published study is the memory: evaluations in docs/results/eval made with the same
# settings (docs/results/study.json) count as done, and a configuration whose evaluations
# all exist is not trained again, so a fresh clone goes on from the last committed
# `--publish` (which publishes after every evaluation). `--table T` runs only what
# table T needs (its configurations, its condition). The report (`eatrctl sim report`) is
# written from whatever evaluations exist, so a partial study shows dashes where it has none;
# `--publish` writes it to docs/results.md, its plots to docs/results/ and copies the
# evaluation files (every trial's record) to docs/results/eval/.
#
# Backbone: `pretrained` (the default: EfficientNet-Lite0 at stride 16 and MiniLM, fetched
# by tools/fetch-encoders.sh) — the frozen encoder the method assumes. On the `seeded`
# backbone's tokens the network never learns to find the bottle (BENCHMARKS.md, "The network
# learns to look on the pretrained backbone, not on the seeded one"), so nine configurations
# that differ only in how they bring the views in would differ by noise; `seeded` stays for
# a quick run of the machinery. The backbone's features are computed once per set of views
# and shared by every configuration that encodes the same views (`--feature-cache`,
# $dir/features: ~7 GB for the local demonstrations).
#
# Scales:
#   local  what 2 CPU cores allow (the numbers in docs/results.md): the `tiny` preset, 150
#          expert runs (every 5th occluded, instructions side and colour in turn), 12 000
#          steps at batch 16 with the tasks balanced (the shipped network's recipe); 20 clean trials (ID and OOD alternating, side and colour
#          instructions in turn) and 10 occluded trials per model. On 2 Zen 5 vCPUs with the
#          pretrained backbone: ~30 min of features per set of views (three sets: stereo,
#          the primary view alone, the two side by side for `wide`), ~30 min of training
#          (7 steps/s) and ~20 min of evaluation (~50 s a trial on one core) per model: ~16 h
#          for the whole study. With `--backbone seeded`: ~25 + 5 min per model, ~9 h.
#   paper  the method's protocol: the `paper` preset, 250 expert runs (1000 segmented
#          demonstrations), 60 000 steps at batch 512, 20 + 10 trials as the method. This
#          needs a GPU: eatrctl train has no CUDA path yet (issue 16), so on CPUs it would
#          take months; the command is here so that the protocol is one command where one
#          exists.
set -euo pipefail
cd "$(dirname "$0")/../.."

say() { echo "study: $*" >&2; }
die() { echo "study: error: $*" >&2; exit 2; }

scale=local table=all backbone=pretrained dir="" seeds="0 1" jobs=2 train_jobs="" report_only=no publish=no
while (($#)); do
    case "$1" in
        --scale) scale="${2:?--scale needs local or paper}"; shift 2 ;;
        --table) table="${2:?--table needs main, ablation, position, occlusion or all}"; shift 2 ;;
        --backbone) backbone="${2:?--backbone needs pretrained or seeded}"; shift 2 ;;
        --dir) dir="${2:?--dir needs a folder}"; shift 2 ;;
        --seeds) seeds="${2:?--seeds needs training seeds, e.g. \"0 1\"}"; shift 2 ;;
        --jobs) jobs="${2:?--jobs needs a count}"; shift 2 ;;
        --train-jobs) train_jobs="${2:?--train-jobs needs a count}"; shift 2 ;;
        --report-only) report_only=yes; shift ;;
        --publish) publish=yes; shift ;;
        -h | --help) sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

case "$scale" in
    local) preset=tiny demo_runs=150 steps=12000 batch=16 lr=1e-3 trials=20 occ_trials=10 ;;
    paper) preset=paper demo_runs=250 steps=60000 batch=512 lr=1e-4 trials=20 occ_trials=10 ;;
    *) die "--scale must be local or paper, got $scale" ;;
esac
case "$backbone" in
    pretrained) backbone_args=(--backbone pretrained --stride 16) ;;
    seeded) backbone_args=(--backbone seeded) ;;
    *) die "--backbone must be pretrained or seeded, got $backbone" ;;
esac
[[ $seeds =~ ^[0-9]+( [0-9]+)*$ ]] || die "--seeds must be training seeds separated by spaces, got \"$seeds\""
[[ $jobs =~ ^[0-9]+$ ]] && ((jobs >= 1 && jobs <= 64)) || die "--jobs must be in 1..=64, got $jobs"
cpus="$(nproc)"
if [[ -z $train_jobs ]]; then
    mem_gib=$(($(awk '/^MemAvailable:/ { print $2 }' /proc/meminfo) / 1048576))
    train_jobs=$((mem_gib / 10 < cpus ? mem_gib / 10 : cpus))
    ((train_jobs >= 1)) || train_jobs=1
fi
[[ $train_jobs =~ ^[0-9]+$ ]] && ((train_jobs >= 1 && train_jobs <= 64)) ||
    die "--train-jobs must be in 1..=64, got $train_jobs"
# Each run's share of the CPUs, at least one thread.
train_threads=$((cpus / train_jobs > 0 ? cpus / train_jobs : 1))
# The seeded study keeps its own folder by default: its weights and evaluations are not the
# pretrained one's.
suffix=""
[[ $backbone == seeded ]] && suffix=-seeded
dir="${dir:-study/$scale$suffix}"
demo_seed=3000 val_seed=9000 val_runs=5 occluded_every=5 eval_seed=0
timeout_s=60 occ_timeout_s=120

main=(mono wide gr00t stereopolicy eatr)
ablation=(main-xattn cvat cvat-flat stereo-route eatr)
all=(eatr cvat cvat-flat gr00t stereopolicy mono wide main-xattn stereo-route)
case "$table" in
    main) variants=("${main[@]}") conditions=(clean) ;;
    ablation) variants=("${ablation[@]}") conditions=(clean) ;;
    position) variants=("${all[@]}") conditions=(clean) ;;
    occlusion) variants=("${all[@]}") conditions=(occluded) ;;
    all) variants=("${all[@]}") conditions=(clean occluded) ;;
    *) die "--table must be main, ablation, position, occlusion or all, got $table" ;;
esac

# The build: MuJoCo (fetched on first use) and eatrctl in release, as tools/run-sim.sh does.
MUJOCO_DYNAMIC_LINK_DIR="$(tools/fetch-mujoco.sh)" || die "tools/fetch-mujoco.sh failed (see above)"
export MUJOCO_DYNAMIC_LINK_DIR LD_LIBRARY_PATH="$MUJOCO_DYNAMIC_LINK_DIR${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
command -v cargo >/dev/null || die "cargo not found: install Rust (https://rustup.rs)"
say "building eatrctl (release, with MuJoCo; a no-op once built)"
cargo build --release --features eatr-sim/mujoco --bin eatrctl >&2
eatrctl=target/release/eatrctl
if [[ $backbone == pretrained ]]; then
    say "fetching the pretrained encoders (a no-op once present)"
    tools/fetch-encoders.sh >&2 || die "tools/fetch-encoders.sh failed (see above)"
fi

mkdir -p "$dir/eval" "$dir/weights" "$dir/logs"
field() { grep -m1 "^$1" /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//' || true; }
cpu="$(field 'model name') (family $(field 'cpu family') model $(field 'model'), $(grep -qw avx512f /proc/cpuinfo && echo AVX-512 || echo no AVX-512))"
cat >"$dir/study.json.partial" <<EOF
{
  "scale": "$scale",
  "preset": "$preset",
  "backbone": "${backbone_args[*]}",
  "variant_settings": "identical for all nine: eatrctl train ${backbone_args[*]} --balance tasks --batch $batch --lr $lr --steps $steps",
  "demo_runs": $demo_runs,
  "demos": "eatrctl demo --episodes $demo_runs --seed $demo_seed --place-instructions both --occluded-every $occluded_every",
  "validation": "eatrctl demo --episodes $val_runs --seed $val_seed",
  "steps": $steps,
  "batch": $batch,
  "lr": $lr,
  "train_seeds": "$seeds",
  "clean_trials": "eatrctl sim eval --trials $trials --seed $eval_seed --positions both --instructions both --timeout-s $timeout_s",
  "occluded_trials": "eatrctl sim eval --trials $occ_trials --seed $eval_seed --condition occluded --timeout-s $occ_timeout_s",
  "machine": "$(nproc) CPUs, ${cpu:-unknown CPU}, Linux $(uname -r)"
}
EOF
mv "$dir/study.json.partial" "$dir/study.json"

# The published study (docs/results/) is the study's memory between machines: its
# evaluations were made with the settings in docs/results/study.json, and where those match
# this run's (every setting but the machine and the training seeds) they count as done here,
# so a fresh clone goes on where the last published run stopped instead of from the start.
published=docs/results published_matches=no
settings() { grep -v -e '"machine"' -e '"train_seeds"' "$1"; }
if [[ -f $published/study.json ]] && cmp -s <(settings "$published/study.json") <(settings "$dir/study.json"); then
    published_matches=yes reused=0
    for file in "$published"/eval/*.json; do
        [[ -f $file && ! -f $dir/eval/$(basename "$file") ]] || continue
        cp "$file" "$dir/eval/" && reused=$((reused + 1))
    done
    ((reused == 0)) || say "reusing $reused published evaluations from $published/eval (same settings)"
    # Their wall times too, so that the published wall.tsv keeps every step's.
    if [[ -f $published/wall.tsv ]]; then
        touch "$dir/wall.tsv"
        awk -F'\t' 'FILENAME == ARGV[1] { seen[$1] = 1; next } !($1 in seen)' "$dir/wall.tsv" "$published/wall.tsv" >>"$dir/wall.tsv"
    fi
elif [[ -f $published/study.json ]]; then
    say "the published evaluations in $published were made with other settings: not reused (diff $published/study.json $dir/study.json)"
fi

# `step NAME CMD...`: runs CMD, and appends NAME and its wall time to wall.tsv.
step() {
    local name="$1" t0=$SECONDS
    shift
    say "$name"
    "$@"
    printf '%s\t%d\n' "$name" $((SECONDS - t0)) >>"$dir/wall.tsv"
}

# A dataset is complete once renamed from its .partial folder; a cut one is started again.
dataset() {
    local out="$1"
    shift
    [[ -d $out ]] && return 0
    rm -rf "$out.partial"
    step "$(basename "$out")" "$eatrctl" demo "$@" --out "$out.partial"
    mv "$out.partial" "$out"
}

# `features VARIANT`: the frozen encoder's tokens of the demonstrations and the held-out set
# as VARIANT encodes its views, into the feature cache (a one-step run whose weights are
# thrown away; a read when they are there), before the runs that train side by side start,
# so that they do not each encode the same views.
features() {
    local variant="$1"
    local scratch="$dir/logs/.features-$variant"
    rm -rf "$scratch"
    mkdir -p "$scratch"
    step "features $variant" "$eatrctl" train --dataset "$dir/demos" --val-dataset "$dir/val" \
        --variant "$variant" --preset "$preset" "${backbone_args[@]}" \
        --feature-cache "$dir/features" --balance tasks --steps 1 --batch "$batch" --lr "$lr" \
        --checkpoint-dir "$scratch" --out "$scratch/weights.safetensors" >"$dir/logs/features-$variant.out" 2>&1 ||
        die "featurising the views of $variant failed: see $dir/logs/features-$variant.out"
    rm -rf "$scratch"
}

# `train VARIANT SEED`: one training run on $train_threads threads, its output in
# $dir/logs/VARIANT.seedSEED.out; resumes from its newest checkpoint.
train() {
    local variant="$1" seed="$2"
    local out="$dir/weights/$variant.seed$seed.safetensors"
    [[ -f $out ]] && return 0
    local resume=() checkpoints="$out.checkpoints"
    local newest
    newest="$(ls "$checkpoints"/step-*.safetensors 2>/dev/null | sort | tail -n 1 || true)"
    [[ -n $newest ]] && resume=(--resume "$newest") && say "resuming $variant seed $seed from $newest"
    RAYON_NUM_THREADS=$train_threads step "train $variant seed $seed" "$eatrctl" train --dataset "$dir/demos" --val-dataset "$dir/val" \
        --val-every $((steps / 12)) --variant "$variant" --preset "$preset" "${backbone_args[@]}" \
        --feature-cache "$dir/features" --balance tasks --steps "$steps" \
        --batch "$batch" --lr "$lr" --seed "$seed" --checkpoint-every $((steps / 12)) \
        --checkpoint-dir "$checkpoints" --log "$dir/logs/$variant.seed$seed.jsonl" --log-every 50 \
        "${resume[@]}" --out "$out" 2>"$dir/logs/$variant.seed$seed.out"
}

# `train_group VARIANT.SEED...`: trains these side by side and waits for all; a failed run
# is named once the others have ended. Stopping the study stops them (each writes a
# checkpoint on SIGTERM and resumes from it next time).
train_pids=()
stop_training() {
    ((${#train_pids[@]} == 0)) || kill -TERM "${train_pids[@]}" 2>/dev/null || true
    wait 2>/dev/null || true
}
trap 'stop_training; exit 130' INT TERM
train_group() {
    local model variant seed failed=()
    for model in "$@"; do
        features "${model%.*}"
    done
    train_pids=()
    local names=()
    for model in "$@"; do
        variant="${model%.*}" seed="${model##*.}"
        say "training $variant seed $seed on $train_threads thread(s) (log: $dir/logs/$variant.seed$seed.out)"
        train "$variant" "$seed" &
        train_pids+=($!)
        names+=("$variant seed $seed")
    done
    local k
    for k in "${!train_pids[@]}"; do
        wait "${train_pids[k]}" || failed+=("${names[k]}")
    done
    train_pids=()
    ((${#failed[@]} == 0)) || die "training failed: ${failed[*]} (see $dir/logs/*.out)"
}

evaluate() {
    local name="$1" condition="$2"
    shift 2
    local out="$dir/eval/$name.$condition.json"
    [[ -f $out ]] && return 0
    local args=(--trials "$trials" --seed "$eval_seed" --positions both --instructions both --timeout-s "$timeout_s")
    [[ $condition == occluded ]] &&
        args=(--trials "$occ_trials" --seed "$eval_seed" --condition occluded --timeout-s "$occ_timeout_s")
    step "eval $name $condition" "$eatrctl" sim eval "$@" "${args[@]}" --jobs "$jobs" --out "$dir/eval/.$name.$condition.json"
    mv "$dir/eval/.$name.$condition.json" "$out"
    if [[ $publish == yes ]]; then publish; fi
}

notes=()
[[ -f docs/results-notes.md ]] && notes=(--notes docs/results-notes.md)
# `--publish`: the evaluation files, the settings, the wall times and the report in docs/,
# after every evaluation, so that what a cut run finished is there to commit.
publish() {
    # Evaluations made with other settings do not stand beside this run's.
    if [[ $published_matches == no ]]; then
        rm -f "$published"/eval/*.json "$published"/weights/*.safetensors "$published/wall.tsv"
        published_matches=yes
    fi
    mkdir -p "$published/eval"
    cp "$dir/study.json" "$published/study.json"
    [[ -f $dir/wall.tsv ]] && cp "$dir/wall.tsv" "$published/wall.tsv"
    cp "$dir"/eval/*.json "$published/eval/" 2>/dev/null || true
    # The trained EATR-Stereo networks, for the live check (BENCHMARKS.md): 1.7 MB each; the
    # other configurations are one command away and not kept.
    local weights
    for weights in "$dir"/weights/eatr.seed*.safetensors; do
        [[ -f $weights ]] || continue
        mkdir -p "$published/weights"
        cp "$weights" "$published/weights/"
    done
    "$eatrctl" sim report --dir "$published" "${notes[@]}" --plots "$published" --out docs/results.md
    say "published: docs/results.md, $published/"
}

# `needs_evaluation NAME`: some condition of this run has no evaluation of NAME yet.
needs_evaluation() {
    local condition
    for condition in "${conditions[@]}"; do
        [[ -f $dir/eval/$1.$condition.json ]] || return 0
    done
    return 1
}

if [[ $report_only == no ]]; then
    # The expert first: its rows take seconds, and every table is read against them.
    for condition in "${conditions[@]}"; do
        evaluate expert "$condition" --policy expert
    done
    # The demonstrations are only needed while some configuration is still to be trained.
    pending=()
    for seed in $seeds; do
        for variant in "${variants[@]}"; do
            needs_evaluation "$variant.seed$seed" && pending+=("$variant.$seed")
        done
    done
    if ((${#pending[@]} == 0)); then
        say "every configuration of this run is evaluated: nothing to train"
    else
        dataset "$dir/demos" --episodes "$demo_runs" --seed "$demo_seed" --place-instructions both \
            --occluded-every "$occluded_every"
        dataset "$dir/val" --episodes "$val_runs" --seed "$val_seed"
        say "${#pending[@]} training runs to go, $train_jobs at a time"
    fi
    # Seed by seed, so that a partial study has every configuration once before any twice;
    # $train_jobs configurations trained side by side, then evaluated one after the other
    # (each evaluation runs its trials in parallel).
    for ((first = 0; first < ${#pending[@]}; first += train_jobs)); do
        group=("${pending[@]:first:train_jobs}")
        train_group "${group[@]}"
        for model in "${group[@]}"; do
            variant="${model%.*}" seed="${model##*.}"
            for condition in "${conditions[@]}"; do
                evaluate "$variant.seed$seed" "$condition" --weights "$dir/weights/$variant.seed$seed.safetensors"
            done
        done
    done
fi

if [[ $publish == yes ]]; then
    publish
else
    "$eatrctl" sim report --dir "$dir" "${notes[@]}" --plots "$dir/plots" --out "$dir/results.md"
    say "report: $dir/results.md (--publish writes docs/results.md)"
fi
