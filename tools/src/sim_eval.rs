//! `eatrctl sim eval`: the method's evaluation of a policy in the MuJoCo task world — seeded
//! lockstep trials, the same scenes for every policy, and the method's metrics with Wilson
//! 95% intervals (`eatr_sim::eval`), written as one JSON file. Trials run on `--jobs`
//! threads, each with its own world, renderer and copy of the network; with `--live`, one
//! after another through the running system (`crate::sim_live`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use clap::Args;
use eatr_rt_config::Config;
use eatr_sim::cli::{EpisodeArgs, EpisodeRunner};
use eatr_sim::eval::{
    plan_trials, InstructionChoice, PositionChoice, Rate, Report, Summary, Trial, TrialPlan,
};
use eatr_sim::policy::LockstepPolicy;
use eatr_sim::{Condition, Instructions, SimError};

use crate::sim_live::{LivePolicy, LiveRunner};
use crate::sim_model::ModelDriver;

#[derive(Args)]
pub struct EvalOpts {
    /// The policy: `model` (the network: `--weights`, else the config's) or `expert` (the
    /// scripted, privileged one: the reference every table is read against).
    #[arg(long, default_value = "model", value_parser = clap::builder::PossibleValuesParser::new(eatr_sim::cli::POLICIES))]
    policy: String,
    /// The network's weights for `--policy model` (default: the config's
    /// `policy.model.weights`, else its seeded network).
    #[arg(long, value_name = "W.safetensors")]
    weights: Option<PathBuf>,
    /// Where the pretrained encoders live, for weights with a pretrained backbone.
    #[arg(long, value_name = "DIR")]
    encoders: Option<PathBuf>,
    /// How many trials: scenes `seed .. seed+trials-1`.
    #[arg(long, value_parser = eatr_tools::args::trials)]
    trials: usize,
    /// The first trial's scene seed; the same seeds give every policy the same scenes.
    #[arg(long)]
    seed: u64,
    #[arg(
        long,
        default_value = "clean",
        value_name = "clean|occluded|head-motion"
    )]
    condition: String,
    /// Bottle positions: the demonstrations' (`id`), unseen ones (`ood`), or the two in turn.
    #[arg(long, default_value = "id", value_name = "id|ood|both")]
    positions: String,
    /// What the `place` subtask names: the task file's instruction (`task`), the basket on a
    /// side (`side`: left and right in turn), of a colour (`colour`: red and blue in turn), or
    /// side and colour in turn (`both`).
    #[arg(long, default_value = "task", value_name = "task|side|colour|both")]
    instructions: String,
    /// Simulated time after which a trial fails, s.
    #[arg(long, default_value_t = 120.0, value_parser = eatr_tools::args::duration_s)]
    timeout_s: f64,
    /// Compute time charged per policy step, in simulated ms (lockstep; default 50). A live
    /// trial's policy takes the time it takes.
    #[arg(long, value_parser = eatr_tools::args::latency_ms)]
    latency_ms: Option<f64>,
    /// Run each trial through the real processes in real time — `eatrd up --sim` on the
    /// trial's scene, the task sequencer, `eatr-task-monitor --sim-truth` — instead of in
    /// lockstep: the same policy through capture, IPC, stitching and the safety chain. One
    /// trial at a time; each trial's config and logs go to `<--out>.live/trial-NNN/`.
    #[arg(long)]
    live: bool,
    /// Trials run at once, each on its own thread with its own world and network (the
    /// network's kernels share the machine's threads).
    #[arg(long, default_value_t = 1, value_parser = eatr_tools::args::jobs)]
    jobs: usize,
    /// The report: `{"policy", "seed", "condition", "positions", "trials": [...],
    /// "summary": {...}}` (docs/evaluation.md).
    #[arg(long, value_name = "F.json")]
    out: PathBuf,
}

type Failure = (u8, String);

fn sim_failure(e: SimError) -> Failure {
    match e {
        SimError::BadInput { .. } | SimError::Config { .. } => (2, e.to_string()),
        _ => (1, e.to_string()),
    }
}

