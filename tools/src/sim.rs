//! `eatrctl sim`: the MuJoCo task world offline — render an episode's head views, run a
//! lockstep episode, print the MJCF. The work is eatr-sim's (`eatr_sim::cli`); this is the
//! command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use eatr_rt_config::Config;
use eatr_sim::cli::{EpisodeArgs, RenderArgs};
use eatr_sim::{Condition, PositionSet, SimError};

#[derive(Subcommand)]
pub enum SimCmd {
    /// Write the two head views of an episode's scene after the robot settles at home (or at
    /// the joints given) and print one JSON object: seed, condition, bottle_px (left/right pixel
    /// of the bottle's centre, or null when none of it is visible) and bottle_visible_fraction.
    ///
    /// Exit code 0: written; 1: MuJoCo or EGL unavailable, or the MJCF broken; 2: bad arguments.
    Render(RenderOpts),
    /// Run lockstep episodes (world, policy and executor in simulated time) and print each
    /// one's outcome: success, grasp, placed_in, returned, times and the five subtasks. The
    /// policy is the scripted expert (privileged: it reads the task truth) or the network
    /// (`--policy model`: the config's weights or `--weights`; it sees the rendered head views
    /// and the joints, nothing else). With `--episodes N`, seeds `seed .. seed+N-1`, one line
    /// (or JSON object) each, then a summary line on standard error.
    ///
    /// Exit code 0: the episodes ran (whether they succeeded or not); 1: MuJoCo unavailable,
    /// the MJCF broken or the network failed; 2: bad arguments or weights that do not load.
    Episode(EpisodeOpts),
    /// The method's evaluation of a policy: `--trials N` seeded lockstep trials (scenes
    /// `seed ..`, the same for every policy), ID and/or OOD positions, side and/or colour
    /// instructions, and the method's metrics — full-task, grasp and stage success, ID/OOD
    /// stage success, semantic compliance, occlusion recovery — each with its Wilson 95%
    /// interval, written to `--out F.json` with every trial (docs/evaluation.md).
    ///
    /// Exit code 0: the trials ran (whatever they scored); 1: MuJoCo unavailable or a trial
    /// failed to run; 2: bad arguments or weights that do not load.
    Eval(crate::sim_eval::EvalOpts),
    /// The method's study from `sim eval` files (tools/study/run.sh writes them): its four
    /// tables — main comparison, ablation, position and semantic behaviour, occlusion
    /// recovery — pooled over training seeds with Wilson 95% intervals, which differences are
    /// inside the intervals, the study's scale, and plots (docs/evaluation.md).
    ///
    /// Exit code 0: written; 2: an evaluation file that cannot be read, is misnamed, or ran
    /// other trials than the rest of its condition.
    Report(crate::sim_report::ReportOpts),
    /// Print the task world's MJCF for the config (the humanoid, its stereo rig and the scene).
    Mjcf {
        /// Free the pelvis (a free joint) instead of the fixed mount.
        #[arg(long)]
        free_base: bool,
    },
}

#[derive(Args)]
pub struct RenderOpts {
    #[arg(long)]
    seed: u64,
    #[arg(
        long,
        default_value = "clean",
        value_name = "clean|occluded|head-motion"
    )]
    condition: String,
    #[arg(long, default_value = "id", value_name = "id|ood")]
    positions: String,
    /// Joint positions to settle at instead of home, e.g. head_yaw=0.4,waist_pitch=0.2.
    #[arg(long, value_name = "JOINT=RAD,...")]
    set: Option<String>,
    #[arg(long, value_name = "L.png")]
    left: PathBuf,
    #[arg(long, value_name = "R.png")]
    right: PathBuf,
    /// Settling time before the views are taken, s.
    #[arg(long, default_value_t = 1.5, value_parser = eatr_tools::args::delay_s)]
    settle_s: f64,
}

