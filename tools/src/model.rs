//! `eatrctl model init | eval | loss | bench | info`: the EATR-Stereo network offline (POLICY-SPEC's
//! command-line contract).

use candle_core::{DType, Device, Tensor};
use clap::{Args, Subcommand};
use eatr_policy::net::file::{write_tensors, WeightsFile};
use eatr_policy::net::{
    init_weights, kernels, BackboneConfig, EatrPolicy, EatrStereo, Image, NetConfig, Observation,
    Preset, Scope, Variant,
};
use eatr_policy::robot::{encoders_dir, robot_net_config, robot_normalisation};
use eatr_rt_config::rt::vm_steal_ms;
use eatr_rt_config::Config;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(Subcommand)]
pub enum ModelCmd {
    /// Write a weights file with every tensor of a variant, drawn from a seed, with the
    /// network's configuration and the robot's normalisation statistics in it.
    ///
    /// Exit code 0: written; 2: bad arguments or unwritable file.
    Init {
        #[command(flatten)]
        shape: Shape,
        #[command(flatten)]
        backbone: BackboneArgs,
        /// Seed of the weights (the same seed gives the same file).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_name = "W.safetensors")]
        out: PathBuf,
    },
    /// Run the network on the token sequences of an inputs file: writes C, r, h, C_routed
    /// (where the variant has them), v (velocity at x, tau) and chunk (4 Euler steps from
    /// noise).
    ///
    /// Exit code 0: written; 1: the computation failed; 2: bad arguments or files.
    Eval {
        /// Variant; with --preset, the weights file needs no metadata.
        #[arg(long)]
        variant: Option<Variant>,
        #[arg(long)]
        preset: Option<Preset>,
        #[arg(long, value_name = "W.safetensors")]
        weights: PathBuf,
        /// M (B,N,d), A (B,N,d), L (B,N_L,d), S (B,K,D_s), x (B,H,D_a), tau (B) i64,
        /// noise (B,H,D_a).
        #[arg(long, value_name = "I.safetensors")]
        inputs: PathBuf,
        #[arg(long, value_name = "O.safetensors")]
        out: PathBuf,
    },
    /// The flow-matching training objective on given inputs (POLICY-SPEC, "Training
    /// objective"): writes `loss` (1), `x_t` and `v`; with --grads, d loss / d tensor for
    /// every trainable tensor, under the tensor's own name.
    ///
    /// Exit code 0: written; 1: the computation failed; 2: bad arguments or files.
    Loss {
        /// Variant; with --preset, the weights file needs no metadata.
        #[arg(long)]
        variant: Option<Variant>,
        #[arg(long)]
        preset: Option<Preset>,
        #[arg(long, value_name = "W.safetensors")]
        weights: PathBuf,
        /// M (B,N,d), A (B,N,d), L (B,N_L,d), S (B,K,D_s), actions (B,H,D_a), t (B) f32 in
        /// [0, 1), noise (B,H,D_a).
        #[arg(long, value_name = "I.safetensors")]
        inputs: PathBuf,
        #[arg(long, value_name = "O.safetensors")]
        out: PathBuf,
        /// Where to write the gradients (f32, one per trainable tensor).
        #[arg(long, value_name = "G.safetensors")]
        grads: Option<PathBuf>,
    },
    /// Time training steps on one fixed batch (an inputs file of `loss`): the objective,
    /// its gradients, clipping and one AdamW update, as `eatrctl train` steps — the side by
    /// side of tools/bench/train_torch.py (BENCHMARKS.md).
    ///
    /// Exit code 0: timed; 1: a step failed; 2: bad arguments or files.
    TrainBench {
        #[arg(long, value_name = "W.safetensors")]
        weights: PathBuf,
        #[arg(long, value_name = "I.safetensors")]
        inputs: PathBuf,
        #[arg(long, default_value_t = 20, value_parser = eatr_tools::args::steps)]
        steps: usize,
        #[arg(long, default_value_t = 3, value_parser = eatr_tools::args::warmup_steps)]
        warmup: usize,
    },
    /// Time full policy steps (backbone on two 240x320 views, context, router, 4 Euler
    /// steps) on this machine: p50/p99 after warm-up.
    Bench {
        #[command(flatten)]
        shape: Shape,
        #[command(flatten)]
        backbone: BackboneArgs,
        /// Directory of the pretrained encoders (default: $EATR_ENCODERS_DIR, else the cache).
        #[arg(long, value_name = "DIR")]
        encoders: Option<PathBuf>,
        /// A weights file to time instead of seeded weights.
        #[arg(long, value_name = "W.safetensors")]
        weights: Option<PathBuf>,
        #[arg(long, default_value_t = 200, value_parser = eatr_tools::args::steps)]
        steps: usize,
        #[arg(long, default_value_t = 20, value_parser = eatr_tools::args::warmup_steps)]
        warmup: usize,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Run the pretrained encoders alone: EfficientNet-Lite0 features of an image (tensor
    /// `image`, u8, (H, W, 3) RGB, in a safetensors file) and/or the MiniLM hidden state of a
    /// text, written as `features`, `ids` and `hidden` (checked against
    /// tools/reference/encoders_ref.py).
    ///
    /// Exit code 0: written; 1: the computation failed; 2: bad arguments, files or encoders.
    Features {
        #[arg(long, value_name = "DIR")]
        encoders: Option<PathBuf>,
        #[arg(long, value_name = "I.safetensors")]
        image: Option<PathBuf>,
        #[arg(long, default_value_t = 16)]
        stride: usize,
        #[arg(long)]
        text: Option<String>,
        #[arg(long, default_value_t = 32, value_parser = eatr_tools::args::max_tokens)]
        max_tokens: usize,
        #[arg(long, value_name = "F.safetensors")]
        out: PathBuf,
    },
    /// A weights file against recorded demonstrations, open loop: at each frame of a
    /// LeRobot dataset the network sees what the policy role would (both views, the last K
    /// states, the episode's task) and its chunk is compared with the actions the
    /// demonstration sent next, per joint group, beside a baseline that holds the previous
    /// command. Nothing acts on the chunks: this is the fit alone, to set beside a
    /// closed-loop `eatrctl sim episode --policy model`.
    ///
    /// Exit code 0: compared; 1: inference failed or no frame to compare; 2: bad arguments,
    /// weights or dataset.
    OpenLoop {
        #[arg(long, value_name = "W.safetensors")]
        weights: PathBuf,
        /// A LeRobot v2.1 dataset of this robot (e.g. `eatrctl demo` on seeds the weights
        /// were not trained on).
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        /// Evaluate every this many frames of each episode.
        #[arg(long, default_value_t = 1, value_parser = eatr_tools::args::steps)]
        every: usize,
        /// At most this many episodes (the first ones).
        #[arg(long, value_parser = eatr_tools::args::steps)]
        episodes: Option<usize>,
        /// Directory of the pretrained encoders (default: $EATR_ENCODERS_DIR, else the cache).
        #[arg(long, value_name = "DIR")]
        encoders: Option<PathBuf>,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Print a weights file's metadata and tensor count.
    Info {
        #[arg(value_name = "W.safetensors")]
        weights: PathBuf,
    },
}

#[derive(Args, Clone)]
pub struct BackboneArgs {
    /// The frozen backbone the network is made for.
    #[arg(long, default_value = "seeded", value_parser = ["seeded", "pretrained"])]
    backbone: String,
    /// Stride of the image tokens, px (16 or 32): the pretrained encoder's feature-map
    /// stride, or the seeded backbone's patch size (32: a quarter of the tokens, each over
    /// four times the pixels).
    #[arg(long, default_value_t = 16)]
    stride: usize,
}

impl BackboneArgs {
    pub(crate) fn config(&self, seed: u64) -> Result<BackboneConfig, (u8, String)> {
        match self.backbone.as_str() {
            "pretrained" => {
                if eatr_policy::net::pretrained::feature_channels(self.stride).is_none() {
                    return Err(bad(format!("--stride {} is not 16 or 32", self.stride)));
                }
                Ok(BackboneConfig::Pretrained {
                    stride: self.stride,
                    max_text_tokens: 32,
                })
            }
            _ => match self.stride {
                16 | 32 => Ok(BackboneConfig::Seeded {
                    seed,
                    patch_px: self.stride,
                    max_text_tokens: 32,
                }),
                other => Err(bad(format!(
                    "--stride {other} is not 16 or 32 (the seeded backbone's patch size)"
                ))),
            },
        }
    }
}

#[derive(Args, Clone)]
pub struct Shape {
    #[arg(long, default_value = "eatr")]
    variant: Variant,
    #[arg(long, default_value = "cpu")]
    preset: Preset,
}

pub fn run(config: &Config, cmd: ModelCmd) -> ExitCode {
    let result = match cmd {
        ModelCmd::Init {
            shape,
            backbone,
            seed,
            out,
        } => backbone
            .config(seed)
            .and_then(|b| init(config, &shape, &b, seed, &out)),
        ModelCmd::Eval {
            variant,
            preset,
            weights,
            inputs,
            out,
        } => eval(variant, preset, &weights, &inputs, &out),
        ModelCmd::Loss {
            variant,
            preset,
            weights,
            inputs,
            out,
            grads,
        } => loss(variant, preset, &weights, &inputs, &out, grads.as_deref()),
        ModelCmd::TrainBench {
            weights,
            inputs,
            steps,
            warmup,
        } => train_bench(&weights, &inputs, steps, warmup),
        ModelCmd::Bench {
            shape,
            backbone,
            encoders,
            weights,
            steps,
            warmup,
            json,
        } => backbone.config(0).and_then(|b| {
            let encoders = encoders_of(config, encoders.as_deref());
            bench(
                config,
                &shape,
                &b,
                &encoders,
                weights.as_deref(),
                steps,
                warmup,
                json,
            )
        }),
        ModelCmd::Features {
            encoders,
            image,
            stride,
            text,
            max_tokens,
            out,
        } => {
            let encoders = encoders_of(config, encoders.as_deref());
            features(
                &encoders,
                image.as_deref(),
                stride,
                text.as_deref(),
                max_tokens,
                &out,
            )
        }
        ModelCmd::OpenLoop {
            weights,
            dataset,
            every,
            episodes,
            encoders,
            json,
        } => {
            let encoders = encoders_of(config, encoders.as_deref());
            open_loop(
                config,
                &weights,
                &dataset,
                &encoders,
                crate::open_loop::Selection { every, episodes },
                json,
            )
        }
        ModelCmd::Info { weights } => info(&weights),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, message)) => {
            eatr_tools::esay!("eatrctl model: {message}");
            ExitCode::from(code)
        }
    }
}

type CmdResult = Result<(), (u8, String)>;

fn open_loop(
    config: &Config,
    weights: &Path,
    dataset: &Path,
    encoders: &Path,
    selection: crate::open_loop::Selection,
    json: bool,
) -> CmdResult {
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} open-loop [{elapsed_precise}] {bar:30} {pos}/{len} frames (ETA {eta})",
        )
        .expect("a valid template"),
    );
    let report = crate::open_loop::open_loop(
        config,
        weights,
        dataset,
        encoders,
        selection,
        |done, total| {
            bar.set_length(total);
            bar.set_position(done);
        },
    )?;
    bar.finish_and_clear();
    if json {
        eatr_tools::say!(
            "{}",
            serde_json::to_string(&report).expect("the report serialises")
        );
    } else {
        eatr_tools::say!("{}", crate::open_loop::table(&report));
    }
    Ok(())
}

