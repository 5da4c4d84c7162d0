//! Expert success over seeded episodes per condition and position set, with the lockstep speed:
//! the numbers of BENCHMARKS.md.
//!
//! `cargo run --release -p eatr-sim --features mujoco --example expert_eval -- [SEEDS] [CONDITIONS] [SETS]`
//! e.g. `-- 100 clean,occluded,head-motion id,ood`. Prints one line per episode that failed and
//! a JSON summary per (condition, set).

use eatr_rt_config::Config;
use eatr_sim::{Condition, EpisodeSpec, Lockstep, LockstepSettings, PositionSet};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = args
        .get(1)
        .map_or(20, |s| s.parse().expect("SEEDS: a number"));
    let conditions: Vec<Condition> = args
        .get(2)
        .map_or("clean".to_string(), Clone::clone)
        .split(',')
        .map(|c| c.parse().expect("a condition"))
        .collect();
    let sets: Vec<PositionSet> = args
        .get(3)
        .map_or("id".to_string(), Clone::clone)
        .split(',')
        .map(|c| c.parse().expect("id or ood"))
        .collect();
    let config = Config::load(None).expect("built-in config");
    for &condition in &conditions {
        for &positions in &sets {
            let lockstep =
                Lockstep::new(&config, LockstepSettings::from_config(&config).unwrap()).unwrap();
            let (mut ok, mut sim_s, mut wall_s, mut t_total) = (0u64, 0.0, 0.0, Vec::new());
            let mut failed = Vec::new();
            for seed in 0..seeds {
                let spec = EpisodeSpec::sample(seed, condition, positions);
                let r = lockstep.run_episode(spec).expect("episode runs");
                sim_s += r.sim_s;
                wall_s += r.wall_s;
                if r.success {
                    ok += 1;
                    t_total.push(r.t_total_s.unwrap_or(0.0));
                } else {
                    eprintln!(
                        "FAIL seed {seed} {condition} {positions}: grasp={} placed_in={:?} returned={} phase={:?} bottle_xy={:?}",
                        r.grasp, r.placed_in, r.returned, r.final_phase, spec.bottle_xy_m
                    );
                    failed.push(seed);
                }
            }
            t_total.sort_by(f64::total_cmp);
            let median = t_total.get(t_total.len() / 2).copied().unwrap_or(f64::NAN);
            println!(
                "{}",
                serde_json::json!({
                    "condition": condition.as_str(), "positions": positions.as_str(),
                    "episodes": seeds, "success": ok, "rate": ok as f64 / seeds as f64,
                    "failed_seeds": failed, "median_t_total_s": median,
                    "sim_s": sim_s, "wall_s": wall_s, "sim_s_per_wall_s": sim_s / wall_s,
                })
            );
        }
    }
}
