//! `eatrctl train`: EATR-Stereo from demonstrations (issue 16), a thin shell around
//! `eatr-train`: the dataset through the frozen backbone once, then AdamW steps on the
//! flow-matching objective, with a progress bar, a JSON-lines log, checkpoints (every
//! `--checkpoint-every` steps and when stopped by SIGINT/SIGTERM) and `--resume`.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor};
use clap::Args;
use eatr_dataset::Dataset;
use eatr_policy::net::file::{WeightsFile, BACKBONE_KEY, NETWORK_KEY};
use eatr_policy::net::pretrained::PretrainedEncoders;
use eatr_policy::net::{
    init_weights, BackboneConfig, NetConfig, Normalisation, Preset, SeededBackbone, Variant,
};
use eatr_policy::robot::robot_net_config;
use eatr_rt_config::Config;
use eatr_train::cache::FeatureCache;
use eatr_train::checkpoint::{self, RunRecord};
use eatr_train::features::{
    feature_bytes, featurise, featurise_with, Featurised, FrozenEncoder, ViewLayout,
};
use eatr_train::{AdamWConfig, Balance, HeldOut, TrainConfig, Trainer};

#[derive(Args)]
pub struct TrainArgs {
    /// A LeRobot v2.1 dataset (`eatrctl demo`, `eatrctl dataset build`).
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    #[arg(long, default_value = "eatr")]
    variant: Variant,
    #[arg(long, default_value = "tiny")]
    preset: Preset,
    /// Steps of the run (the schedule's length: 5% warm-up, then cosine to zero).
    #[arg(long, value_parser = eatr_tools::args::train_steps)]
    steps: usize,
    #[arg(long, default_value_t = 16, value_parser = eatr_tools::args::batch)]
    batch: usize,
    /// Peak learning rate (AdamW, beta 0.95/0.999, weight decay 1e-5, clip 1.0).
    #[arg(long, default_value_t = 1e-4, value_parser = eatr_tools::args::learning_rate)]
    lr: f64,
    /// Seed of the initial weights (without --init), the data order, times and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How often each frame comes in an epoch: `frames` (every frame once) or `tasks` (a
    /// task with fewer frames repeats, up to 8x, so each instruction comes about as often as
    /// the one with the most frames: docs/training.md).
    #[arg(long, default_value_t = Balance::Frames, value_name = "frames|tasks")]
    balance: Balance,
    /// Start from these weights (same variant and preset) instead of seeded ones.
    #[arg(long, value_name = "W0.safetensors", conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// The frozen backbone, without --init (`model init`'s options): with `pretrained` the
    /// adapters `backbone.adapter.{vision,text}` train with the network.
    #[command(flatten)]
    backbone: crate::model::BackboneArgs,
    /// Where the pretrained encoders live (default: `policy.model.encoders_dir`,
    /// `$EATR_ENCODERS_DIR`, the cache).
    #[arg(long, value_name = "DIR")]
    encoders: Option<PathBuf>,
    /// A JSON object per logged step: step, loss, lr, grad_norm, steps_per_s, epoch, wall_s.
    #[arg(long, value_name = "L.jsonl")]
    log: Option<PathBuf>,
    #[arg(long, default_value_t = 1, value_parser = eatr_tools::args::every_steps)]
    log_every: usize,
    /// Write a checkpoint every this many steps (and when stopped); default: every 10% of
    /// the run.
    #[arg(long, value_parser = eatr_tools::args::every_steps)]
    checkpoint_every: Option<usize>,
    /// Where checkpoints go (default: `<out>.checkpoints/` beside --out); the last two stay.
    #[arg(long, value_name = "DIR")]
    checkpoint_dir: Option<PathBuf>,
    /// Continue the run of this checkpoint: same dataset and settings, the data order and
    /// the optimizer's state restored exactly.
    #[arg(long, value_name = "CKPT.safetensors")]
    resume: Option<PathBuf>,
    /// A held-out dataset (same robot; e.g. `eatrctl demo` on other seeds): its loss, on
    /// fixed batches, times and noise, goes into the log as `val_loss` every --val-every
    /// steps, normalised with the training set's statistics.
    #[arg(long, value_name = "DIR")]
    val_dataset: Option<PathBuf>,
    /// Steps between held-out losses (default: every 10% of the run).
    #[arg(long, value_parser = eatr_tools::args::every_steps, requires = "val_dataset")]
    val_every: Option<usize>,
    /// Batches of --batch samples the held-out loss is the mean of.
    #[arg(long, default_value_t = 4, value_parser = eatr_tools::args::every_steps)]
    val_batches: usize,
    /// Most memory the frames' backbone tokens may take (they are computed once and kept),
    /// GiB.
    #[arg(long, default_value_t = 8.0, value_parser = eatr_tools::args::memory_gib)]
    max_feature_gib: f64,
    /// Keep the backbone's tokens of every episode under DIR (one directory per dataset and
    /// backbone) and read them from there next time, instead of decoding and encoding every
    /// frame again: a resumed or repeated run reads 29 000 pretrained frames' tokens in 38 s instead of encoding them for 30 min. The same size on disk as in
    /// memory (docs/training.md).
    #[arg(long, value_name = "DIR")]
    feature_cache: Option<PathBuf>,
    /// The trained weights (a weights file `eatrd policy` and `eatrctl model` load).
    #[arg(long, value_name = "W.safetensors")]
    out: PathBuf,
}