/// The pretrained encoders' directory: `--encoders`, else `policy.model.encoders_dir`, else
/// [`encoders_dir`]'s default.
pub(crate) fn encoders_of(config: &Config, flag: Option<&Path>) -> PathBuf {
    encoders_dir(flag.or(config.policy.model.encoders_dir.as_deref()))
}

fn bad(e: impl std::fmt::Display) -> (u8, String) {
    (2, e.to_string())
}

fn failed(e: impl std::fmt::Display) -> (u8, String) {
    (1, e.to_string())
}

fn init(
    config: &Config,
    shape: &Shape,
    backbone: &BackboneConfig,
    seed: u64,
    out: &Path,
) -> CmdResult {
    let net = robot_net_config(shape.variant, shape.preset, &config.robot);
    let weights =
        init_weights(&net, backbone, &robot_normalisation(&config.robot), seed).map_err(bad)?;
    WeightsFile::write(out, &weights.tensors, &weights.metadata).map_err(bad)?;
    let params: usize = weights
        .tensors
        .iter()
        .filter(|(name, _)| !name.starts_with("norm."))
        .map(|(_, t)| t.elem_count())
        .sum();
    eatr_tools::say!(
        "{}: {} {} seed {seed}, {} tensors, {:.2} M parameters",
        out.display(),
        shape.variant,
        shape.preset,
        weights.tensors.len(),
        params as f64 / 1e6
    );
    Ok(())
}