/// Lockstep's charged policy time when `--latency-ms` is not given, ms.
const DEFAULT_LATENCY_MS: f64 = 50.0;

pub fn run(config: &Config, config_path: Option<&Path>, o: &EvalOpts) -> ExitCode {
    // Before any thread exists: each job's network gets its share of the CPUs.
    eatr_policy::net::set_thread_defaults_shared(o.jobs.min(o.trials));
    match eval(config, config_path, o) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, message)) => {
            eatr_tools::esay!("eatrctl sim eval: {message}");
            ExitCode::from(code)
        }
    }
}

/// Everything a worker needs to run trials, checked before the first one.
struct Setup<'a> {
    config: &'a Config,
    condition: Condition,
    /// The `place` instruction of the task file, for plans that keep it.
    task_place: String,
    timeout_s: f64,
    latency_s: f64,
    /// The weights and encoders of a network; `None`: the expert.
    model: Option<(PathBuf, PathBuf)>,
}

impl Setup<'_> {
    fn episode_args(&self, policy: &str, plan: &TrialPlan) -> EpisodeArgs {
        EpisodeArgs {
            policy: policy.to_string(),
            seed: plan.seed,
            condition: self.condition,
            positions: plan.positions,
            instruction: None,
            place_instruction: plan.place_instruction.clone(),
            timeout_s: self.timeout_s,
            latency_s: self.latency_s,
        }
    }

    /// One worker: trials taken from `next` until none is left or `stop` is set.
    fn work(
        &self,
        plans: &[TrialPlan],
        next: &AtomicUsize,
        stop: &AtomicBool,
        results: &mpsc::Sender<(usize, Result<Trial, Failure>)>,
    ) {
        let mut driver = match &self.model {
            Some((weights, encoders)) => match ModelDriver::load(self.config, weights, encoders) {
                Ok(driver) => Some(driver),
                Err(e) => {
                    let _ = results.send((0, Err((2, e))));
                    return;
                }
            },
            None => None,
        };
        let mut runner = match EpisodeRunner::new(self.config, driver.is_some()) {
            Ok(runner) => runner,
            Err(e) => {
                let _ = results.send((0, Err(sim_failure(e))));
                return;
            }
        };
        while !stop.load(Ordering::Relaxed) {
            let index = next.fetch_add(1, Ordering::Relaxed);
            let Some(plan) = plans.get(index) else { return };
            let policy = if driver.is_some() { "model" } else { "expert" };
            let args = self.episode_args(policy, plan);
            let episode = match &mut driver {
                Some(driver) => {
                    // The sampler's noise of a trial follows from its scene's seed alone, as
                    // in `sim episode`: a trial and `sim episode --seed` of it agree.
                    driver.reset(self.config.policy.model.noise_seed ^ plan.seed);
                    runner.run(self.config, &args, driver)
                }
                None => runner.run_expert(self.config, &args),
            };
            let instruction = plan
                .place_instruction
                .as_deref()
                .unwrap_or(&self.task_place);
            let trial = episode
                .and_then(|episode| {
                    Trial::from_episode(plan, self.condition, instruction, &episode)
                })
                .map_err(|e| {
                    let (code, message) = sim_failure(e);
                    (
                        code,
                        format!("trial {} (seed {}): {message}", index, plan.seed),
                    )
                });
            if results.send((index, trial)).is_err() {
                return;
            }
        }
    }
}

