//! `eatrd`: run one role of eatr, or all of them (`up`), or check a config.

use clap::{Parser, Subcommand};
use eatr_daemon::roles;
use eatr_daemon::runtime::{init_logging, load_config, RoleContext, RoleError, StopFlag};
use eatr_daemon::supervisor::{self, UpOptions, UpOutcome};
use eatr_rt_config::{Config, ConfigError, BUILTIN_CONFIG_NAME};
use eatr_shm_schema::Role;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "eatrd",
    version,
    about = "eatr real-time control stack: roles and supervisor"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(clap::Args, Clone)]
struct RoleArgs {
    /// Config file (default: the built-in config/humanoid-33dof.toml).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Simulate the hardware: synthetic camera scene, shared-memory CAN transport.
    #[arg(long)]
    sim: bool,
    /// Task file for the task sequencer (overrides `task.file`); `eatrd up` then also runs
    /// the sequencer, e.g. `--task config/tasks/bottle-to-basket.toml`.
    #[arg(long, value_name = "FILE")]
    task: Option<PathBuf>,
    /// The policy to run (overrides `policy.kind`): `model` (the EATR-Stereo network),
    /// `scripted`, or `expert` (the MuJoCo world's scripted expert; with --sim only).
    #[arg(long, value_name = "KIND", value_parser = clap::value_parser!(eatr_rt_config::PolicyKind))]
    policy: Option<eatr_rt_config::PolicyKind>,
    /// The network's weights file (overrides `policy.model.weights`; its variant and preset
    /// are the file's own), e.g. `--weights models/eatr-tiny-bottle-to-basket.safetensors`.
    #[arg(long, value_name = "W.safetensors")]
    weights: Option<PathBuf>,
    /// Replay a recording (`eatrctl record`): capture plays its stereo pairs, proprio its
    /// states (no CAN, no simulated robot), at the recorded pace; the policy and executor run
    /// on them live. Offline debugging: nothing moves.
    #[arg(long, value_name = "F.mcap", conflicts_with = "sim")]
    replay: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Check a config file (default: the built-in one) as `eatrd up` would run it: its fields,
    /// and what the roles will open (task file, weights, encoders, CAN interfaces, camera
    /// device, recordings); exit 1 when anything would stop a role from starting.
    CheckConfig {
        #[arg(value_name = "FILE")]
        file: Option<PathBuf>,
        /// Check it as `eatrd up --sim` runs it (simulated camera and buses).
        #[arg(long)]
        sim: bool,
        /// Check it with this policy (as `eatrd up --policy KIND`).
        #[arg(long, value_name = "KIND", value_parser = clap::value_parser!(eatr_rt_config::PolicyKind))]
        policy: Option<eatr_rt_config::PolicyKind>,
        /// Check it with these weights (as `eatrd up --weights W`).
        #[arg(long, value_name = "W.safetensors")]
        weights: Option<PathBuf>,
    },
    /// Start every role, supervise them, stop all on SIGINT/SIGTERM or after --duration.
    Up {
        #[command(flatten)]
        args: RoleArgs,
        /// Stop after this many seconds.
        #[arg(long, value_name = "S")]
        duration: Option<f64>,
        /// Also start the simulated robot on the configured (SocketCAN) buses: a bench with
        /// vcan interfaces and no actuators. Never on a robot: it answers for the motors.
        #[arg(long)]
        sim_robot: bool,
    },
    /// Stereo capture.
    Capture(RoleArgs),
    /// Proprioception bridge.
    Proprio(RoleArgs),
    /// Policy inference.
    Policy(RoleArgs),
    /// The 10 Hz executor.
    Executor(RoleArgs),
    /// The simulated robot.
    Simrobot(RoleArgs),
    /// The task sequencer: steps through the subtasks of a task file on completion signals.
    Task(RoleArgs),
    /// The remote link (`[remote]`): the policy's inputs to a policy host over Zenoh and its
    /// chunks back (docs/remote.md).
    Remote(RoleArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Cmd::CheckConfig {
            file,
            sim,
            policy,
            weights,
        } => check_config(file, sim, policy, weights),
        Cmd::Up {
            args,
            duration,
            sim_robot,
        } => run_up(args, duration, sim_robot),
        Cmd::Capture(args) => run_role(Role::Capture, args),
        Cmd::Proprio(args) => run_role(Role::Proprio, args),
        Cmd::Policy(args) => run_role(Role::Policy, args),
        Cmd::Executor(args) => run_role(Role::Executor, args),
        Cmd::Simrobot(args) => run_role(Role::Simrobot, args),
        Cmd::Task(args) => run_role(Role::Task, args),
        Cmd::Remote(args) => {
            // Before any thread exists (the environment is the process's).
            roles::remote::zenoh_on_one_thread();
            run_role(Role::Remote, args)
        }
    }
}

/// Prints what would stop `roles` of `config` from starting; `true` when nothing would.
fn preflight_ok(origin: &str, config: &Config, roles: &[Role]) -> bool {
    let problems = eatr_daemon::preflight::check(config, roles);
    if problems.is_empty() {
        return true;
    }
    eprintln!("{origin}: {} problem(s) before start", problems.len());
    for problem in problems {
        eprintln!("  {problem}");
    }
    false
}

