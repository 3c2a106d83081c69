//! Helpers shared by the simulator tests: IK to a top-down TCP pose, running steps.
#![allow(dead_code)] // Each test binary uses a different subset of the helpers.

use hitl_core::se3::Pose;
use hitl_core::{IkParams, IkSolver};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use sim_robot::{SimConfig, Simulator};

/// A TCP pose pointing straight down at world position `p` with the fingers closing along
/// world `(−sin yaw, cos yaw, 0)` (the hand's y axis), as a world pose.
pub fn top_down(p: [f64; 3], yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

/// Arm joints that put the TCP at `tcp_world`, solved from the current configuration.
pub fn ik(sim: &Simulator, tcp_world: &Pose) -> [f64; 7] {
    let chain = &sim.world().panda().arm;
    let target = sim.world().robot_base().inverse() * tcp_world;
    let mut solver = IkSolver::new(chain, IkParams::default()).unwrap();
    let sol = solver.solve(&target, sim.world().q_arm()).unwrap();
    sol.q.try_into().unwrap()
}

/// A simulator of a shipped task.
pub fn sim(task: &str, seed: u64) -> Simulator {
    Simulator::builtin(
        SimConfig::default(),
        task,
        seed,
        sim_robot::NoiseLevel::None,
    )
    .unwrap()
}

/// Runs `n` control steps.
pub fn run(sim: &mut Simulator, n: usize) {
    for _ in 0..n {
        sim.step();
    }
}

/// Moves the arm to `q` with the joint position controller and waits until it is there.
pub fn move_joints(sim: &mut Simulator, q: &[f64; 7], max_steps: usize) {
    sim.command_joint_positions(q).unwrap();
    for _ in 0..max_steps {
        sim.step();
        if sim
            .world()
            .q_arm()
            .iter()
            .zip(q)
            .all(|(a, b)| (a - b).abs() < 1e-9)
        {
            return;
        }
    }
    panic!("the arm did not reach {q:?}: at {:?}", sim.world().q_arm());
}

/// Switches to the OSC.
pub fn use_osc(sim: &mut Simulator) {
    let s = |v: &str| vec![v.to_string()];
    sim.switch_controllers(
        &s("osc_controller"),
        &s("joint_position_controller"),
        sim_robot::Strictness::Strict,
    )
    .unwrap();
}

/// Streams a constant twist for `n` steps (one command per step, stamped now).
pub fn stream_twist(sim: &mut Simulator, twist: [f64; 6], n: usize) {
    for _ in 0..n {
        let t = sim.time_s();
        sim.command_twist(&twist, t).unwrap();
        sim.step();
    }
}