fn eval(config: &Config, config_path: Option<&Path>, o: &EvalOpts) -> Result<(), Failure> {
    let bad = |e: SimError| (2u8, e.to_string());
    let condition: Condition = o.condition.parse().map_err(bad)?;
    let positions: PositionChoice = o.positions.parse().map_err(bad)?;
    let instructions: InstructionChoice = o.instructions.parse().map_err(bad)?;
    let plans = plan_trials(o.seed, o.trials, positions, instructions).map_err(bad)?;
    if o.policy != "model" && (o.weights.is_some() || o.encoders.is_some()) {
        return Err((2, "--weights and --encoders are for --policy model".into()));
    }
    if o.live && o.jobs > 1 {
        return Err((
            2,
            "--live runs one trial at a time (each is a whole system in real time on this \
             machine's CPUs): leave out --jobs"
                .into(),
        ));
    }
    if o.live && o.latency_ms.is_some() {
        return Err((
            2,
            "--latency-ms charges a lockstep episode for the policy's time; a live trial's \
             policy takes the time it takes: leave it out"
                .into(),
        ));
    }
    let latency_ms = o.latency_ms.unwrap_or(DEFAULT_LATENCY_MS);
    eatr_sim::cli::check_output(&o.out).map_err(bad)?;
    let task_place = Instructions::of_task(config)
        .map_err(bad)?
        .in_force(eatr_sim::SUBTASKS.iter().position(|&s| s == "place"))
        .to_string();
    let model = if o.policy == "model" {
        let weights = match &o.weights {
            Some(path) => path.clone(),
            None => {
                eatr_policy::robot::weights_for_config(config)
                    .map_err(|e| (2, format!("policy.model: {e}")))?
                    .0
            }
        };
        let encoders = crate::model::encoders_of(config, o.encoders.as_deref());
        // Loaded once here so a bad file is refused before any trial (each worker loads its
        // own copy).
        let probe = ModelDriver::load(config, &weights, &encoders).map_err(|e| (2, e))?;
        Some((probe.name(), weights, encoders))
    } else {
        None
    };
    let (policy_name, model) = match model {
        Some((name, weights, encoders)) => (name, Some((weights, encoders))),
        None => ("expert".to_string(), None),
    };
    let setup = Setup {
        config,
        condition,
        task_place,
        timeout_s: o.timeout_s,
        latency_s: latency_ms / 1000.0,
        model,
    };
    // Every argument of every trial is checked before the first runs.
    for plan in &plans {
        eatr_sim::cli::check_episode(config, &setup.episode_args(&o.policy, plan))
            .map_err(sim_failure)?;
    }

    let progress = indicatif::ProgressBar::new(plans.len() as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} sim eval [{elapsed_precise}] {bar:30} {pos}/{len} trials, {msg} (ETA {eta})",
        )
        .expect("a valid template"),
    );
    let trials = if o.live {
        let policy = match &setup.model {
            Some((weights, encoders)) => LivePolicy::Model {
                weights: absolute(weights)?,
                encoders: absolute(encoders)?,
            },
            None => LivePolicy::Expert,
        };
        let runner = LiveRunner::new(
            config,
            config_path,
            policy,
            policy_name.clone(),
            condition,
            o.timeout_s,
            &o.out,
        )?;
        eatr_tools::say!(
            "sim eval --live: {} trials through `eatrd up --sim`, one at a time; configs and \
             logs in {}",
            plans.len(),
            runner.logs().display()
        );
        run_live(&setup, &runner, &plans, &progress)?
    } else {
        run_lockstep(&setup, &plans, o.jobs, &progress)?
    };
    let summary = Summary::of(&trials, condition);
    let report = Report {
        policy: policy_name,
        weights: setup.model.as_ref().map(|(w, _)| w.display().to_string()),
        seed: o.seed,
        condition: condition.to_string(),
        positions: positions.to_string(),
        instructions: instructions.to_string(),
        timeout_s: o.timeout_s,
        latency_ms: (!o.live).then_some(latency_ms),
        mode: if o.live { "live" } else { "lockstep" },
        trials,
        summary,
    };
    let text = serde_json::to_string_pretty(&report).expect("the report serialises");
    eatr_rt_config::files::write_output(&o.out, text.as_bytes())
        .map_err(|e| (1, format!("--out {}: {e}", o.out.display())))?;
    let pct = |r: &Rate| match (r.rate, r.lo, r.hi) {
        (Some(p), Some(lo), Some(hi)) => format!(
            "{:.1}% ({}/{}, 95% {:.1}-{:.1}%)",
            100.0 * p,
            r.k,
            r.n,
            100.0 * lo,
            100.0 * hi
        ),
        _ => "n/a (no trials)".into(),
    };
    let s = &report.summary;
    eatr_tools::say!(
        "{} on {} {} trials (seeds {}..{}, {} positions, {} instructions):",
        report.policy,
        s.trials,
        report.condition,
        o.seed,
        o.seed + s.trials as u64 - 1,
        report.positions,
        report.instructions
    );
    eatr_tools::say!("  full-task success    {}", pct(&s.full_task_success));
    eatr_tools::say!("  grasp success        {}", pct(&s.grasp_success));
    // Stage success counts two outcomes a trial: its rate and interval, not a count.
    if let (Some(p), Some(lo), Some(hi)) =
        (s.stage_success.rate, s.stage_success.lo, s.stage_success.hi)
    {
        eatr_tools::say!(
            "  stage success        {:.1}% (95% {:.1}-{:.1}%)",
            100.0 * p,
            100.0 * lo,
            100.0 * hi
        );
    }
    eatr_tools::say!("  semantic compliance  {}", pct(&s.semantic_compliance));
    if condition == Condition::Occluded {
        eatr_tools::say!("  recovery success     {}", pct(&s.recovery_success));
    }
    eatr_tools::say!("  report: {}", o.out.display());
    Ok(())
}

