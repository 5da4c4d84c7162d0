//! `eatrctl`: status and control of a running eatr system.

use eatr_drivers::can::candump;
mod control;
mod dataset;
mod dataset_build;
mod demo;
mod model;
mod open_loop;
mod plot;
mod printable;
mod record;
mod scene;
mod sim;
mod sim_eval;
mod sim_live;
mod sim_model;
mod sim_report;
mod status;
mod stitch;
mod task;
mod train;
mod watch;

use clap::{Parser, Subcommand};
use eatr_rt_config::Config;
use eatr_shm_schema::ControlKind;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(name = "eatrctl", version, about = "Status and control of eatr")]
struct Cli {
    /// Config of the system to talk to (default: the built-in config/humanoid-33dof.toml).
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Show every role: liveness, rates, ages, executor tick/mode, policy latency.
    ///
    /// Exit code 0: running; 1: degraded; 2: bad arguments or config; 3: no eatr process runs.
    Status {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// How long to wait for health samples, in ms.
        #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
        timeout_ms: u64,
    },
    /// A live view in the terminal: roles, executor mode, buffer depth, clamps and deadline
    /// misses, rates and latencies, and one joint's commanded vs measured position. Quit with
    /// q, Esc or Ctrl-C. Standard output must be a terminal unless --plain is given.
    ///
    /// Exit code 0: quit or --frames drawn; 1: terminal or shared-memory error; 2: bad
    /// arguments or config, unknown joint, or not a terminal without --plain.
    Watch {
        #[command(flatten)]
        args: watch::WatchArgs,
    },
    /// E-stop: damp every joint now, until `resume`.
    ///
    /// Exit code 0: done; 1: refused; 3: no executor running; 4: no answer in time.
    Estop {
        #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
        timeout_ms: u64,
    },
    /// Leave ESTOP (or a safety trip): re-anchor at the measured pose in a new epoch.
    Resume {
        #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
        timeout_ms: u64,
    },
    /// Drop the planned trajectory and hold the measured pose in a new epoch.
    Reset {
        #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
        timeout_ms: u64,
    },
    /// Set the instruction the policy follows (starts a new epoch).
    Instruct {
        /// The instruction, e.g. "put the bottle in the blue basket" (at most 256 bytes).
        text: String,
        #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
        timeout_ms: u64,
    },
    /// Record the running system's streams to MCAP (Foxglove opens it): stereo views (PNG),
    /// proprio, chunks, commands, executor modes, instructions, task state.
    ///
    /// Exit code 0: written; 1: written but samples were missed or dropped (counts printed);
    /// 2: bad arguments, config or output file; 3: no eatr process runs.
    Record(record::RecordArgs),
    /// Plot one joint's commanded vs measured position from a recording, with chunk
    /// arrivals and mode changes marked.
    ///
    /// Exit code 0: written; 2: unreadable recording, unknown joint or unwritable output.
    Plot {
        /// The recording (`eatrctl record`).
        #[arg(value_name = "F.mcap")]
        recording: PathBuf,
        /// Joint name (as in the config), or its index.
        #[arg(long, value_name = "NAME")]
        joint: String,
        #[arg(long, value_name = "F.svg")]
        out: PathBuf,
    },
    /// Render the configured synthetic scene (`camera.sim`) to two PNGs, as capture would
    /// at `--time-s` (occlusion schedule, head pose).
    ///
    /// Exit code 0: written; 2: bad arguments or config, or an unwritable file.
    Scene(scene::SceneArgs),
    /// The task sequencer: where it is, and completion signals (done, skip, restart).
    ///
    /// Exit code 0: done; 1: refused (e.g. a subtask no longer current); 3: no sequencer
    /// runs; 4: no answer in time.
    Task {
        #[command(subcommand)]
        cmd: task::TaskCmd,
    },
    /// Inject faults into the simulated robot (simulation and vcan benches only). Options apply
    /// in the order clear, drop, corrupt, dead, alive, bus-off; faults not named stay as they were.
    ///
    /// Exit code 0: applied; 1: refused (e.g. unknown joint); 3: no simulated robot runs.
    SimFault {
        #[command(flatten)]
        faults: control::FaultOptions,
        #[arg(long, default_value_t = 1000, value_name = "MS", value_parser = eatr_tools::args::timeout_ms)]
        timeout_ms: u64,
    },
    /// Decode a `candump -L` log (FILE or `-`) into one JSON object per frame.
    ///
    /// Exit code 0: read to the end (undecodable lines are `"kind": "error"` objects); 2: the
    /// file, the config or --iface is bad.
    CanDecode {
        /// Log file, or `-` for standard input.
        #[arg(default_value = "-")]
        file: PathBuf,
        /// Map log interface names to configured buses, e.g. `vcan0=can0,vcan1=can1`.
        #[arg(long, value_name = "IFACE=BUS,...")]
        iface: Option<String>,
    },
    /// The EATR-Stereo network offline: init, eval, bench, info.
    Model {
        #[command(subcommand)]
        cmd: model::ModelCmd,
    },
    /// Record expert demonstrations of the MuJoCo task in lockstep, straight into a LeRobot
    /// v2.1 dataset (both views as PNG, the state, the executor's commands, the subtasks).
    ///
    /// Exit code 0: written; 1: MuJoCo unavailable, a failed episode run or too few expert
    /// successes; 2: bad arguments, config or output directory.
    Demo(demo::DemoArgs),
    /// Train EATR-Stereo on a LeRobot v2.1 dataset (flow matching, AdamW, warm-up + cosine),
    /// with checkpoints and --resume; writes a weights file the policy runs.
    ///
    /// Exit code 0: trained; 1: a step or a write failed; 2: bad arguments, dataset or
    /// weights; 130: stopped by a signal (a checkpoint was written).
    Train(train::TrainArgs),
    /// LeRobot v2.1 datasets: `info`.
    Dataset {
        #[command(subcommand)]
        cmd: dataset::DatasetCmd,
    },
    /// The MuJoCo task world offline: `render` an episode's head views, run a lockstep
    /// `episode`, print the `mjcf` (needs a build with `--features eatr-sim/mujoco`).
    Sim {
        #[command(subcommand)]
        cmd: sim::SimCmd,
    },
    /// Run the executor's transition code on a JSON case and print the result as JSON.
    ///
    /// Exit code 0: computed (see "accepted"); 2: unreadable or malformed input.
    Stitch {
        /// The case (`-` for standard input).
        #[arg(long, value_name = "F.json")]
        input: PathBuf,
        /// Also draw the transition as SVG.
        #[arg(long, value_name = "OUT.svg")]
        plot: Option<PathBuf>,
        /// Joints to plot (indices, comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "0")]
        joints: Vec<usize>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    if let Cmd::Stitch {
        input,
        plot,
        joints,
    } = &cli.command
    {
        return run_stitch(input, plot.as_deref(), joints);
    }
    if let Cmd::Record(record::RecordArgs {
        recover: Some(input),
        ..
    }) = &cli.command
    {
        return ExitCode::from(record::recover(input));
    }
    let config = match Config::load(cli.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eatr_tools::esay!("eatrctl: {e}");
            return ExitCode::from(2);
        }
    };
    match cli.command {
        Cmd::Stitch { .. } => unreachable!("handled above"),
        Cmd::Model { cmd } => model::run(&config, cmd),
        Cmd::Sim { cmd } => sim::run(&config, cli.config.as_deref(), cmd),
        Cmd::Demo(args) => demo::run(&config, &args),
        Cmd::Dataset { cmd } => dataset::run(&config, cmd),
        Cmd::Train(args) => train::run(&config, &args),
        Cmd::Task { cmd } => ExitCode::from(task::run(&config, cmd)),
        Cmd::Record(args) => ExitCode::from(record::run(&config, &args)),
        Cmd::Scene(args) => match scene::run(&config, &args) {
            Ok(line) => {
                eatr_tools::say!("{line}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eatr_tools::esay!("eatrctl scene: {e}");
                ExitCode::from(2)
            }
        },
        Cmd::Plot {
            recording,
            joint,
            out,
        } => run_plot(&recording, &joint, &out),
        Cmd::CanDecode { file, iface } => run_can_decode(&config, &file, iface.as_deref()),
        Cmd::SimFault { faults, timeout_ms } => ExitCode::from(control::sim_fault(
            &config,
            &faults,
            Duration::from_millis(timeout_ms),
        )),
        Cmd::Estop { timeout_ms } => ExitCode::from(control::request(
            &config,
            ControlKind::Estop,
            "",
            Duration::from_millis(timeout_ms),
        )),
        Cmd::Resume { timeout_ms } => ExitCode::from(control::request(
            &config,
            ControlKind::Resume,
            "",
            Duration::from_millis(timeout_ms),
        )),
        Cmd::Reset { timeout_ms } => ExitCode::from(control::request(
            &config,
            ControlKind::Reset,
            "",
            Duration::from_millis(timeout_ms),
        )),
        Cmd::Instruct { text, timeout_ms } => {
            if text.len() > eatr_shm_schema::MAX_INSTRUCTION_BYTES {
                eatr_tools::esay!(
                    "eatrctl instruct: the instruction has {} bytes, at most {} fit",
                    text.len(),
                    eatr_shm_schema::MAX_INSTRUCTION_BYTES
                );
                return ExitCode::from(2);
            }
            ExitCode::from(control::request(
                &config,
                ControlKind::SetInstruction,
                &text,
                Duration::from_millis(timeout_ms),
            ))
        }
        Cmd::Watch { args } => ExitCode::from(watch::run(&config, &args)),
        Cmd::Status { json, timeout_ms } => {
            match status::query(&config, Duration::from_millis(timeout_ms)) {
                Ok(status) => {
                    if json {
                        eatr_tools::say!(
                            "{}",
                            serde_json::to_string_pretty(&status.json()).expect("json")
                        );
                    } else {
                        eatr_tools::say_raw!("{}", status::render_table(&status));
                        if status.exit_code() == 3 {
                            eatr_tools::esay!(
                                "eatrctl: no eatr process runs with service prefix {:?}; start one with `eatrd up --sim`",
                                config.ipc.service_prefix
                            );
                        }
                    }
                    ExitCode::from(status.exit_code())
                }
                Err(e) => {
                    eatr_tools::esay!("eatrctl status: {e}");
                    ExitCode::from(2)
                }
            }
        }
    }
}

fn run_stitch(
    input: &std::path::Path,
    plot: Option<&std::path::Path>,
    joints: &[usize],
) -> ExitCode {
    let case = match stitch::read_case(input) {
        Ok(case) => case,
        Err(e) => {
            eatr_tools::esay!("eatrctl stitch: {e}");
            return ExitCode::from(2);
        }
    };
    let outcome = match case.run() {
        Ok(outcome) => outcome,
        Err(e) => {
            eatr_tools::esay!("eatrctl stitch: {}: {e}", input.display());
            return ExitCode::from(2);
        }
    };
    eatr_tools::say!(
        "{}",
        serde_json::to_string(&outcome).expect("outcome serialises")
    );
    if let Some(out) = plot {
        if let Err(e) = stitch::plot(&case, &outcome, joints, out) {
            eatr_tools::esay!("eatrctl stitch: {e}");
            return ExitCode::from(2);
        }
    }
    ExitCode::SUCCESS
}

fn run_plot(recording: &std::path::Path, joint: &str, out: &std::path::Path) -> ExitCode {
    let result = eatr_recording::Reader::open(recording)
        .map_err(|e| e.to_string())
        .inspect(|reader| {
            if let Some(cut) = reader.truncation() {
                eatr_tools::esay!(
                    "eatrctl plot: warning: {} was {cut}; plotting what it holds \
                     (`eatrctl record --recover` makes it whole)",
                    recording.display()
                );
            }
        })
        .and_then(|reader| plot::JointTrace::from_recording(&reader, joint))
        .and_then(|trace| {
            trace.draw(out)?;
            Ok(trace)
        });
    match result {
        Ok(trace) => {
            if trace.left_out > 0 {
                eatr_tools::esay!(
                    "eatrctl plot: warning: {} values of {} left out (not finite, or beyond {} rad)",
                    trace.left_out,
                    trace.joint,
                    plot::MAX_PLOT_RAD
                );
            }
            eatr_tools::say!(
                "{}: {} commands, {} states, {} chunks, {} mode changes -> {}",
                trace.joint,
                trace.commanded.len(),
                trace.measured.len(),
                trace.chunk_arrivals.len(),
                trace.mode_changes.len(),
                out.display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eatr_tools::esay!("eatrctl plot: {e}");
            ExitCode::from(2)
        }
    }
}

fn run_can_decode(config: &Config, file: &std::path::Path, iface: Option<&str>) -> ExitCode {
    use std::io::{BufRead, Write};
    let decoder = match candump::parse_overrides(iface.unwrap_or(""))
        .and_then(|overrides| candump::Decoder::new(config, &overrides))
    {
        Ok(d) => d,
        Err(e) => {
            eatr_tools::esay!("eatrctl can-decode: {e}");
            return ExitCode::from(2);
        }
    };
    if file.is_dir() {
        eatr_tools::esay!(
            "eatrctl can-decode: {} is a directory; give a `candump -L` log file (or - for stdin)",
            file.display()
        );
        return ExitCode::from(2);
    }
    let mut reader: Box<dyn BufRead> = if file.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        match std::fs::File::open(file) {
            Ok(f) => Box::new(std::io::BufReader::new(f)),
            Err(e) => {
                eatr_tools::esay!("eatrctl can-decode: cannot read {}: {e}", file.display());
                return ExitCode::from(2);
            }
        }
    };
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let result = candump::decode_log(&decoder, &mut reader, &mut out);
    let _ = out.flush();
    match result {
        Ok(_) => {}
        // A closed pipe (`| head`) is the reader's choice, not a failure.
        Err(candump::LogError::Write(e)) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
        Err(e) => {
            eatr_tools::esay!("eatrctl can-decode: {}: {e}", file.display());
            return ExitCode::from(2);
        }
    }
    ExitCode::SUCCESS
}
