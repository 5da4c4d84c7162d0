//! `eatrctl dataset info`: what a LeRobot v2.1 dataset holds, after checking its meta files.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Subcommand;
use eatr_dataset::Dataset;

#[derive(Subcommand)]
pub enum DatasetCmd {
    /// Summarise a dataset: episodes, frames, fps, tasks (the meta files are checked against
    /// each other and every episode file must be there).
    ///
    /// Exit code 0: a valid dataset; 2: not a dataset, or an inconsistent one.
    Info {
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// Print `{"episodes", "frames", "fps", "tasks"}` as JSON.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: DatasetCmd) -> ExitCode {
    match cmd {
        DatasetCmd::Info { dir, json } => match Dataset::open(&dir) {
            Ok(dataset) => {
                let summary = dataset.summary();
                if json {
                    eatr_tools::say!(
                        "{}",
                        serde_json::to_string(&summary).expect("the summary serialises")
                    );
                } else {
                    eatr_tools::say!(
                        "{}: {} episodes, {} frames at {} fps ({:.1} s), tasks: {}",
                        dir.display(),
                        summary.episodes,
                        summary.frames,
                        summary.fps,
                        summary.frames as f64 / summary.fps,
                        summary.tasks.join(" | ")
                    );
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eatr_tools::esay!("eatrctl dataset: {e}");
                ExitCode::from(2)
            }
        },
    }
}