/// The trials in lockstep, on `jobs` threads.
fn run_lockstep(
    setup: &Setup<'_>,
    plans: &[TrialPlan],
    jobs: usize,
    progress: &indicatif::ProgressBar,
) -> Result<Vec<Trial>, Failure> {
    let jobs = jobs.min(plans.len());
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut trials: Vec<Option<Trial>> = vec![None; plans.len()];
    let mut first_error: Option<Failure> = None;
    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::channel();
        let mut handles = Vec::with_capacity(jobs);
        for _ in 0..jobs {
            let tx = tx.clone();
            let (next, stop) = (&next, &stop);
            handles.push(scope.spawn(move || setup.work(plans, next, stop, &tx)));
        }
        drop(tx);
        let (mut done, mut succeeded) = (0usize, 0usize);
        for (index, result) in rx {
            match result {
                Ok(trial) => {
                    done += 1;
                    succeeded += usize::from(trial.success);
                    progress.set_message(format!("{succeeded}/{done} succeeded"));
                    progress.inc(1);
                    trials[index] = Some(trial);
                }
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    first_error.get_or_insert(e);
                }
            }
        }
        for handle in handles {
            if handle.join().is_err() {
                first_error.get_or_insert((1, "a trial's thread panicked".into()));
            }
        }
    });
    if let Some(e) = first_error {
        progress.abandon();
        return Err(e);
    }
    progress.finish_and_clear();
    let trials: Vec<Trial> = trials.into_iter().flatten().collect();
    if trials.len() != plans.len() {
        return Err((1, format!("{} of {} trials ran", trials.len(), plans.len())));
    }
    Ok(trials)
}

/// The trials through the running system, one after another.
fn run_live(
    setup: &Setup<'_>,
    runner: &LiveRunner<'_>,
    plans: &[TrialPlan],
    progress: &indicatif::ProgressBar,
) -> Result<Vec<Trial>, Failure> {
    let mut trials = Vec::with_capacity(plans.len());
    let mut succeeded = 0usize;
    for (index, plan) in plans.iter().enumerate() {
        let (episode, stats) = runner
            .run(index, plan)
            .inspect_err(|_| progress.abandon())?;
        let instruction = plan
            .place_instruction
            .as_deref()
            .unwrap_or(&setup.task_place);
        let mut trial =
            Trial::from_episode(plan, setup.condition, instruction, &episode).map_err(|e| {
                progress.abandon();
                let (code, message) = sim_failure(e);
                (
                    code,
                    format!("trial {index} (seed {}): {message}", plan.seed),
                )
            })?;
        trial.live = stats;
        succeeded += usize::from(trial.success);
        progress.set_message(format!("{succeeded}/{} succeeded", index + 1));
        progress.inc(1);
        trials.push(trial);
    }
    progress.finish_and_clear();
    Ok(trials)
}

/// `path` from the root: a trial's config lives in another folder than the one it was named from.
fn absolute(path: &Path) -> Result<PathBuf, Failure> {
    std::path::absolute(path).map_err(|e| (2, format!("{}: {e}", path.display())))
}