#[derive(Args)]
pub struct EpisodeOpts {
    /// The policy: `expert` (the scripted, privileged one) or `model` (the network).
    #[arg(long, default_value = "expert", value_parser = clap::builder::PossibleValuesParser::new(eatr_sim::cli::POLICIES))]
    policy: String,
    /// The network's weights for `--policy model` (default: the config's
    /// `policy.model.weights`, else its seeded network).
    #[arg(long, value_name = "W.safetensors")]
    weights: Option<PathBuf>,
    /// Where the pretrained encoders live, for weights with a pretrained backbone (default:
    /// `policy.model.encoders_dir`, `$EATR_ENCODERS_DIR`, the cache).
    #[arg(long, value_name = "DIR")]
    encoders: Option<PathBuf>,
    /// The first episode's seed.
    #[arg(long)]
    seed: u64,
    /// How many episodes, seeds `seed`, `seed+1`, ...
    #[arg(long, default_value_t = 1, value_parser = eatr_tools::args::episodes)]
    episodes: usize,
    #[command(flatten)]
    world: WorldOpts,
    /// Print the JSON object (otherwise a one-line summary).
    #[arg(long)]
    json: bool,
    /// Also write every executor tick to this file, one JSON object a line: seed, tick,
    /// t_s, subtask, instruction, q_rad (measured), q_target_rad (sent), grasp_site_m (left,
    /// right) and bottle_m. To compare with a recording of the running system.
    #[arg(long, value_name = "T.jsonl")]
    trace: Option<PathBuf>,
}

/// How a lockstep episode is set up: shared by `sim episode` and `eatrctl demo`.
#[derive(Args)]
pub struct WorldOpts {
    #[arg(
        long,
        default_value = "clean",
        value_name = "clean|occluded|head-motion"
    )]
    pub condition: String,
    #[arg(long, default_value = "id", value_name = "id|ood")]
    pub positions: String,
    /// One instruction for the whole episode (it must name a basket). Default: the task's
    /// instruction of the subtask in progress, as the sequencer gives them in the running
    /// system (`task.file`, else config/tasks/bottle-to-basket.toml).
    #[arg(long, value_name = "TEXT")]
    pub instruction: Option<String>,
    /// The `place` subtask's instruction instead of the task's (it must name a basket, e.g.
    /// "put the bottle in the left basket"); the other subtasks keep the task's.
    #[arg(long, value_name = "TEXT", conflicts_with = "instruction")]
    pub place_instruction: Option<String>,
    /// Simulated time after which an episode fails, s.
    #[arg(long, default_value_t = 120.0, value_parser = eatr_tools::args::duration_s)]
    pub timeout_s: f64,
    /// Compute time charged per policy step, in simulated ms.
    #[arg(long, default_value_t = 50.0, value_parser = eatr_tools::args::latency_ms)]
    pub latency_ms: f64,
}

impl WorldOpts {
    /// The episode arguments of `seed` with `policy`.
    pub fn episode(&self, policy: &str, seed: u64) -> Result<EpisodeArgs, SimError> {
        Ok(EpisodeArgs {
            policy: policy.to_string(),
            seed,
            condition: self.condition.parse::<Condition>()?,
            positions: self.positions.parse::<PositionSet>()?,
            instruction: self.instruction.clone(),
            place_instruction: self.place_instruction.clone(),
            timeout_s: self.timeout_s,
            latency_s: self.latency_ms / 1000.0,
        })
    }
}