fn input<'a>(file: &'a WeightsFile, name: &str, dtype: DType) -> Result<&'a Tensor, (u8, String)> {
    let tensor = file.tensor(name).map_err(bad)?;
    if tensor.dtype() != dtype {
        return Err(bad(format!(
            "{}: input `{name}` has dtype {:?}, expected {dtype:?}",
            file.path.display(),
            tensor.dtype()
        )));
    }
    Ok(tensor)
}

fn eval(
    variant: Option<Variant>,
    preset: Option<Preset>,
    weights: &Path,
    inputs: &Path,
    out: &Path,
) -> CmdResult {
    // EATR_POLICY_KERNELS before anything else: a bad value is the error to report.
    let path = kernels::selected().map_err(bad)?;
    let device = Device::Cpu;
    let file = WeightsFile::read(weights, &device).map_err(bad)?;
    let config = network_of(variant, preset, &file)?;
    let inputs_file = WeightsFile::read(inputs, &device).map_err(bad)?;
    let net = EatrStereo::load(&config, &Scope::from_tensors(file.tensors, &device))
        .map_err(|e| bad(format!("{}: {e}", weights.display())))?;
    let m = input(&inputs_file, "M", DType::F32)?;
    let a = input(&inputs_file, "A", DType::F32)?;
    let l = input(&inputs_file, "L", DType::F32)?;
    let s = input(&inputs_file, "S", DType::F32)?;
    let x = input(&inputs_file, "x", DType::F32)?;
    let tau = input(&inputs_file, "tau", DType::I64)?;
    let noise = input(&inputs_file, "noise", DType::F32)?;
    let obs = Observation { m, a, l, s };
    net.check(&obs)
        .map_err(|e| bad(format!("{}: {e}", inputs.display())))?;
    let batch = m.dims()[0];
    let chunk_shape = [batch, config.horizon, config.action_dim];
    expect_shape(inputs, "x", x, &chunk_shape)?;
    expect_shape(inputs, "noise", noise, &chunk_shape)?;
    expect_shape(inputs, "tau", tau, &[batch])?;

    let ctx = net.step_context(&obs).map_err(failed)?;
    let mut outputs = BTreeMap::new();
    for (name, tensor) in [
        ("C", &ctx.c),
        ("r", &ctx.r),
        ("h", &ctx.h),
        ("C_routed", &ctx.c_routed),
    ] {
        if let Some(t) = tensor {
            outputs.insert(name.to_string(), t.clone());
        }
    }
    outputs.insert("v".into(), net.velocity(&ctx, x, tau).map_err(failed)?);
    outputs.insert("chunk".into(), net.sample(&ctx, noise).map_err(failed)?);
    write_tensors(out, &outputs, &BTreeMap::new()).map_err(bad)?;
    let names: Vec<&String> = outputs.keys().collect();
    eatr_tools::say!("{}: {names:?} (kernels: {path})", out.display());
    Ok(())
}

