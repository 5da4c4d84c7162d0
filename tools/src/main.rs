//! `eatrctl`: status and control of a running eatr system.

mod status;

use clap::{Parser, Subcommand};
use eatr_rt_config::Config;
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
        #[arg(long, default_value_t = 1000, value_name = "MS")]
        timeout_ms: u64,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let config = match Config::load(cli.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("eatrctl: {e}");
            return ExitCode::from(2);
        }
    };
    match cli.command {
        Cmd::Status { json, timeout_ms } => {
            match status::query(&config, Duration::from_millis(timeout_ms)) {
                Ok(status) => {
                    if json {
                        println!(
                            "{}",
                            serde_json::to_string_pretty(&status.json).expect("json")
                        );
                    } else {
                        print!("{}", status::render_table(&status.json));
                        if status.exit_code == 3 {
                            eprintln!(
                                "eatrctl: no eatr process runs with service prefix {:?}; start one with `eatrd up --sim`",
                                config.ipc.service_prefix
                            );
                        }
                    }
                    ExitCode::from(status.exit_code)
                }
                Err(e) => {
                    eprintln!("eatrctl status: {e}");
                    ExitCode::from(2)
                }
            }
        }
    }
}