type Failure = (u8, String);

fn bad(e: impl std::fmt::Display) -> Failure {
    (2, e.to_string())
}

fn failed(e: impl std::fmt::Display) -> Failure {
    (1, e.to_string())
}

pub fn run(config: &Config, args: &TrainArgs) -> ExitCode {
    match train(config, args) {
        Ok(code) => code,
        Err((code, message)) => {
            eatr_tools::esay!("eatrctl train: {message}");
            ExitCode::from(code)
        }
    }
}

/// The frozen part of a run's backbone.
enum Frozen {
    Seeded(SeededBackbone),
    /// The pretrained encoders; their adapters train with the network.
    Pretrained(Box<PretrainedEncoders>),
}

/// The network and backbone a run trains, from --init, --resume or the arguments.
struct Start {
    net: NetConfig,
    backbone: BackboneConfig,
    /// Initial tensors (the network's, perhaps more).
    tensors: HashMap<String, Tensor>,
    init: String,
    resume: Option<checkpoint::Checkpoint>,
}

fn network_of_file(
    metadata: &HashMap<String, String>,
    path: &Path,
    args: &TrainArgs,
    robot_net: &NetConfig,
) -> Result<(NetConfig, BackboneConfig), Failure> {
    let net: NetConfig = metadata
        .get(NETWORK_KEY)
        .ok_or_else(|| bad(format!("{}: no `{NETWORK_KEY}` metadata", path.display())))
        .and_then(|json| {
            serde_json::from_str(json)
                .map_err(|e| bad(format!("{}: `{NETWORK_KEY}`: {e}", path.display())))
        })?;
    if net.variant != args.variant || net.preset != Some(args.preset) {
        return Err(bad(format!(
            "{} holds a {} {} network; this run trains {} {} (give the same --variant and \
             --preset, or other weights)",
            path.display(),
            net.variant,
            net.preset.map_or("custom".into(), |p| p.to_string()),
            args.variant,
            args.preset
        )));
    }
    if net != *robot_net {
        return Err(bad(format!(
            "{}: its network differs from this robot's {} {} network (widths or body groups)",
            path.display(),
            args.variant,
            args.preset
        )));
    }
    let backbone: BackboneConfig = metadata
        .get(BACKBONE_KEY)
        .ok_or_else(|| bad(format!("{}: no `{BACKBONE_KEY}` metadata", path.display())))
        .and_then(|json| {
            serde_json::from_str(json)
                .map_err(|e| bad(format!("{}: `{BACKBONE_KEY}`: {e}", path.display())))
        })?;
    Ok((net, backbone))
}