/// A network as trainable variables and the objective's inputs, every shape and `t`
/// checked: what `loss` and `train-bench` start from.
struct Trainable {
    config: NetConfig,
    scope: Scope,
    net: EatrStereo,
    inputs: WeightsFile,
}

impl Trainable {
    fn load(
        variant: Option<Variant>,
        preset: Option<Preset>,
        weights: &Path,
        inputs: &Path,
    ) -> Result<Self, (u8, String)> {
        kernels::selected().map_err(bad)?;
        let device = Device::Cpu;
        let file = WeightsFile::read(weights, &device).map_err(bad)?;
        let config = network_of(variant, preset, &file)?;
        let inputs_file = WeightsFile::read(inputs, &device).map_err(bad)?;
        let scope = Scope::trainable(file.tensors, &device);
        let net = EatrStereo::load(&config, &scope)
            .map_err(|e| bad(format!("{}: {e}", weights.display())))?;
        let this = Self {
            config,
            scope,
            net,
            inputs: inputs_file,
        };
        this.check()?;
        Ok(this)
    }

    fn get(&self, name: &str) -> Result<&Tensor, (u8, String)> {
        input(&self.inputs, name, DType::F32)
    }

    /// `(M, A, L, S)` as an observation, then `actions`, `t`, `noise`.
    fn batch(&self) -> Result<(Observation<'_>, [&Tensor; 3]), (u8, String)> {
        let obs = Observation {
            m: self.get("M")?,
            a: self.get("A")?,
            l: self.get("L")?,
            s: self.get("S")?,
        };
        Ok((
            obs,
            [self.get("actions")?, self.get("t")?, self.get("noise")?],
        ))
    }

