//! One training run: the network as trainable variables, AdamW, the schedule and the data
//! order, stepped one batch at a time. No I/O: the shell (`eatrctl train`) logs, draws the
//! progress bar and writes checkpoints ([`crate::checkpoint`]).

use candle_core::{Device, Tensor};
use std::collections::{BTreeMap, HashMap};

use eatr_policy::net::objective::flow_matching_loss;
use eatr_policy::net::pretrained::{feature_channels, Adapters, MiniLm};
use eatr_policy::net::{BuildError, EatrStereo, NetConfig, Observation, Scope};

use crate::optimizer::{AdamW, AdamWConfig};
use crate::order::{self, Balance, DataOrder};
use crate::samples::TrainingSet;
use crate::schedule::WarmupCosine;

/// What a run is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// Steps of the whole run (the schedule's length).
    pub steps: u64,
    /// Samples per step.
    pub batch: usize,
    /// The peak learning rate.
    pub lr: f64,
    /// Seed of the data order, the times and the noise.
    pub seed: u64,
    pub optimizer: AdamWConfig,
    /// How often each sample comes in an epoch (checkpoints from before it: every frame once).
    #[serde(default)]
    pub balance: Balance,
}

/// A run cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("the network: {0}")]
    Build(#[from] BuildError),
    #[error("the pretrained backbone's adapters: {0}")]
    Adapters(String),
    #[error("training data: {0}")]
    Data(String),
    #[error("a training step: {0}")]
    Step(#[from] candle_core::Error),
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLog {
    /// Steps done after this one (1 after the first).
    pub step: u64,
    pub loss: f64,
    pub lr: f64,
    /// The gradients' global norm before clipping.
    pub grad_norm: f64,
    pub clipped: bool,
    /// Passes over the data so far.
    pub epoch: f64,
}

/// The objective on a held-out set ([`Trainer::held_out_loss`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldOut {
    pub loss: f64,
    /// The same samples, draws and batches with each sample's two views taken from another
    /// sample of its task in the batch. `loss_views_swapped - loss` is how much the network
    /// relies on its cameras: about zero for one that predicts from the language and the
    /// state history alone (a policy that reaches for the same place in every scene).
    pub loss_views_swapped: f64,
}

impl HeldOut {
    /// `loss_views_swapped / loss`: 1 for a network blind to its views.
    pub fn view_reliance(&self) -> f64 {
        self.loss_views_swapped / self.loss.max(f64::MIN_POSITIVE)
    }
}

pub struct Trainer {
    net: EatrStereo,
    /// The pretrained backbone's adapters, trained with the network: the samples then hold
    /// the encoders' features, which the adapters map to tokens at every step.
    adapters: Option<Adapters>,
    scope: Scope,
    optimizer: AdamW,
    schedule: WarmupCosine,
    order: DataOrder,
    set: TrainingSet,
    config: TrainConfig,
    device: Device,
}

impl Trainer {
    /// A run from `initial` (every tensor the variant reads; more are ignored) on samples of
    /// tokens.
    pub fn new(
        net_config: &NetConfig,
        initial: HashMap<String, Tensor>,
        set: TrainingSet,
        config: TrainConfig,
    ) -> Result<Self, TrainError> {
        Self::build(net_config, None, initial, set, config)
    }

    /// A run that also trains the adapters of the pretrained backbone at `stride`
    /// (`backbone.adapter.{vision,text}`, read from `initial` like every other tensor), on
    /// samples of the encoders' features ([`crate::features::FrozenEncoder::PreAdapter`]).
    pub fn with_adapters(
        net_config: &NetConfig,
        stride: usize,
        initial: HashMap<String, Tensor>,
        set: TrainingSet,
        config: TrainConfig,
    ) -> Result<Self, TrainError> {
        Self::build(net_config, Some(stride), initial, set, config)
    }

    fn build(
        net_config: &NetConfig,
        adapter_stride: Option<usize>,
        initial: HashMap<String, Tensor>,
        set: TrainingSet,
        config: TrainConfig,
    ) -> Result<Self, TrainError> {
        if set.is_empty() {
            return Err(TrainError::Data("the training set has no samples".into()));
        }
        let shape = set.shape();
        // What the samples' features must be: the network's tokens, or the encoders' output
        // the adapters take.
        let (image_width, text_width) = match adapter_stride {
            None => (net_config.token_width, net_config.token_width),
            Some(stride) => (
                feature_channels(stride).ok_or_else(|| {
                    TrainError::Adapters(format!("stride {stride} is not 16 or 32"))
                })?,
                MiniLm::WIDTH,
            ),
        };
        let want = [
            (shape.token_width, image_width, "token width"),
            (shape.text_width, text_width, "text token width"),
            (shape.history, net_config.history, "history"),
            (shape.horizon, net_config.horizon, "horizon"),
            (shape.state_dim, net_config.state_dim, "state width"),
            (shape.action_dim, net_config.action_dim, "action width"),
        ];
        for (got, expected, what) in want {
            if got != expected {
                return Err(TrainError::Data(format!(
                    "the samples' {what} is {got}, the network's {expected}"
                )));
            }
        }
        let device = Device::Cpu;
        let scope = Scope::trainable(initial, &device);
        let net = EatrStereo::load(net_config, &scope)?;
        let adapters = adapter_stride
            .map(|stride| Adapters::load(&scope, stride, net_config.token_width))
            .transpose()
            .map_err(|e| TrainError::Adapters(e.to_string()))?;
        let optimizer = AdamW::new(scope.vars(), config.optimizer)?;
        let tasks: Vec<usize> = (0..set.len()).map(|i| set.task_of(i)).collect();
        let order = DataOrder::with_repeats(
            config.seed,
            &order::repeats(config.balance, &tasks),
            config.batch,
        );
        Ok(Self {
            net,
            adapters,
            optimizer,
            schedule: WarmupCosine::new(config.lr, config.steps),
            order,
            set,
            config,
            device,
            scope,
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    pub fn steps_done(&self) -> u64 {
        self.optimizer.steps_done()
    }

    pub fn samples(&self) -> usize {
        self.set.len()
    }

    /// The objective on step `step`'s batch without updating anything (the loss a step
    /// would see), batch-mean over its task groups.
    fn batch_loss(&mut self, step: u64) -> candle_core::Result<Tensor> {
        objective_on(
            &self.net,
            self.adapters.as_ref(),
            &self.set,
            &mut self.order,
            step,
            Views::Own,
            &self.device,
        )
    }

    /// The mean objective over the first `batches` batches of `set` (a held-out set,
    /// normalised as the training set), drawn from a fixed order, times and noise: the same
    /// samples and draws at every call, so calls through a run make a curve. Nothing is
    /// updated.
    pub fn held_out_loss(&self, set: &TrainingSet, batches: u64) -> Result<HeldOut, TrainError> {
        let (mine, theirs) = (self.set.shape(), set.shape());
        if (
            mine.token_width,
            mine.text_width,
            mine.history,
            mine.horizon,
            mine.state_dim,
            mine.action_dim,
        ) != (
            theirs.token_width,
            theirs.text_width,
            theirs.history,
            theirs.horizon,
            theirs.state_dim,
            theirs.action_dim,
        ) {
            return Err(TrainError::Data(format!(
                "the held-out samples are shaped {theirs:?}, the training samples {mine:?}"
            )));
        }
        if set.is_empty() {
            return Err(TrainError::Data("the held-out set has no samples".into()));
        }
        // Its own seed: the held-out draws do not follow the training run's.
        let mut order = DataOrder::new(
            self.config.seed ^ 0x005E_ED0F_4E1D_0047,
            set.len(),
            self.config.batch,
        );
        let batches = batches.max(1);
        let (mut own, mut swapped) = (0.0, 0.0);
        for step in 0..batches {
            for (views, sum) in [(Views::Own, &mut own), (Views::Swapped, &mut swapped)] {
                let loss = objective_on(
                    &self.net,
                    self.adapters.as_ref(),
                    set,
                    &mut order,
                    step,
                    views,
                    &self.device,
                )?;
                *sum += f64::from(loss.detach().to_vec1::<f32>()?[0]);
            }
        }
        Ok(HeldOut {
            loss: own / batches as f64,
            loss_views_swapped: swapped / batches as f64,
        })
    }

    /// One step: the batch's loss, its gradients, one AdamW update at the schedule's rate.
    pub fn step(&mut self) -> Result<StepLog, TrainError> {
        let step = self.steps_done();
        let loss = self.batch_loss(step)?;
        let value = f64::from(loss.to_vec1::<f32>()?[0]);
        if !value.is_finite() {
            return Err(TrainError::Data(format!(
                "the loss of step {} is {value}: a NaN or infinity in the data or the weights",
                step + 1
            )));
        }
        let grads = loss.backward()?;
        let lr = self.schedule.lr(step);
        let report = self.optimizer.step(&grads, lr)?;
        Ok(StepLog {
            step: step + 1,
            loss: value,
            lr,
            grad_norm: report.grad_norm,
            clipped: report.clipped,
            epoch: self.order.epochs_after(step + 1),
        })
    }

    /// The current value of every trained tensor, by name (copies: later steps do not
    /// change them).
    pub fn weights(&self) -> Result<BTreeMap<String, Tensor>, TrainError> {
        self.scope
            .vars()
            .into_iter()
            .map(|(name, var)| Ok((name, var.as_tensor().detach().copy()?)))
            .collect()
    }

    /// AdamW's moments, by `adamw.m.<name>` / `adamw.v.<name>`.
    pub fn optimizer_state(&self) -> Result<BTreeMap<String, Tensor>, TrainError> {
        Ok(self.optimizer.state()?)
    }

    /// Continues a run: the moments and the step count of a checkpoint (the weights came in
    /// through [`Trainer::new`]'s `initial`).
    pub fn restore_optimizer(
        &mut self,
        state: &BTreeMap<String, Tensor>,
        steps_done: u64,
    ) -> Result<(), TrainError> {
        if steps_done > self.config.steps {
            return Err(TrainError::Data(format!(
                "the checkpoint has done {steps_done} steps, more than the run's {}",
                self.config.steps
            )));
        }
        self.optimizer
            .restore(state, steps_done)
            .map_err(TrainError::Data)
    }
}

/// Whose views a sample is scored with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Views {
    Own,
    /// Each sample's views are those of the next sample of its task in the batch (its
    /// language, states and actions its own): a network that ignores its cameras scores the
    /// same as with [`Views::Own`].
    Swapped,
}

/// The objective on `order`'s batch `step` of `set`, batch-mean over its task groups; the
/// samples' features through `adapters` first when there are adapters.
fn objective_on(
    net: &EatrStereo,
    adapters: Option<&Adapters>,
    set: &TrainingSet,
    order: &mut DataOrder,
    step: u64,
    views: Views,
    device: &Device,
) -> candle_core::Result<Tensor> {
    let shape = set.shape();
    let indices = order.batch(step);
    let per_sample = shape.horizon * shape.action_dim;
    let draws = order.draws(step, per_sample);
    // Group by task, keeping each sample's position for its draws.
    let mut groups: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (position, &sample) in indices.iter().enumerate() {
        groups
            .entry(set.task_of(sample))
            .or_default()
            .push(position);
    }
    let batch = indices.len() as f64;
    let mut total: Option<Tensor> = None;
    for positions in groups.values() {
        let samples: Vec<usize> = positions.iter().map(|&p| indices[p]).collect();
        let data = set.batch(&samples, device)?;
        let t: Vec<f32> = positions.iter().map(|&p| draws.t[p]).collect();
        let noise: Vec<f32> = positions
            .iter()
            .flat_map(|&p| {
                draws.noise[p * per_sample..(p + 1) * per_sample]
                    .iter()
                    .copied()
            })
            .collect();
        let n = positions.len();
        let t = Tensor::from_vec(t, n, device)?;
        let noise = Tensor::from_vec(noise, (n, shape.horizon, shape.action_dim), device)?;
        let (m, a, l) = match adapters {
            Some(adapters) => (
                adapters.vision(&data.m)?,
                adapters.vision(&data.a)?,
                adapters.text(&data.l)?,
            ),
            None => (data.m.clone(), data.a.clone(), data.l.clone()),
        };
        let (m, a) = match views {
            Views::Own => (m, a),
            // Sample i gets sample i + 1's views (the last the first's).
            Views::Swapped => (m.roll(-1, 0)?, a.roll(-1, 0)?),
        };
        let obs = Observation {
            m: &m,
            a: &a,
            l: &l,
            s: &data.s,
        };
        let part = flow_matching_loss(net, &obs, &data.actions, &t, &noise)?.loss;
        let weighted = (part * (n as f64 / batch))?;
        total = Some(match total {
            Some(sum) => (sum + weighted)?,
            None => weighted,
        });
    }
    total.ok_or_else(|| candle_core::Error::Msg("an empty batch".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::samples::{EpisodeFeatures, SampleShape};
    use eatr_policy::net::rng::SplitMix64;
    use eatr_policy::net::{Preset, Variant};

    /// A small learnable problem: tokens and states random, each episode's actions a fixed
    /// function of its tokens (the network can fit it).
    fn set(config: &NetConfig, episodes: usize, frames: usize) -> TrainingSet {
        set_of_widths(
            config,
            episodes,
            frames,
            config.token_width,
            config.token_width,
        )
    }

    /// [`set`] with visual features `d` wide and text features `text_width` wide.
    fn set_of_widths(
        config: &NetConfig,
        episodes: usize,
        frames: usize,
        d: usize,
        text_width: usize,
    ) -> TrainingSet {
        let mut rng = SplitMix64::new(11);
        let tokens = 6;
        let eps = (0..episodes)
            .map(|_| {
                let level = rng.uniform_f32(-1.0, 1.0);
                EpisodeFeatures {
                    task: 0,
                    primary: (0..frames)
                        .map(|_| (0..tokens * d).map(|_| rng.normal_f32() + level).collect())
                        .collect(),
                    auxiliary: (0..frames)
                        .map(|_| (0..tokens * d).map(|_| rng.normal_f32()).collect())
                        .collect(),
                    states: (0..frames)
                        .map(|_| (0..config.state_dim).map(|_| rng.normal_f32()).collect())
                        .collect(),
                    actions: (0..frames)
                        .map(|t| {
                            (0..config.action_dim)
                                .map(|k| level * (1.0 + k as f32 / 10.0) + 0.05 * t as f32)
                                .collect()
                        })
                        .collect(),
                }
            })
            .collect();
        let text = Tensor::ones((1, 3, text_width), candle_core::DType::F32, &Device::Cpu).unwrap();
        TrainingSet::new(
            SampleShape {
                tokens,
                token_width: d,
                text_width,
                history: config.history,
                horizon: config.horizon,
                state_dim: config.state_dim,
                action_dim: config.action_dim,
            },
            eps,
            vec![text],
        )
        .unwrap()
    }

    fn initial(config: &NetConfig) -> HashMap<String, Tensor> {
        let seeded = Scope::seeded(1, &Device::Cpu);
        EatrStereo::load(config, &seeded).unwrap();
        seeded.created().into_iter().collect()
    }

    fn train_config(steps: u64) -> TrainConfig {
        TrainConfig {
            steps,
            batch: 4,
            lr: 1e-3,
            seed: 5,
            optimizer: AdamWConfig::default(),
            balance: Balance::Frames,
        }
    }

    /// 60 steps: the last 10 losses' mean under 0.6 x the first 10's.
    fn assert_60_steps_lower_the_loss(trainer: &mut Trainer) {
        let losses: Vec<f64> = (0..60).map(|_| trainer.step().unwrap().loss).collect();
        let first = losses[..10].iter().sum::<f64>() / 10.0;
        let last = losses[50..].iter().sum::<f64>() / 10.0;
        assert!(
            last < 0.6 * first,
            "loss {first:.4} -> {last:.4}: {losses:?}"
        );
    }

    #[test]
    fn swapping_the_views_changes_the_held_out_loss_only_where_the_views_differ() {
        let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
        let data = set(&config, 4, 6);
        let trainer =
            Trainer::new(&config, initial(&config), data.clone(), train_config(20)).unwrap();
        let held = trainer.held_out_loss(&data, 2).unwrap();
        assert!(
            (held.loss_views_swapped - held.loss).abs() > 1e-6,
            "the views of another sample leave the loss at {:.6}",
            held.loss
        );
        // Every sample with the same two views: swapping them changes nothing.
        let shape = data.shape();
        let view: Vec<f32> = (0..shape.tokens * shape.token_width)
            .map(|k| (k as f32 * 0.37).sin())
            .collect();
        let shared = TrainingSet::new(
            shape,
            (0..4)
                .map(|e| EpisodeFeatures {
                    task: 0,
                    primary: vec![view.clone(); 6],
                    auxiliary: vec![view.iter().map(|v| -v).collect(); 6],
                    states: (0..6)
                        .map(|t| vec![(e * 6 + t) as f32 * 0.1; shape.state_dim])
                        .collect(),
                    actions: (0..6)
                        .map(|t| vec![e as f32 - 0.1 * t as f32; shape.action_dim])
                        .collect(),
                })
                .collect(),
            vec![Tensor::ones(
                (1, 3, shape.text_width),
                candle_core::DType::F32,
                &Device::Cpu,
            )
            .unwrap()],
        )
        .unwrap();
        let held = trainer.held_out_loss(&shared, 2).unwrap();
        assert_eq!(held.loss, held.loss_views_swapped);
        assert!((held.view_reliance() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn training_lowers_the_loss() {
        let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
        let mut trainer = Trainer::new(
            &config,
            initial(&config),
            set(&config, 3, 8),
            train_config(60),
        )
        .unwrap();
        assert_60_steps_lower_the_loss(&mut trainer);
        assert_eq!(trainer.steps_done(), 60);
    }

    #[test]
    fn the_held_out_loss_is_the_same_at_every_call_and_falls_with_training() {
        let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
        let data = set(&config, 2, 6);
        let mut trainer =
            Trainer::new(&config, initial(&config), data.clone(), train_config(20)).unwrap();
        let before = trainer.held_out_loss(&data, 2).unwrap();
        assert_eq!(before, trainer.held_out_loss(&data, 2).unwrap());
        for _ in 0..20 {
            trainer.step().unwrap();
        }
        let after = trainer.held_out_loss(&data, 2).unwrap();
        assert!(
            after.loss < before.loss,
            "held-out loss {:.4} -> {:.4}",
            before.loss,
            after.loss
        );
        assert_eq!(trainer.steps_done(), 20, "evaluating trains nothing");
    }

    #[test]
    fn a_resumed_run_is_bit_identical_to_an_uninterrupted_one() {
        let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
        let data = set(&config, 2, 5);
        let mut straight =
            Trainer::new(&config, initial(&config), data.clone(), train_config(6)).unwrap();
        for _ in 0..6 {
            straight.step().unwrap();
        }
        let mut first =
            Trainer::new(&config, initial(&config), data.clone(), train_config(6)).unwrap();
        for _ in 0..3 {
            first.step().unwrap();
        }
        let (weights, state) = (first.weights().unwrap(), first.optimizer_state().unwrap());
        drop(first);
        let mut resumed = Trainer::new(
            &config,
            weights.into_iter().collect(),
            data,
            train_config(6),
        )
        .unwrap();
        resumed.restore_optimizer(&state, 3).unwrap();
        let mut last = None;
        for _ in 3..6 {
            last = Some(resumed.step().unwrap());
        }
        assert_eq!(last.unwrap().step, 6);
        let (a, b) = (straight.weights().unwrap(), resumed.weights().unwrap());
        assert_eq!(a.len(), b.len());
        for (name, tensor) in &a {
            let x = tensor.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let y = b[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert!(x == y, "{name} differs after resuming");
        }
    }

    /// The network's tensors and the adapters of the pretrained backbone at `stride`.
    fn initial_with_adapters(config: &NetConfig, stride: usize) -> HashMap<String, Tensor> {
        let seeded = Scope::seeded(1, &Device::Cpu);
        EatrStereo::load(config, &seeded).unwrap();
        Adapters::load(&seeded, stride, config.token_width).unwrap();
        seeded.created().into_iter().collect()
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    #[test]
    fn the_pretrained_backbones_adapters_train_with_the_network() {
        let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
        // Stride 16: 112-channel image features; MiniLM's 384-wide text features.
        let data = set_of_widths(&config, 3, 8, 112, MiniLm::WIDTH);
        let init = initial_with_adapters(&config, 16);
        let before = flat(&init["backbone.adapter.vision.weight"]);
        let mut trainer =
            Trainer::with_adapters(&config, 16, init, data, train_config(60)).unwrap();
        assert_60_steps_lower_the_loss(&mut trainer);
        let weights = trainer.weights().unwrap();
        for name in [
            "backbone.adapter.vision.weight",
            "backbone.adapter.vision.bias",
            "backbone.adapter.text.weight",
            "backbone.adapter.text.bias",
        ] {
            assert!(weights.contains_key(name), "{name} is trained and saved");
        }
        assert_ne!(
            flat(&weights["backbone.adapter.vision.weight"]),
            before,
            "the vision adapter moved"
        );
        // Tokens where the adapters want features: refused, the widths named.
        let err = Trainer::with_adapters(
            &config,
            16,
            initial_with_adapters(&config, 16),
            set(&config, 1, 3),
            train_config(2),
        )
        .err()
        .expect("refused");
        assert!(
            err.to_string().contains(&format!(
                "token width is {}, the network's 112",
                config.token_width
            )),
            "{err}"
        );
    }

    /// The adapters' gradients against central differences of the objective, at each
    /// adapter's entry of largest gradient.
    #[test]
    fn the_adapters_gradients_are_the_objectives_derivatives() {
        let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
        let data = set_of_widths(&config, 2, 5, 1280, MiniLm::WIDTH);
        let mut trainer = Trainer::with_adapters(
            &config,
            32,
            initial_with_adapters(&config, 32),
            data,
            train_config(1),
        )
        .unwrap();
        let grads = trainer.batch_loss(0).unwrap().backward().unwrap();
        for name in [
            "backbone.adapter.vision.weight",
            "backbone.adapter.text.weight",
        ] {
            let var = trainer.scope.vars()[name].clone();
            let g = flat(grads.get(var.as_tensor()).expect("a gradient"));
            let (k, &gk) = g
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .unwrap();
            let w0 = flat(var.as_tensor());
            let mut loss_at = |delta: f32| {
                let mut w = w0.clone();
                w[k] += delta;
                var.set(&Tensor::from_vec(w, var.dims(), &Device::Cpu).unwrap())
                    .unwrap();
                f64::from(flat(&trainer.batch_loss(0).unwrap())[0])
            };
            let eps = 1e-2;
            let fd = (loss_at(eps) - loss_at(-eps)) / (2.0 * f64::from(eps));
            loss_at(0.0);
            let gk = f64::from(gk);
            assert!(
                gk.abs() > 1e-4 && (fd - gk).abs() <= 0.02 * gk.abs() + 1e-5,
                "{name}[{k}]: backward {gk:.6e}, central difference {fd:.6e}"
            );
        }
    }

    #[test]
    fn samples_of_another_width_are_refused() {
        let config = NetConfig::preset(Variant::Eatr, Preset::Tiny);
        let mut other = config.clone();
        other.action_dim = 12;
        let err = Trainer::new(
            &config,
            initial(&config),
            set(&other, 1, 3),
            train_config(2),
        )
        .err()
        .expect("refused");
        assert!(
            err.to_string()
                .contains("action width is 12, the network's 33"),
            "{err}"
        );
    }
}