fn start(config: &Config, args: &TrainArgs) -> Result<Start, Failure> {
    let robot_net = robot_net_config(args.variant, args.preset, &config.robot);
    if let Some(path) = &args.resume {
        let ckpt = checkpoint::read(path).map_err(bad)?;
        let (net, backbone) = network_of_file(&ckpt.metadata, path, args, &robot_net)?;
        return Ok(Start {
            net,
            backbone,
            tensors: ckpt.weights.clone(),
            init: ckpt.record.init.clone(),
            resume: Some(ckpt),
        });
    }
    if let Some(path) = &args.init {
        let file = WeightsFile::read(path, &Device::Cpu).map_err(bad)?;
        let (net, backbone) = network_of_file(&file.metadata, path, args, &robot_net)?;
        return Ok(Start {
            net,
            backbone,
            tensors: file.tensors,
            init: path.display().to_string(),
            resume: None,
        });
    }
    let backbone = args.backbone.config(args.seed)?;
    let weights = init_weights(
        &robot_net,
        &backbone,
        &Normalisation::identity(robot_net.state_dim, robot_net.action_dim),
        args.seed,
    )
    .map_err(bad)?;
    Ok(Start {
        net: robot_net,
        backbone,
        tensors: weights.tensors.into_iter().collect(),
        init: format!("seed {}", args.seed),
        resume: None,
    })
}

fn checkpoint_dir(args: &TrainArgs) -> PathBuf {
    args.checkpoint_dir.clone().unwrap_or_else(|| {
        let mut dir = args.out.as_os_str().to_owned();
        dir.push(".checkpoints");
        PathBuf::from(dir)
    })
}

/// `dataset` (at `dir`) is of this robot: its rate, and its state and action columns, widths
/// first, then the names in order.
pub(crate) fn check_layout(
    dir: &Path,
    dataset: &Dataset,
    robot_spec: &eatr_dataset::DatasetSpec,
) -> Result<(), Failure> {
    let summary = dataset.summary();
    if (summary.fps - robot_spec.fps).abs() > 1e-9 {
        return Err(bad(format!(
            "{}: the dataset runs at {} fps, executor.rate_hz and policy.rate_hz are {}: a \
             sample's actions are the next ticks' commands, the policy's chunk only when the \
             rates are equal",
            dir.display(),
            summary.fps,
            robot_spec.fps
        )));
    }
    // Widths first, then the names: the columns must be this robot's joints, in its order.
    let spec = dataset.spec();
    let columns = [
        ("state", &robot_spec.state_names, &spec.state_names),
        ("action", &robot_spec.action_names, &spec.action_names),
    ];
    for (what, ours, theirs) in columns {
        if ours.len() != theirs.len() {
            return Err(bad(format!(
                "{}: {what} width {}, this robot's {}",
                dir.display(),
                theirs.len(),
                ours.len()
            )));
        }
    }
    for (what, ours, theirs) in columns {
        if let Some((i, (a, b))) = ours
            .iter()
            .zip(theirs)
            .enumerate()
            .find(|(_, (a, b))| a != b)
        {
            return Err(bad(format!(
                "{}: {what} entry {i} is {b:?}, this robot's is {a:?}: a dataset of another \
                 robot or joint order",
                dir.display()
            )));
        }
    }
    Ok(())
}