    fn check(&self) -> CmdResult {
        let path = self.inputs.path.clone();
        let (obs, [actions, t, noise]) = self.batch()?;
        self.net
            .check(&obs)
            .map_err(|e| bad(format!("{}: {e}", path.display())))?;
        let batch = obs.m.dims()[0];
        let chunk_shape = [batch, self.config.horizon, self.config.action_dim];
        expect_shape(&path, "actions", actions, &chunk_shape)?;
        expect_shape(&path, "noise", noise, &chunk_shape)?;
        expect_shape(&path, "t", t, &[batch])?;
        let times = t.to_vec1::<f32>().map_err(failed)?;
        if let Some((i, bad_t)) = times
            .iter()
            .enumerate()
            .find(|(_, t)| !(0.0..1.0).contains(*t))
        {
            return Err(bad(format!(
                "{}: input `t`[{i}] = {bad_t} is outside [0, 1)",
                path.display()
            )));
        }
        Ok(())
    }
}

/// `eatrctl model loss`: the objective, and with `grads` its gradient for every tensor the
/// network reads (trainable variables: the differentiable path, not the fast kernels).
fn loss(
    variant: Option<Variant>,
    preset: Option<Preset>,
    weights: &Path,
    inputs: &Path,
    out: &Path,
    grads: Option<&Path>,
) -> CmdResult {
    let trainable = Trainable::load(variant, preset, weights, inputs)?;
    let (obs, [actions, t, noise]) = trainable.batch()?;
    let (net, scope) = (&trainable.net, &trainable.scope);
    let objective = eatr_policy::net::objective::flow_matching_loss(net, &obs, actions, t, noise)
        .map_err(failed)?;
    let mut outputs = BTreeMap::new();
    outputs.insert("loss".to_string(), objective.loss.clone());
    outputs.insert("x_t".to_string(), objective.x_t.clone());
    outputs.insert("v".to_string(), objective.v.clone());
    write_tensors(out, &outputs, &BTreeMap::new()).map_err(bad)?;
    let value = objective
        .loss
        .to_vec1::<f32>()
        .map_err(failed)?
        .first()
        .copied()
        .unwrap_or(f32::NAN);
    eatr_tools::say!("{}: loss {value:.6}", out.display());
    if let Some(grads_path) = grads {
        let store = objective.loss.backward().map_err(failed)?;
        let mut gradients = BTreeMap::new();
        let mut unreached = Vec::new();
        for (name, var) in scope.vars() {
            let gradient = match store.get(var.as_tensor()) {
                Some(g) => g.clone(),
                None => {
                    unreached.push(name.clone());
                    var.as_tensor().zeros_like().map_err(failed)?
                }
            };
            gradients.insert(name, gradient);
        }
        write_tensors(grads_path, &gradients, &BTreeMap::new()).map_err(bad)?;
        eatr_tools::say!(
            "{}: gradients of {} tensors",
            grads_path.display(),
            gradients.len()
        );
        if !unreached.is_empty() {
            // Written as zeros, but a tensor the loss never reaches is a bug worth seeing.
            eatr_tools::esay!(
                "eatrctl model: no gradient reached {} tensors (written as zeros): {}",
                unreached.len(),
                unreached.join(", ")
            );
        }
    }
    Ok(())
}

/// `eatrctl model train-bench`: training steps on one fixed batch, timed.
fn train_bench(weights: &Path, inputs: &Path, steps: usize, warmup: usize) -> CmdResult {
    eatr_train::memory::keep_freed_memory();
    let trainable = Trainable::load(None, None, weights, inputs)?;
    let (obs, [actions, t, noise]) = trainable.batch()?;
    let (net, scope, config) = (&trainable.net, &trainable.scope, &trainable.config);
    let mut optimizer =
        eatr_train::AdamW::new(scope.vars(), eatr_train::AdamWConfig::default()).map_err(failed)?;
    let mut step = || -> candle_core::Result<f32> {
        let objective =
            eatr_policy::net::objective::flow_matching_loss(net, &obs, actions, t, noise)?;
        let grads = objective.loss.backward()?;
        optimizer.step(&grads, 1e-4)?;
        Ok(objective.loss.to_vec1::<f32>()?[0])
    };
    let first_loss = step().map_err(failed)?;
    for _ in 1..warmup {
        step().map_err(failed)?;
    }
    let start = Instant::now();
    let mut last_loss = first_loss;
    for _ in 0..steps {
        last_loss = step().map_err(failed)?;
    }
    let elapsed = start.elapsed().as_secs_f64();
    eatr_tools::say!(
        "{}",
        serde_json::json!({
            "impl": "eatr-candle",
            "variant": config.variant.to_string(),
            "threads": candle_core::utils::get_num_threads(),
            "batch": obs.m.dims()[0],
            "steps": steps,
            "steps_per_s": steps as f64 / elapsed,
            "ms_per_step": 1e3 * elapsed / steps as f64,
            "first_loss": first_loss,
            "last_loss": last_loss,
        })
    );
    Ok(())
}