/// `sim episode`: every argument checked (and the weights loaded) before the first episode.
fn episodes(config: &Config, o: &EpisodeOpts) -> ExitCode {
    eatr_policy::net::set_thread_defaults();
    let mut seeds = Vec::with_capacity(o.episodes);
    for k in 0..o.episodes as u64 {
        let Some(seed) = o.seed.checked_add(k) else {
            return fail(
                "episode",
                &SimError::BadInput {
                    what: "--seed".into(),
                    message: format!("{} + {} episodes overflows", o.seed, o.episodes),
                },
            );
        };
        let args = match o.world.episode(&o.policy, seed) {
            Ok(args) => args,
            Err(e) => return fail("episode", &e),
        };
        if let Err(e) = eatr_sim::cli::check_episode(config, &args) {
            return fail("episode", &e);
        }
        seeds.push(args);
    }
    if o.policy != "model" && (o.weights.is_some() || o.encoders.is_some()) {
        eatr_tools::esay!("eatrctl sim episode: --weights and --encoders are for --policy model");
        return ExitCode::from(2);
    }
    let mut driver = if o.policy == "model" {
        let path = match &o.weights {
            Some(path) => path.clone(),
            None => match eatr_policy::robot::weights_for_config(config) {
                Ok((path, _)) => path,
                Err(e) => {
                    eatr_tools::esay!("eatrctl sim episode: policy.model: {e}");
                    return ExitCode::from(2);
                }
            },
        };
        let encoders = crate::model::encoders_of(config, o.encoders.as_deref());
        match crate::sim_model::ModelDriver::load(config, &path, &encoders) {
            Ok(driver) => Some(driver),
            Err(e) => {
                eatr_tools::esay!("eatrctl sim episode: {e}");
                return ExitCode::from(2);
            }
        }
    } else {
        None
    };
    // One EGL context for every episode of the network.
    let runner = eatr_sim::cli::EpisodeRunner::new(config, driver.is_some());
    let runner = match &o.trace {
        Some(path) => runner.and_then(|runner| runner.trace_to(path)),
        None => runner,
    };
    let mut runner = match runner {
        Ok(runner) => runner,
        Err(e) => return fail("episode", &e),
    };
    let (mut succeeded, mut grasped) = (0usize, 0usize);
    let mut subtasks_done = [0usize; 5];
    for args in &seeds {
        let result = match &mut driver {
            Some(driver) => {
                // The sampler's noise of an episode follows from its seed alone.
                driver.reset(config.policy.model.noise_seed ^ args.seed);
                runner.run(config, args, driver)
            }
            None => runner.run_expert(config, args),
        };
        let episode = match result {
            Ok(episode) => episode,
            Err(e) => return fail("episode", &e),
        };
        succeeded += usize::from(episode.success);
        grasped += usize::from(episode.grasp);
        for (count, subtask) in subtasks_done.iter_mut().zip(&episode.subtasks) {
            *count += usize::from(subtask.done);
        }
        // The printed forms (JSON's `null` for what was not reached) come from one place.
        let json = match serde_json::to_value(&episode) {
            Ok(json) => json,
            Err(e) => return fail("episode", &SimError::State(e.to_string())),
        };
        if o.json {
            eatr_tools::say!("{json}");
        } else {
            eatr_tools::say!(
                "seed {} {} {}: success={} grasp={} placed_in={} returned={} t_total_s={} \
                 clamps={}",
                args.seed,
                args.condition,
                json["policy"].as_str().unwrap_or("?"),
                json["success"],
                json["grasp"],
                json["placed_in"],
                json["returned"],
                json["t_total_s"],
                json["executor_clamps"],
            );
        }
    }
    if seeds.len() > 1 {
        let per_subtask: Vec<String> = eatr_sim::judge::Subtask::ALL
            .iter()
            .zip(subtasks_done)
            .map(|(subtask, n)| format!("{} {n}", subtask.name()))
            .collect();
        eatr_tools::esay!(
            "eatrctl sim episode: {succeeded}/{} succeeded, {grasped} grasped; subtasks done: {}",
            seeds.len(),
            per_subtask.join(", ")
        );
    }
    ExitCode::SUCCESS
}

fn fail(what: &str, e: &SimError) -> ExitCode {
    eatr_tools::esay!("eatrctl sim {what}: {e}");
    match e {
        SimError::BadInput { .. } | SimError::Config { .. } => ExitCode::from(2),
        _ => ExitCode::from(1),
    }
}

/// Runs `eatrctl sim CMD`; `config_path` is the `--config` file (`None`: the built-in one),
/// which `sim eval --live` makes its trials' configs from.
pub fn run(config: &Config, config_path: Option<&std::path::Path>, cmd: SimCmd) -> ExitCode {
    match cmd {
        SimCmd::Render(o) => {
            let parsed = o
                .condition
                .parse::<Condition>()
                .and_then(|c| o.positions.parse::<PositionSet>().map(|p| (c, p)));
            let (condition, positions) = match parsed {
                Ok(v) => v,
                Err(e) => return fail("render", &e),
            };
            let args = RenderArgs {
                seed: o.seed,
                condition,
                positions,
                set: o.set,
                left: o.left,
                right: o.right,
                settle_s: o.settle_s,
            };
            match eatr_sim::cli::render(config, &args) {
                Ok(json) => {
                    eatr_tools::say!("{json}");
                    ExitCode::SUCCESS
                }
                Err(e) => fail("render", &e),
            }
        }
        SimCmd::Episode(o) => episodes(config, &o),
        SimCmd::Eval(o) => crate::sim_eval::run(config, config_path, &o),
        SimCmd::Report(o) => crate::sim_report::run(&o),
        SimCmd::Mjcf { free_base } => {
            let options = eatr_sim::mjcf::MjcfOptions {
                base: if free_base {
                    eatr_sim::mjcf::BaseMount::Free
                } else {
                    eatr_sim::mjcf::BaseMount::Fixed
                },
            };
            match eatr_sim::mjcf::scene_mjcf(config, options) {
                Ok(text) => {
                    eatr_tools::say_raw!("{text}");
                    ExitCode::SUCCESS
                }
                Err(e) => fail("mjcf", &e),
            }
        }
    }
}
