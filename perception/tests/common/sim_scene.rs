//! The simulator's own task scenes (sim_robot's library, no DDS) as perception inputs: the
//! front depth camera's cloud in the robot base frame, the camera, and the true object poses.
//! Shared by `tests/sim_scenes.rs` and `benches/sim_eval.rs`.

use std::collections::BTreeMap;

use nalgebra::Isometry3;
use perception::Cloud;
use sim_robot::{NoiseLevel, SimConfig, Simulator};

/// Control steps run after the reset before the cloud is taken (the node publishes after a step).
pub const SETTLE_STEPS: usize = 2;

/// One rendered scene.
pub struct SimScene {
    /// The cloud (robot base frame), organised.
    pub cloud: Cloud,
    /// The robot base in the world.
    pub world_from_base: Isometry3<f64>,
    /// The front camera's optical frame in the world.
    pub world_from_camera: Isometry3<f64>,
    /// Its vertical field of view, rad.
    pub fov_y_rad: f64,
    /// True world poses of every object, by name.
    pub truth_world: BTreeMap<String, Isometry3<f64>>,
    /// Time to render the cloud, ms.
    // Read by benches/sim_eval.rs only; the tests include this file too.
    #[allow(dead_code)]
    pub render_ms: f64,
}

/// Resets a simulator to `task`/`seed`, steps it `SETTLE_STEPS` times and renders the cloud.
pub fn render(task: &str, seed: u64) -> SimScene {
    let mut sim = Simulator::builtin(SimConfig::default(), task, seed, NoiseLevel::None)
        .expect("the simulator loads the task");
    for _ in 0..SETTLE_STEPS {
        sim.step();
    }
    let t0 = std::time::Instant::now();
    let pc = sim.render_front_cloud();
    let render_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut cloud = Cloud::with_capacity(pc.points.len());
    for (p, c) in pc.points.iter().zip(&pc.colors) {
        cloud.push(*p, *c);
    }
    cloud.width = pc.width as usize;
    cloud.height = pc.height as usize;
    let camera = sim.config().front_cloud_camera;
    let mut truth_world = sim.world_state().poses;
    truth_world.remove(hitl_core::task::TABLE);
    SimScene {
        cloud,
        world_from_base: *sim.world().robot_base(),
        world_from_camera: camera.world_pose(sim.world()),
        fov_y_rad: camera.fov_y_rad,
        truth_world,
        render_ms,
    }
}

impl SimScene {
    /// The scene as [`perception::eval::evaluate_task_scene`] takes it.
    pub fn task_scene(&self) -> perception::eval::TaskScene<'_> {
        perception::eval::TaskScene {
            cloud: &self.cloud,
            world_from_cloud: self.world_from_base,
            world_from_camera: self.world_from_camera,
            fov_y_rad: self.fov_y_rad,
            truth_world: &self.truth_world,
        }
    }
}