/// An input's shape, or an error naming the input, the file and both shapes.
fn expect_shape(inputs: &Path, name: &str, t: &Tensor, shape: &[usize]) -> CmdResult {
    if t.dims() == shape {
        Ok(())
    } else {
        Err(bad(format!(
            "{}: input `{name}` has shape {:?}, expected {shape:?}",
            inputs.display(),
            t.dims()
        )))
    }
}

/// The network a command runs: `--variant`/`--preset`, else the file's metadata.
fn network_of(
    variant: Option<Variant>,
    preset: Option<Preset>,
    file: &WeightsFile,
) -> Result<NetConfig, (u8, String)> {
    let weights = &file.path;
    let config = match (variant, preset, &file.network) {
        (Some(v), Some(p), _) => NetConfig::preset(v, p),
        (None, None, Some(c)) => c.clone(),
        (Some(v), None, Some(c)) if c.variant == v => c.clone(),
        (None, None, None) => {
            return Err(bad(format!(
                "{} has no `eatr.network` metadata: give --variant and --preset",
                weights.display()
            )))
        }
        _ => {
            return Err(bad(
                "give both --variant and --preset, or neither (to use the file's metadata)",
            ))
        }
    };
    Ok(config)
}

/// A deterministic textured test view (the backbone's cost does not depend on content).
fn test_view(width: usize, height: usize, phase: usize) -> Vec<u8> {
    let mut rgb = vec![0u8; width * height * 3];
    for y in 0..height {
        for x in 0..width {
            let i = (y * width + x) * 3;
            rgb[i] = ((x + phase) * 255 / width) as u8;
            rgb[i + 1] = (y * 255 / height) as u8;
            rgb[i + 2] = (((x / 8) ^ (y / 8)) & 1) as u8 * 200;
        }
    }
    rgb
}

fn percentile(sorted_ms: &[f64], q: f64) -> f64 {
    let i = ((sorted_ms.len() as f64 - 1.0) * q).round() as usize;
    sorted_ms[i.min(sorted_ms.len() - 1)]
}

#[allow(clippy::too_many_arguments)]
fn bench(
    config: &Config,
    shape: &Shape,
    backbone: &BackboneConfig,
    encoders: &Path,
    weights: Option<&Path>,
    steps: usize,
    warmup: usize,
    json: bool,
) -> CmdResult {
    if steps == 0 {
        return Err(bad("--steps must be at least 1"));
    }
    // As the policy role sets up its process (before candle first runs: it sizes its pools
    // then), so the bench sees the role's allocator and threads.
    eatr_rt_config::rt::keep_heap_memory();
    eatr_policy::net::set_thread_defaults();
    kernels::selected().map_err(bad)?;
    let (path, _temp) = bench_weights(config, shape, backbone, weights)?;
    let mut policy = EatrPolicy::load(&path, 1, encoders).map_err(bad)?;
    let net = policy.config().clone();
    policy
        .set_instruction(&config.policy.instruction)
        .map_err(failed)?;
    let (w, h) = (
        config.camera.width_px as usize,
        config.camera.height_px as usize,
    );
    let (left, right) = (test_view(w, h, 0), test_view(w, h, 7));
    let primary = Image::new(w, h, &left).expect("sized");
    let auxiliary = Image::new(w, h, &right).expect("sized");
    let home: Vec<f32> = robot_normalisation(&config.robot).state_mean;
    let history = vec![home; net.history];
    let mut chunk = vec![0f32; net.horizon * net.action_dim];
    let timings = Timings::measure(warmup, steps, || {
        policy
            .infer(&primary, &auxiliary, &history, &mut chunk)
            .map_err(failed)
    })?;
    let stride = match backbone {
        BackboneConfig::Pretrained { stride, .. } => *stride,
        BackboneConfig::Seeded { patch_px, .. } => *patch_px,
    };
    let run = BenchRun {
        tokens: w.div_ceil(stride) * h.div_ceil(stride),
        threads: eatr_policy::net::threads::thread_count_label(),
        steps,
        warmup,
        timings,
    };
    let report = run.report(&policy);
    if json {
        eatr_tools::say!("{report}");
    } else {
        run.print_summary(&policy, &report);
    }
    Ok(())
}

