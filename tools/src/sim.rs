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
    /// Run one lockstep episode (world, policy and executor in simulated time) and print its
    /// outcome: success, grasp, placed_in, returned, times and the five subtasks.
    ///
    /// Exit code 0: the episode ran (whether it succeeded or not); 1: MuJoCo unavailable or the
    /// MJCF broken; 2: bad arguments.
    Episode(EpisodeOpts),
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
    /// The policy: `expert` (the scripted, privileged one).
    #[arg(long, default_value = "expert")]
    policy: String,
    #[arg(long)]
    seed: u64,
    #[command(flatten)]
    world: WorldOpts,
    /// Print the JSON object (otherwise a one-line summary).
    #[arg(long)]
    json: bool,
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
    /// Default: `policy.instruction` of the config.
    #[arg(long, value_name = "TEXT")]
    pub instruction: Option<String>,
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
            timeout_s: self.timeout_s,
            latency_s: self.latency_ms / 1000.0,
        })
    }
}

fn fail(what: &str, e: &SimError) -> ExitCode {
    eatr_tools::esay!("eatrctl sim {what}: {e}");
    match e {
        SimError::BadInput { .. } | SimError::Config { .. } => ExitCode::from(2),
        _ => ExitCode::from(1),
    }
}

pub fn run(config: &Config, cmd: SimCmd) -> ExitCode {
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
        SimCmd::Episode(o) => {
            let args = match o.world.episode(&o.policy, o.seed) {
                Ok(args) => args,
                Err(e) => return fail("episode", &e),
            };
            match eatr_sim::cli::episode(config, &args) {
                Ok(json) if o.json => {
                    eatr_tools::say!("{json}");
                    ExitCode::SUCCESS
                }
                Ok(json) => {
                    eatr_tools::say!(
                        "seed {} {}: success={} grasp={} placed_in={} returned={} t_total_s={}",
                        args.seed,
                        args.condition,
                        json["success"],
                        json["grasp"],
                        json["placed_in"],
                        json["returned"],
                        json["t_total_s"]
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => fail("episode", &e),
            }
        }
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