fn train(config: &Config, args: &TrainArgs) -> Result<ExitCode, Failure> {
    let wall = Instant::now();
    eatr_train::memory::keep_freed_memory();
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        if !parent.is_dir() {
            return Err(bad(format!(
                "--out {}: the folder {} does not exist",
                args.out.display(),
                parent.display()
            )));
        }
    }
    let dataset = Dataset::open(&args.dataset).map_err(bad)?;
    let summary = dataset.summary();
    // The robot's layout; it also refuses a policy rate other than the executor's.
    let robot_spec = crate::demo::dataset_spec(config).map_err(bad)?;
    check_layout(&args.dataset, &dataset, &robot_spec)?;
    let spec = dataset.spec();
    let start = start(config, args)?;
    let device = Device::Cpu;
    // What the frames go through once: the whole seeded backbone, or the pretrained encoders
    // without the adapters, which train with the network.
    let (width_px, height_px) = (spec.image_width_px as usize, spec.image_height_px as usize);
    let owned = match start.backbone {
        BackboneConfig::Seeded {
            seed,
            patch_px,
            max_text_tokens,
        } => Frozen::Seeded(
            SeededBackbone::new(
                seed,
                patch_px,
                max_text_tokens,
                start.net.token_width,
                &device,
            )
            .map_err(failed)?,
        ),
        BackboneConfig::Pretrained {
            stride,
            max_text_tokens,
        } => {
            let dir = crate::model::encoders_of(config, args.encoders.as_deref());
            Frozen::Pretrained(Box::new(
                PretrainedEncoders::load(&dir, stride, max_text_tokens, &device).map_err(bad)?,
            ))
        }
    };
    let (frozen, tokens_per_view, adapter_stride) = match &owned {
        Frozen::Seeded(backbone) => (
            FrozenEncoder::Backbone(backbone),
            backbone.tokens_per_view(width_px, height_px),
            None,
        ),
        Frozen::Pretrained(encoders) => (
            FrozenEncoder::PreAdapter(encoders),
            encoders.tokens_per_view(width_px, height_px),
            Some(encoders.stride()),
        ),
    };

    let bar = indicatif::ProgressBar::new(summary.frames);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} features [{elapsed_precise}] {bar:30} {pos}/{len} frames (ETA {eta})",
        )
        .expect("a valid template"),
    );
    let max_bytes = (args.max_feature_gib * f64::from(1u32 << 30)) as u64;
    // What makes the tokens: a cache made for anything else is another directory. The
    // variants that see the same views share one (the pretrained features come before the
    // adapters, so every variant and preset on one stride shares them).
    let views = ViewLayout::of(&start.net).name();
    let encoder = format!(
        "{};views={views};token_width={};tokens={tokens_per_view};view_px={width_px}x{height_px}",
        serde_json::to_string(&start.backbone).expect("the backbone config serialises"),
        frozen.image_width(),
    );
    let cache_for = |dir: &std::path::Path| -> Result<Option<FeatureCache>, Failure> {
        args.feature_cache
            .as_ref()
            .map(|root| {
                FeatureCache::open(root, dir, &encoder)
                    .map_err(|e| failed(format!("--feature-cache: {e}")))
            })
            .transpose()
    };
    let train_cache = cache_for(&args.dataset)?;
    let featurised = featurise(
        &dataset,
        frozen,
        &start.net,
        tokens_per_view,
        max_bytes,
        train_cache.as_ref(),
        |done, _| bar.set_position(done),
    )
    .map_err(|e| bad(format!("{}: {e}", args.dataset.display())))?;
    bar.finish_and_clear();
    let report_cache = |what: &str, cache: &Option<FeatureCache>, featurised: &Featurised| {
        if let Some(cache) = cache {
            let counts = featurised.cache;
            for reason in featurised.cache_refusals.iter().take(3) {
                eatr_tools::esay!(
                    "eatrctl train: --feature-cache: not used, encoded again: {reason}"
                );
            }
            eatr_tools::say!(
                "{what} features: {} episodes from {}, {} encoded and written, {} cached files replaced",
                counts.read,
                cache.dir().display(),
                counts.written,
                counts.refused
            );
        }
    };
    report_cache("training", &train_cache, &featurised);
    // The held-out set, scaled as the training set: checked and featurised before any step.
    let held_out = match &args.val_dataset {
        Some(dir) => {
            let val_failure = |(code, message): Failure| (code, format!("--val-dataset {message}"));
            let val = Dataset::open(dir).map_err(|e| bad(format!("--val-dataset {e}")))?;
            check_layout(dir, &val, &robot_spec).map_err(val_failure)?;
            let val_spec = val.spec();
            if (val_spec.image_width_px, val_spec.image_height_px)
                != (spec.image_width_px, spec.image_height_px)
            {
                return Err(bad(format!(
                    "--val-dataset {}: views of {}x{} px, the training dataset's ({}) are {}x{}",
                    dir.display(),
                    val_spec.image_width_px,
                    val_spec.image_height_px,
                    args.dataset.display(),
                    spec.image_width_px,
                    spec.image_height_px
                )));
            }
            // One budget for both sets' tokens.
            let used = feature_bytes(
                summary.frames,
                tokens_per_view,
                frozen.image_width(),
                &start.net,
            );
            let val_cache = cache_for(dir)?;
            let val = featurise_with(
                &val,
                frozen,
                &start.net,
                tokens_per_view,
                max_bytes.saturating_sub(used),
                Some(&featurised.normalisation),
                val_cache.as_ref(),
                |_, _| {},
            )
            .map_err(|e| bad(format!("--val-dataset {}: {e}", dir.display())))?;
            report_cache("held-out", &val_cache, &val);
            Some(val.set)
        }
        None => None,
    };
    let features_s = wall.elapsed().as_secs_f64();

    let train_config = TrainConfig {
        steps: args.steps as u64,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        optimizer: AdamWConfig::default(),
        balance: args.balance,
    };
    let mut trainer = match adapter_stride {
        None => Trainer::new(&start.net, start.tensors, featurised.set, train_config),
        Some(stride) => Trainer::with_adapters(
            &start.net,
            stride,
            start.tensors,
            featurised.set,
            train_config,
        ),
    }
    .map_err(bad)?;
    let mut wall_before = 0.0;
    if let Some(ckpt) = &start.resume {
        let r = &ckpt.record;
        if r.config != train_config {
            return Err(bad(format!(
                "the checkpoint's run had --steps {} --batch {} --lr {} --seed {} --balance {}; \
                 give the same to resume it",
                r.config.steps, r.config.batch, r.config.lr, r.config.seed, r.config.balance
            )));
        }
        if r.dataset != featurised.fingerprint {
            return Err(bad(format!(
                "{} is not the dataset the checkpoint trained on ({} episodes, {} frames, \
                 digest {}; this one: {} episodes, {} frames, digest {})",
                args.dataset.display(),
                r.dataset.episodes,
                r.dataset.frames,
                &r.dataset.digest[..12.min(r.dataset.digest.len())],
                featurised.fingerprint.episodes,
                featurised.fingerprint.frames,
                &featurised.fingerprint.digest[..12]
            )));
        }
        trainer
            .restore_optimizer(&ckpt.optimizer, r.steps_done)
            .map_err(bad)?;
        wall_before = r.wall_s;
    }

    let device_tensors = featurised.normalisation.tensors(&device).map_err(failed)?;
    let mut metadata = BTreeMap::new();
    metadata.insert(
        NETWORK_KEY.to_string(),
        serde_json::to_string(&start.net).expect("the network config serialises"),
    );
    metadata.insert(
        BACKBONE_KEY.to_string(),
        serde_json::to_string(&start.backbone).expect("the backbone config serialises"),
    );
    let record = |trainer: &Trainer, wall_s: f64| RunRecord {
        steps_done: trainer.steps_done(),
        config: train_config,
        dataset: featurised.fingerprint.clone(),
        init: start.init.clone(),
        wall_s,
    };

    let mut log = match &args.log {
        Some(path) => {
            // A resumed run appends to its log; a new one starts it afresh.
            let file = std::fs::OpenOptions::new()
                .create(true)
                .write(true)
                .append(start.resume.is_some())
                .truncate(start.resume.is_none())
                .open(path)
                .map_err(|e| bad(format!("--log {}: {e}", path.display())))?;
            Some(std::io::BufWriter::new(file))
        }
        None => None,
    };
    let ckpt_dir = checkpoint_dir(args);
    let ckpt_every = args
        .checkpoint_every
        .map(|k| k as u64)
        .unwrap_or((args.steps as u64 / 10).max(1));
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).map_err(failed)?;
    }

    let total = train_config.steps;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} train [{elapsed_precise}] {bar:30} {pos}/{len} {msg} (ETA {eta})",
        )
        .expect("a valid template"),
    );
    bar.set_position(trainer.steps_done());
    eatr_tools::say!(
        "{} {} on {}: {} samples ({} episodes), batch {}, {} steps from step {} ({:.1} s of features)",
        args.variant,
        args.preset,
        args.dataset.display(),
        trainer.samples(),
        summary.episodes,
        args.batch,
        total,
        trainer.steps_done(),
        features_s
    );
    let val_every = args
        .val_every
        .map(|k| k as u64)
        .unwrap_or((args.steps as u64 / 10).max(1));
    let held_out_loss = |trainer: &Trainer| -> Result<Option<HeldOut>, Failure> {
        match &held_out {
            Some(set) => trainer
                .held_out_loss(set, args.val_batches as u64)
                .map(Some)
                .map_err(failed),
            None => Ok(None),
        }
    };
    let mut last_val = None;
    let loop_start = Instant::now();
    let steps_at_start = trainer.steps_done();
    let (mut first_loss, mut last_loss) = (None, None);
    while trainer.steps_done() < total {
        if stop.load(Ordering::Relaxed) {
            bar.abandon();
            let path = write_checkpoint(
                &ckpt_dir,
                &trainer,
                &device_tensors,
                &metadata,
                &record(&trainer, wall_before + wall.elapsed().as_secs_f64()),
            )?;
            eatr_tools::esay!(
                "eatrctl train: stopped at step {}; checkpoint {} (continue with --resume {})",
                trainer.steps_done(),
                path.display(),
                path.display()
            );
            return Ok(ExitCode::from(130));
        }
        let step = trainer.step().map_err(failed)?;
        first_loss.get_or_insert(step.loss);
        last_loss = Some(step.loss);
        let elapsed = loop_start.elapsed().as_secs_f64();
        let steps_per_s = (step.step - steps_at_start) as f64 / elapsed.max(1e-9);
        bar.set_position(step.step);
        bar.set_message(format!(
            "loss {:.4} lr {:.2e} |g| {:.3} {:.2} steps/s",
            step.loss, step.lr, step.grad_norm, steps_per_s
        ));
        let val_loss = if held_out.is_some() && (step.step % val_every == 0 || step.step == total) {
            held_out_loss(&trainer)?
        } else {
            None
        };
        if val_loss.is_some() {
            last_val = val_loss;
        }
        if let Some(out) = log.as_mut() {
            if step.step % args.log_every as u64 == 0 || step.step == total || val_loss.is_some() {
                let mut line = serde_json::json!({
                    "step": step.step,
                    "loss": step.loss,
                    "lr": step.lr,
                    "grad_norm": step.grad_norm,
                    "clipped": step.clipped,
                    "steps_per_s": steps_per_s,
                    "epoch": step.epoch,
                    "wall_s": wall_before + wall.elapsed().as_secs_f64(),
                });
                if let Some(v) = val_loss {
                    line["val_loss"] = serde_json::json!(v.loss);
                    line["val_loss_views_swapped"] = serde_json::json!(v.loss_views_swapped);
                }
                writeln!(out, "{line}")
                    .and_then(|()| out.flush())
                    .map_err(|e| failed(format!("--log: {e}")))?;
            }
        }
        if step.step % ckpt_every == 0 && step.step < total {
            write_checkpoint(
                &ckpt_dir,
                &trainer,
                &device_tensors,
                &metadata,
                &record(&trainer, wall_before + wall.elapsed().as_secs_f64()),
            )?;
        }
    }
    bar.finish_and_clear();
    let wall_s = wall_before + wall.elapsed().as_secs_f64();
    checkpoint::write(
        &args.out,
        &trainer,
        &device_tensors,
        &metadata,
        &record(&trainer, wall_s),
        false,
    )
    .map_err(bad)?;
    let steps_run = trainer.steps_done() - steps_at_start;
    eatr_tools::say!(
        "{}: {} steps, loss {} -> {}{}, {:.2} steps/s, {:.1} s in all",
        args.out.display(),
        trainer.steps_done(),
        first_loss.map_or("-".into(), |l| format!("{l:.4}")),
        last_loss.map_or("-".into(), |l| format!("{l:.4}")),
        last_val.map_or(String::new(), |v: HeldOut| format!(
            " (held out {:.4}; {:.4} with each sample's views swapped for another's: x{:.2})",
            v.loss,
            v.loss_views_swapped,
            v.view_reliance()
        )),
        steps_run as f64 / loop_start.elapsed().as_secs_f64().max(1e-9),
        wall_s
    );
    Ok(ExitCode::SUCCESS)
}

/// Writes `step-NNNNNNNN.safetensors` into `dir` and keeps the newest two.
fn write_checkpoint(
    dir: &Path,
    trainer: &Trainer,
    norm: &BTreeMap<String, Tensor>,
    metadata: &BTreeMap<String, String>,
    record: &RunRecord,
) -> Result<PathBuf, Failure> {
    std::fs::create_dir_all(dir)
        .map_err(|e| failed(format!("checkpoint folder {}: {e}", dir.display())))?;
    let path = dir.join(format!("step-{:08}.safetensors", trainer.steps_done()));
    checkpoint::write(&path, trainer, norm, metadata, record, true).map_err(failed)?;
    let mut existing: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| failed(format!("checkpoint folder {}: {e}", dir.display())))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("step-") && n.ends_with(".safetensors"))
        })
        .collect();
    existing.sort();
    for old in existing.iter().rev().skip(2) {
        let _ = std::fs::remove_file(old);
    }
    Ok(path)
}