/// The weights `model bench` runs: the given file, or one drawn from seed 0 into a temporary
/// directory that is removed when the returned guard drops.
fn bench_weights(
    config: &Config,
    shape: &Shape,
    backbone: &BackboneConfig,
    weights: Option<&Path>,
) -> Result<(PathBuf, Option<TempDir>), (u8, String)> {
    Ok(match weights {
        Some(p) => (p.to_path_buf(), None),
        None => {
            let dir = std::env::temp_dir().join(format!("eatr-bench-{}", std::process::id()));
            std::fs::create_dir_all(&dir).map_err(bad)?;
            let path = dir.join("bench.safetensors");
            init(config, shape, backbone, 0, &path)?;
            (path, Some(TempDir(dir)))
        }
    })
}

/// Inference times of a bench, sorted, with the steps the hypervisor stole CPU time during.
struct Timings {
    all_ms: Vec<f64>,
    /// Steps during which the hypervisor ran someone else on one of our CPUs (steal time in
    /// /proc/stat), kept apart: on a shared VM they are the tail, whatever the network does.
    unstolen_ms: Vec<f64>,
    steal_ms: f64,
    stolen_steps: usize,
}

impl Timings {
    /// Runs `infer` `warmup` times untimed, then `steps` times timed.
    fn measure(
        warmup: usize,
        steps: usize,
        mut infer: impl FnMut() -> CmdResult,
    ) -> Result<Self, (u8, String)> {
        for _ in 0..warmup {
            infer()?;
        }
        let mut all_ms = Vec::with_capacity(steps);
        let mut unstolen_ms = Vec::with_capacity(steps);
        let (mut steal_ms, mut stolen_steps) = (0f64, 0usize);
        for _ in 0..steps {
            let steal_before = vm_steal_ms();
            let start = Instant::now();
            infer()?;
            let elapsed_ms = start.elapsed().as_secs_f64() * 1e3;
            all_ms.push(elapsed_ms);
            match (steal_before, vm_steal_ms()) {
                (Some(before), Some(after)) if after > before => {
                    steal_ms += after - before;
                    stolen_steps += 1;
                }
                _ => unstolen_ms.push(elapsed_ms),
            }
        }
        all_ms.sort_by(f64::total_cmp);
        unstolen_ms.sort_by(f64::total_cmp);
        Ok(Self {
            all_ms,
            unstolen_ms,
            steal_ms,
            stolen_steps,
        })
    }

    fn mean_ms(&self) -> f64 {
        self.all_ms.iter().sum::<f64>() / self.all_ms.len() as f64
    }
}

/// What a bench ran and measured.
struct BenchRun {
    tokens: usize,
    threads: String,
    steps: usize,
    warmup: usize,
    timings: Timings,
}

impl BenchRun {
    /// The `--json` line.
    fn report(&self, policy: &EatrPolicy) -> serde_json::Value {
        let t = &self.timings;
        serde_json::json!({
            "model": policy.model_id(),
            "backbone": policy.backbone_name(),
            "visual_tokens_per_view": self.tokens,
            "threads": self.threads,
            "kernels": policy.kernels().name(),
            "cpu": cpu_model(),
            "steps": self.steps,
            "warmup": self.warmup,
            "p50_ms": percentile(&t.all_ms, 0.5),
            "p99_ms": percentile(&t.all_ms, 0.99),
            "max_ms": t.all_ms[t.all_ms.len() - 1],
            "mean_ms": t.mean_ms(),
            "vm_steal_ms": t.steal_ms,
            "stolen_steps": t.stolen_steps,
            "p50_unstolen_ms": (!t.unstolen_ms.is_empty()).then(|| percentile(&t.unstolen_ms, 0.5)),
            "p99_unstolen_ms": (!t.unstolen_ms.is_empty()).then(|| percentile(&t.unstolen_ms, 0.99)),
        })
    }

