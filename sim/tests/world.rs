//! The MuJoCo world: model against config, the actuator law in the physics, settling, the
//! occluded condition's visibility per seed, rendering, and lockstep episodes.
#![cfg(feature = "mujoco")]

use eatr_rt_config::Config;
use eatr_sim::mjcf::{self, MjcfOptions};
use eatr_sim::model::{self, compile, ModelMap};
use eatr_sim::{Condition, EpisodeSpec, MitCommand, PositionSet, Renderer, World};
use mujoco_rs::prelude::*;

fn config() -> Config {
    Config::load(None).unwrap()
}

#[test]
fn probe_home() {
    let config = config();
    let spec = EpisodeSpec::sample(1, Condition::Clean, PositionSet::Id);
    let mut world = World::new(&config, spec).unwrap();
    let t = std::time::Instant::now();
    world.settle_at_home(&config, 2.0);
    eprintln!("2 s physics in {:?}", t.elapsed());
    let js = world.joint_state();
    for (i, j) in config.robot.joints.iter().enumerate() {
        eprintln!("{:22} home {:6.3} q {:6.3} dq {:7.4} tau {:7.3}", j.name, j.home_rad, js.q_rad[i], js.dq_rad_s[i], js.tau_nm[i]);
    }
    let s = world.state();
    eprintln!("bottle {:?} contacts {:b} cams {:?}", s.bottle.pos_m, s.bottle_contacts, s.cameras);
    eprintln!("grasp sites {:?}", s.grasp_site_m);
    let mut r = Renderer::new(&config).unwrap();
    let n = r.view_bytes();
    let (mut a, mut b) = (vec![0u8; n], vec![0u8; n]);
    let t = std::time::Instant::now();
    let v = r.render(&s, &mut a, &mut b).unwrap();
    eprintln!("render {:?} {:?}", t.elapsed(), v);
}
