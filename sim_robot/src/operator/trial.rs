//! The scripted operator against a [`Simulator`] directly (no DDS): what the tests and the
//! `operator_bench` bench run.
//!
//! [`run_trial`] plays the gate's part: the OSC active, the human's twist and gripper
//! commands applied each control period, the task state watched. [`pre_contact`] builds the
//! state TAMP hands over at a human `attach` step: the object held above its target (the
//! earlier goals already achieved), a little off as a planner's pre-contact pose would be.

use hitl_core::se3::Pose;
use hitl_core::{IkParams, IkSolver};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

use super::skills::{hand_turn, yaw_of, GraspSpec, TaskSkills};
use super::{NeededAction, Observation, OperatorError, ScriptedOperator};
use crate::{SimError, Simulator, Strictness};

/// Errors of a trial.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The operator cannot do the task.
    #[error(transparent)]
    Operator(#[from] OperatorError),
    /// The controller switch to the OSC failed.
    #[error("switching to the OSC: {0}")]
    Switch(String),
    /// No such `Attached` goal in the task.
    #[error("task {task:?} has no goal Attached({object}, {target})")]
    NoSuchGoal {
        /// Task.
        task: String,
        /// Object.
        object: String,
        /// Target.
        target: String,
    },
    /// The human has no grasp or place skill for this goal.
    #[error("no skill to pick {object} and put it on {target}")]
    NoSkill {
        /// Object.
        object: String,
        /// Target.
        target: String,
    },
    /// No arm configuration reaches the pre-contact pose.
    #[error("no IK solution for the pre-contact pose of {object}")]
    Unreachable {
        /// The held object.
        object: String,
    },
}

/// Which object poses the human sees (decision 0007).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ObjectView {
    /// The true poses, as the node publishes them on `objects/operator_view`: what a person
    /// looking at the scene sees.
    #[default]
    Operator,
    /// The poses of `objects/ground_truth`, with the episode's pose errors if its noise level
    /// has any (what perception-free TAMP sees).
    GroundTruth,
}

/// What the human sees of `sim` now, in the base frame, with the true object poses
/// ([`ObjectView::Operator`], the node's `objects/operator_view`).
pub fn observe(sim: &Simulator) -> Result<Observation, SimError> {
    observe_view(sim, ObjectView::Operator)
}

/// What the human sees of `sim` now, in the base frame, with the object poses of `view`.
pub fn observe_view(sim: &Simulator, view: ObjectView) -> Result<Observation, SimError> {
    let status = sim.task_status()?;
    let js = sim.joint_state();
    Ok(Observation {
        time_s: sim.time_s(),
        ee_pose: sim.ee_pose_in_base(),
        gripper_opening_m: js.position[7] + js.position[8],
        objects: sim
            .objects(view == ObjectView::GroundTruth)
            .into_iter()
            .map(|o| (o.name, o.pose_in_base))
            .collect(),
        holding: status.holding().into_iter().map(str::to_string).collect(),
        success: status.report.success,
    })
}

/// How a trial went.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    /// Whether the trial's aim was reached: the task's success (`full_teleop`) or the attach
    /// goal (`attach`), within the step limit.
    pub success: bool,
    /// Control steps from the hand-off until the aim first held (`None`: never).
    pub effect_steps: Option<u64>,
    /// Control steps from the hand-off until the human said "done" (`None`: never).
    pub done_steps: Option<u64>,
    /// Control steps run.
    pub steps: u64,
    /// The human's counts.
    pub stats: super::OperatorStats,
}

/// Activates the OSC (what the gate does before a human segment).
pub fn use_osc(sim: &mut Simulator) -> Result<(), TrialError> {
    sim.switch_controllers(
        &["osc_controller".to_string()],
        &["joint_position_controller".to_string()],
        Strictness::BestEffort,
    )
    .map(|_| ())
    .map_err(|e| TrialError::Switch(e.to_string()))
}

/// Runs one human segment of `action` on `sim` for at most `max_steps` control steps. For
/// `attach`, the aim is `Attached(goal.0, goal.1)`; for `full_teleop`, the task's success.
/// The trial runs on until the human says done (or the limit), as a gate waiting for the
/// effect would stop it at `effect_steps`. The human sees the true object poses
/// ([`ObjectView::Operator`]).
pub fn run_trial(
    sim: &mut Simulator,
    human: &mut ScriptedOperator,
    action: NeededAction,
    goal: Option<(&str, &str)>,
    max_steps: u64,
) -> Result<TrialResult, TrialError> {
    run_trial_viewing(sim, human, action, goal, max_steps, ObjectView::Operator)
}