    /// The human summary of `report`, and a second line when steal time spoiled some steps.
    fn print_summary(&self, policy: &EatrPolicy, report: &serde_json::Value) {
        let (tokens, threads, steps, warmup) =
            (self.tokens, &self.threads, self.steps, self.warmup);
        let t = &self.timings;
        eatr_tools::say!(
            "{} ({}), 2 x {tokens} visual tokens, {threads} threads, kernels {}, {}: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms, mean {:.2} ms over {steps} steps after {warmup} warm-up",
            policy.model_id(),
            policy.backbone_name(),
            policy.kernels(),
            cpu_model(),
            report["p50_ms"].as_f64().unwrap_or(0.0),
            report["p99_ms"].as_f64().unwrap_or(0.0),
            report["max_ms"].as_f64().unwrap_or(0.0),
            t.mean_ms()
        );
        if t.stolen_steps > 0 {
            let others = match (
                report["p50_unstolen_ms"].as_f64(),
                report["p99_unstolen_ms"].as_f64(),
            ) {
                (Some(p50), Some(p99)) => format!(
                    "the other {}: p50 {p50:.2} ms, p99 {p99:.2} ms",
                    t.unstolen_ms.len()
                ),
                _ => "no step was without it".to_string(),
            };
            eatr_tools::say!(
                "the hypervisor took {:.0} ms of CPU during {} of the {steps} steps (steal time); {others}",
                t.steal_ms, t.stolen_steps
            );
        }
    }
}

/// The CPU's model name (`/proc/cpuinfo`), so a recorded number says what it ran on.
fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name") || l.starts_with("Model"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn features(
    encoders: &Path,
    image: Option<&Path>,
    stride: usize,
    text: Option<&str>,
    max_tokens: usize,
    out: &Path,
) -> CmdResult {
    use eatr_policy::net::pretrained::{load_efficientnet, MiniLm};
    if image.is_none() && text.is_none() {
        return Err(bad("give --image, --text or both"));
    }
    let device = Device::Cpu;
    let mut outputs = BTreeMap::new();
    if let Some(image_path) = image {
        let file = WeightsFile::read(image_path, &device).map_err(bad)?;
        let tensor = input(&file, "image", DType::U8)?;
        let [h, w, 3] = tensor.dims() else {
            return Err(bad(format!(
                "{}: `image` has shape {:?}, expected (H, W, 3)",
                image_path.display(),
                tensor.dims()
            )));
        };
        let (h, w) = (*h, *w);
        let rgb = tensor
            .flatten_all()
            .and_then(|t| t.to_vec1::<u8>())
            .map_err(failed)?;
        let net = load_efficientnet(encoders, stride, &device).map_err(bad)?;
        let image = Image::new(w, h, &rgb).expect("sized from the tensor");
        outputs.insert(
            "features".to_string(),
            net.features(&image).map_err(failed)?,
        );
    }
    if let Some(text) = text {
        let minilm =
            MiniLm::load(&encoders.join("all-minilm-l6-v2"), max_tokens, &device).map_err(bad)?;
        let ids: Vec<i64> = minilm
            .token_ids(text)
            .map_err(failed)?
            .into_iter()
            .map(i64::from)
            .collect();
        let count = ids.len();
        outputs.insert(
            "ids".to_string(),
            Tensor::from_vec(ids, count, &device).map_err(failed)?,
        );
        outputs.insert("hidden".to_string(), minilm.hidden(text).map_err(failed)?);
    }
    write_tensors(out, &outputs, &BTreeMap::new()).map_err(bad)?;
    let shapes: Vec<String> = outputs
        .iter()
        .map(|(k, t)| format!("{k} {:?}", t.dims()))
        .collect();
    eatr_tools::say!("{}: {}", out.display(), shapes.join(", "));
    Ok(())
}

fn info(weights: &Path) -> CmdResult {
    let file = WeightsFile::read(weights, &Device::Cpu).map_err(bad)?;
    let mut metadata: Vec<_> = file.metadata.iter().collect();
    metadata.sort();
    for (key, value) in metadata {
        eatr_tools::say!("{key}: {value}");
    }
    let params: usize = file.tensors.values().map(|t| t.elem_count()).sum();
    eatr_tools::say!(
        "{} tensors, {:.2} M values",
        file.tensors.len(),
        params as f64 / 1e6
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(backbone: &str, stride: usize) -> BackboneArgs {
        BackboneArgs {
            backbone: backbone.into(),
            stride,
        }
    }

    #[test]
    fn the_stride_is_the_seeded_backbones_patch_size() {
        assert_eq!(
            args("seeded", 16).config(7).unwrap(),
            BackboneConfig::seeded(7)
        );
        match args("seeded", 32).config(7).unwrap() {
            BackboneConfig::Seeded { seed, patch_px, .. } => assert_eq!((seed, patch_px), (7, 32)),
            other => panic!("{other:?}"),
        }
        for backbone in ["seeded", "pretrained"] {
            let error = args(backbone, 24).config(0).unwrap_err().1;
            assert!(error.contains("--stride 24 is not 16 or 32"), "{error}");
        }
    }
}