fn check_config(
    file: Option<PathBuf>,
    sim: bool,
    policy: Option<eatr_rt_config::PolicyKind>,
    weights: Option<PathBuf>,
) -> ExitCode {
    let origin = file
        .as_ref()
        .map_or(BUILTIN_CONFIG_NAME.to_string(), |p| p.display().to_string());
    match load_config(file.as_deref(), sim) {
        Ok(mut config) => {
            if let Some(kind) = policy {
                config.policy.kind = kind;
            }
            if let Some(path) = weights {
                config.policy.model.weights = Some(path);
            }
            if !preflight_ok(&origin, &config, &supervisor::start_order(&config, false)) {
                return ExitCode::from(1);
            }
            let mut report = format!(
                "{origin}: ok ({} joints, {}-D state, {} buses)\n",
                config.robot.dof(),
                config.robot.state_dim(),
                config.proprio.buses.len()
            );
            for load in eatr_rt_config::busload::estimate(&config) {
                report.push_str(&format!(
                    "  bus {}: {} joints{}, estimated load {:.1}%\n",
                    load.bus,
                    load.joints,
                    if load.carries_imu { " + IMU" } else { "" },
                    load.load_pct
                ));
            }
            // A reader that went away (`| head -1`) is not an error of the config.
            use std::io::Write;
            let _ = std::io::stdout().lock().write_all(report.as_bytes());
            ExitCode::SUCCESS
        }
        Err(ConfigError::Invalid { origin, problems }) => {
            eprintln!("{origin}: {} problem(s)", problems.len());
            for problem in problems {
                eprintln!("  {problem}");
            }
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("{e}");
            ExitCode::from(1)
        }
    }
}

fn load(args: &RoleArgs) -> Result<Config, ExitCode> {
    let mut config = load_config(args.config.as_deref(), args.sim).map_err(|e| {
        eprintln!("eatrd: {e}");
        ExitCode::from(2)
    })?;
    if let Some(recording) = &args.replay {
        config.use_replay(recording);
    }
    if let Some(kind) = args.policy {
        config.policy.kind = kind;
    }
    if let Some(path) = &args.weights {
        config.policy.model.weights = Some(path.clone());
    }
    if let Some(task) = &args.task {
        if let Err(e) = eatr_rt_config::task::TaskFile::load(task) {
            eprintln!("eatrd: {e}");
            return Err(ExitCode::from(2));
        }
        config.task.file = Some(task.clone());
    }
    Ok(config)
}

fn run_up(args: RoleArgs, duration: Option<f64>, sim_robot: bool) -> ExitCode {
    init_logging("up");
    let config = match load(&args) {
        Ok(c) => c,
        Err(code) => return code,
    };
    if let Some(d) = duration {
        if !(d.is_finite() && d > 0.0) {
            eprintln!("eatrd up: --duration must be a positive number of seconds, got {d}");
            return ExitCode::from(2);
        }
    }
    // Nothing is spawned when a role could not start: each is named by its field first.
    if !preflight_ok(
        "eatrd up",
        &config,
        &supervisor::start_order(&config, sim_robot),
    ) {
        return ExitCode::from(2);
    }
    let stop = match StopFlag::from_signals() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("eatrd up: {e}");
            return ExitCode::from(1);
        }
    };
    let options = UpOptions {
        config_path: args.config,
        task_path: args.task,
        policy_kind: args.policy,
        weights_path: args.weights,
        // Time for every role to start before the first recorded sample plays.
        replay_anchor_ns: args
            .replay
            .as_ref()
            .map(|_| eatr_shm_schema::ipc::monotonic_ns() + 3_000_000_000),
        replay_path: args.replay,
        sim: args.sim,
        sim_robot,
        duration_s: duration,
        ready_timeout: Duration::from_secs_f64(config.supervisor.ready_timeout_s),
        silent_timeout: Duration::from_secs_f64(config.supervisor.silent_timeout_s),
    };
    match supervisor::up(&config, &options, &stop) {
        UpOutcome::Stopped => ExitCode::SUCCESS,
        UpOutcome::RoleFailed(reason) => {
            tracing::error!("up: {reason}");
            ExitCode::from(1)
        }
        UpOutcome::AlreadyRunning(reason) => {
            tracing::error!("up: {reason}");
            ExitCode::from(3)
        }
    }
}

fn run_role(role: Role, args: RoleArgs) -> ExitCode {
    init_logging(role.as_str());
    let config = match load(&args) {
        Ok(c) => c,
        Err(code) => return code,
    };
    if !preflight_ok(&format!("eatrd {role}"), &config, &[role]) {
        return ExitCode::from(2);
    }
    let result = StopFlag::from_signals()
        .and_then(|stop| RoleContext::new(role, config, stop))
        .and_then(|ctx| match role {
            Role::Capture => roles::capture::run(ctx),
            Role::Proprio => roles::proprio::run(ctx),
            Role::Policy => roles::policy::run(ctx),
            Role::Executor => roles::executor::run(ctx),
            Role::Simrobot => roles::simrobot::run(ctx),
            Role::Task => roles::task::run(ctx),
            Role::Remote => roles::remote::run(ctx),
            Role::Supervisor => Err(RoleError::Setup("use `eatrd up`".into())),
        });
    match result {
        Ok(()) => {
            tracing::info!(role = %role, "stopped");
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!(role = %role, "{e}");
            ExitCode::from(1)
        }
    }
}