/// [`run_trial`] with the human seeing the object poses of `view`.
pub fn run_trial_viewing(
    sim: &mut Simulator,
    human: &mut ScriptedOperator,
    action: NeededAction,
    goal: Option<(&str, &str)>,
    max_steps: u64,
    view: ObjectView,
) -> Result<TrialResult, TrialError> {
    use_osc(sim)?;
    let start = sim.step_count();
    human.hand_off(action, sim.time_s());
    let want = goal.map(|(o, t)| format!("Attached({o}, {t})"));
    let mut effect_steps = None;
    let mut done_steps = None;
    while sim.step_count() - start < max_steps {
        let obs = observe_view(sim, view)?;
        let aim_holds = match &want {
            Some(l) => obs.holding.iter().any(|h| h == l),
            None => obs.success,
        };
        if aim_holds && effect_steps.is_none() {
            effect_steps = Some(sim.step_count() - start);
        }
        let cmd = human.step(&obs);
        if cmd.segment_done && done_steps.is_none() {
            done_steps = Some(sim.step_count() - start);
        }
        if done_steps.is_some() {
            break;
        }
        let t = sim.time_s();
        // The human's numbers are finite and in range by construction; a refusal would be a bug.
        sim.command_twist(&cmd.twist, t)
            .map_err(|e| TrialError::Switch(e.to_string()))?;
        sim.command_gripper(&[cmd.gripper])
            .map_err(|e| TrialError::Switch(e.to_string()))?;
        sim.step();
    }
    let end = observe_view(sim, view)?;
    let holds_now = match &want {
        Some(l) => end.holding.iter().any(|h| h == l),
        None => end.success,
    };
    Ok(TrialResult {
        success: holds_now && effect_steps.is_some(),
        effect_steps,
        done_steps,
        steps: sim.step_count() - start,
        stats: human.stats(),
    })
}

/// Arm joints putting the TCP at `tcp_in_base`, or `None`.
fn ik(sim: &Simulator, tcp_in_base: &Pose) -> Option<[f64; 7]> {
    let chain = &sim.world().panda().arm;
    let mut solver = IkSolver::new(chain, IkParams::default()).ok()?;
    let sol = solver.solve(tcp_in_base, sim.world().q_arm()).ok()?;
    sol.q.try_into().ok()
}

