//! One lockstep episode with the expert's phases, for a look at what happened:
//! `cargo run --release -p eatr-sim --features mujoco --example episode_trace -- SEED [CONDITION] [id|ood] [INSTRUCTION]`
use eatr_rt_config::Config;
use eatr_sim::{EpisodeSpec, Instructions, Lockstep, LockstepSettings};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let seed: u64 = a.get(1).map_or(0, |s| s.parse().expect("SEED"));
    let condition = a
        .get(2)
        .map_or("clean", String::as_str)
        .parse()
        .expect("condition");
    let positions = a
        .get(3)
        .map_or("id", String::as_str)
        .parse()
        .expect("id|ood");
    let config = Config::load(None).unwrap();
    let settings = match a.get(4) {
        Some(i) => LockstepSettings::with_instructions(&config, Instructions::One(i.clone())),
        None => LockstepSettings::from_config(&config).unwrap(),
    };
    let spec = EpisodeSpec::sample(seed, condition, positions);
    println!("{}", serde_json::to_string(&spec).unwrap());
    let r = Lockstep::new(&config, settings)
        .unwrap()
        .run_episode(spec)
        .unwrap();
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
}
