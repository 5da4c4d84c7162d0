//! `eatrctl dataset info`: what a LeRobot v2.1 dataset holds, after checking its meta files;
//! `eatrctl dataset build`: recordings into one ([`crate::dataset_build`]).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Subcommand;
use eatr_dataset::Dataset;
use eatr_rt_config::Config;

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
    /// Turn recordings of the running system (`eatrctl record`) into a LeRobot v2.1
    /// dataset: one episode per subtask of a task run under one instruction (from
    /// `task/state`), a frame per executor tick (the newest state and views, the command
    /// sent); stretches that are no whole demonstration are left out and counted by why.
    ///
    /// Exit code 0: written; 1: no whole subtask in the recordings, or writing failed; 2: bad
    /// arguments, a recording that does not read or is of another robot or camera, or an
    /// output directory in the way.
    Build {
        /// The recordings, in order (`--from A.mcap B.mcap` or `--from A.mcap --from B.mcap`).
        #[arg(long = "from", value_name = "RUN.mcap", num_args = 1.., required = true)]
        from: Vec<PathBuf>,
        /// The dataset directory (must not exist, or be empty).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// The newest stereo pair may be this old at a tick, ms, or the stretch is left out
        /// (default: three executor ticks; raise it for a recording made on a loaded machine
        /// whose camera skipped frames).
        #[arg(long, value_name = "MS", value_parser = eatr_tools::args::age_ms)]
        max_view_age_ms: Option<f64>,
        /// The newest proprioception may be this old at a tick, ms (default: two ticks).
        #[arg(long, value_name = "MS", value_parser = eatr_tools::args::age_ms)]
        max_state_age_ms: Option<f64>,
        /// Store the views as mp4 videos (LeRobot `video` features, what GR00T's loader
        /// reads; encoded with ffmpeg) instead of PNG images in the Parquet files.
        #[arg(long)]
        video: bool,
    },
}

pub fn run(config: &Config, cmd: DatasetCmd) -> ExitCode {
    match cmd {
        DatasetCmd::Build {
            from,
            out,
            max_view_age_ms,
            max_state_age_ms,
            video,
        } => {
            let options = crate::dataset_build::BuildOptions {
                max_view_age_ms,
                max_state_age_ms,
                video,
            };
            crate::dataset_build::run(config, &from, &out, options)
        }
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