/// Puts `sim` in the state TAMP hands over for `Attached(object, target)`: every earlier
/// `Attached` goal achieved (its object set at its placed pose and settled, turned by the
/// place's `placed_yaw_rad`), `object` held in the task's grasp, over its target at the height
/// where it just clears it (for a place along another axis, such as the tool hung on Tool
/// Hang's frame: that far out along it, in its placed orientation), off by up to `offset_m`
/// (horizontally; across the approach) and `yaw_offset_rad` in yaw (drawn from `seed`), the
/// OSC active.
pub fn pre_contact(
    sim: &mut Simulator,
    object: &str,
    target: &str,
    offset_m: f64,
    yaw_offset_rad: f64,
    seed: u64,
) -> Result<(), TrialError> {
    let task = sim.task().clone();
    let skills = TaskSkills::for_task(&task)?;
    let no_goal = || TrialError::NoSuchGoal {
        task: task.name.clone(),
        object: object.to_string(),
        target: target.to_string(),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0fc0_7ac7);
    let index = |sim: &Simulator, name: &str| sim.world().object_index(name).ok_or_else(no_goal);
    let base = *sim.world().robot_base();
    // Earlier goals: placed exactly.
    for (o, t) in task.attachments() {
        if o == object && t == target {
            break;
        }
        let p = skills.place(&o, &t).ok_or_else(|| TrialError::NoSkill {
            object: o.clone(),
            target: t.clone(),
        })?;
        let (io, it) = (index(sim, &o)?, index(sim, &t)?);
        let tp = p.anchor(&sim.world().object_pose(it));
        let mut placed = tp;
        placed.rotation *=
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p.axes.placed_yaw_rad);
        placed.translation.z += p.final_dz_m + 0.0005;
        sim.world_mut().set_object_pose(io, &placed);
        for _ in 0..10 {
            sim.step();
        }
    }
    if !task
        .attachments()
        .iter()
        .any(|(o, t)| o == object && t == target)
    {
        return Err(no_goal());
    }
    let no_skill = || TrialError::NoSkill {
        object: object.to_string(),
        target: target.to_string(),
    };
    let p = *skills.place(object, target).ok_or_else(no_skill)?;
    let g = *skills.grasp(object).ok_or_else(no_skill)?;
    let (io, it) = (index(sim, object)?, index(sim, target)?);
    let target_in_base = p.anchor(&(base.inverse() * sim.world().object_pose(it)));
    let angle = rng.random_range(0.0..std::f64::consts::TAU);
    let r = offset_m * rng.random_range(0.0..=1.0f64).sqrt();
    let dyaw = rng.random_range(-yaw_offset_rad..=yaw_offset_rad);
    // Among the symmetric yaws, the one that puts the hand nearest the robot.
    let n = (std::f64::consts::TAU / p.yaw_symmetry_rad)
        .round()
        .max(1.0) as usize;
    let mut best: Option<(f64, Pose, Pose)> = None;
    if p.object_rotation_in_target().is_some() {
        // A fixed placed orientation: the object at the clear distance, off across the
        // approach, the hand in whichever of the grasp's symmetric ways the arm reaches with
        // the most room to its joint limits.
        let back = p.back(&target_in_base);
        let across = back.cross(&Vector3::z());
        let across = if across.norm() > 1e-6 {
            across.normalize()
        } else {
            Vector3::x()
        };
        let off = across * (r * angle.cos()) + Vector3::z() * (r * angle.sin());
        let obj = p.object_goal(
            &target_in_base,
            &Pose::identity(),
            &target_in_base,
            p.clear_dz_m,
            off,
            dyaw,
        );
        let q = reachable_grasp(sim, &g, &obj).ok_or_else(|| TrialError::Unreachable {
            object: object.to_string(),
        })?;
        return hand_over(sim, &q, &g, io, &(base * obj));
    }
    for k in 0..n {
        let yaw = yaw_of(&target_in_base) + k as f64 * p.yaw_symmetry_rad + dyaw;
        let mut obj = Pose::from_parts(
            target_in_base.translation,
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        );
        obj.translation.vector += Vector3::new(r * angle.cos(), r * angle.sin(), p.clear_dz_m);
        let tcp = g.tcp(&obj, &sim.ee_pose_in_base(), Vector3::zeros(), 0.0, 0);
        let cost = tcp.translation.x + 0.01 * hand_turn(&tcp).abs();
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, obj, tcp));
        }
    }
    let (_, obj, tcp) = best.ok_or_else(no_goal)?;
    let q = ik(sim, &tcp).ok_or_else(|| TrialError::Unreachable {
        object: object.to_string(),
    })?;
    hand_over(sim, &q, &g, io, &(base * obj))
}

/// The arm at `q` with the fingers closed on object `io` at `object_in_world`, held, the OSC
/// active: as TAMP's grasp leaves them.
fn hand_over(
    sim: &mut Simulator,
    q: &[f64; 7],
    g: &GraspSpec,
    io: usize,
    object_in_world: &Pose,
) -> Result<(), TrialError> {
    sim.world_mut().teleport_robot(q, g.finger_m);
    sim.world_mut().set_object_pose(io, object_in_world);
    sim.command_gripper(&[1.0])
        .map_err(|e| TrialError::Switch(e.to_string()))?;
    sim.world_mut().force_grasp(io);
    use_osc(sim)
}

/// The arm's joints for the grasp of an object at `object` (base frame, any orientation) that
/// it reaches with the most room to its joint limits, among the grasp's symmetric hand poses.
fn reachable_grasp(sim: &Simulator, g: &GraspSpec, object: &Pose) -> Option<[f64; 7]> {
    let arm = &sim.world().panda().arm;
    let (lo, hi) = (arm.lower_limits(), arm.upper_limits());
    let n = (std::f64::consts::TAU / g.yaw_symmetry_rad)
        .round()
        .max(1.0) as usize;
    (0..n)
        .filter_map(|k| {
            let tcp = object * g.object_to_tcp(k as f64 * g.yaw_symmetry_rad);
            let q = ik(sim, &tcp)?;
            let room = q
                .iter()
                .zip(lo.iter().zip(hi))
                .map(|(q, (lo, hi))| (q - lo).min(hi - q))
                .fold(f64::INFINITY, f64::min);
            Some((room, q))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, q)| q)
}
