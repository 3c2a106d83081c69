//! The simulator: a task scene, the robot's controllers and sensors, stepped deterministically
//! at the control rate.
//!
//! One [`Simulator::step`] is one control period (1 / `control_rate_hz`, 50 ms at the default
//! 20 Hz): the active controllers run and the physics advances `substeps` times. The
//! simulation time is `steps × period`, independent of the wall clock; running faster or
//! slower than real time is the caller's pacing (the node's `time_scale`). Given the same
//! task, seed and sequence of commands (with the same stamps), two simulators produce the same
//! trajectory bit for bit: nothing depends on the wall clock, on hash-map order or on threads.

use std::collections::BTreeMap;

use hitl_core::panda;
use hitl_core::se3::Pose;
use hitl_core::task::{GoalReport, ObjectRole, TaskDef, WorldState};
use nalgebra::{Matrix6xX, Point3};

use crate::controllers::{
    ArmLimits, CommandError, ControllerName, Controllers, OscParams, Strictness, SwitchError,
    ARM_DOF,
};
use crate::noise::{apply_error, pose_errors, NoiseLevel};
use crate::render::{look_at, CameraMount, CameraSpec, DepthNoise, PointCloud, RgbImage};
use crate::world::{MotionOutcome, PhysicsParams, SimWorld};
use crate::SimError;

/// The robot's joint names, first in `joint_states` and in this order: the 7 arm joints, then
/// both finger joints. The joints of the scene's articulated fixtures (the Coffee machine's
/// `lid_hinge`) follow them ([`JointState::fixture_joints`]).
pub const JOINT_NAMES: [&str; 9] = panda::JOINTS;

/// Simulator configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Control rate, Hz (one [`Simulator::step`] per period).
    pub control_rate_hz: f64,
    /// Physics steps per control period.
    pub substeps: u32,
    /// Physics parameters.
    pub physics: PhysicsParams,
    /// OSC parameters.
    pub osc: OscParams,
    /// Arm configuration after a reset, rad.
    pub initial_q: [f64; ARM_DOF],
    /// The front depth camera (point cloud).
    pub front_cloud_camera: CameraSpec,
    /// The front RGB camera (same place, small image).
    pub front_image_camera: CameraSpec,
    /// The wrist RGB camera.
    pub wrist_image_camera: CameraSpec,
    /// Depth noise of the point cloud.
    pub depth_noise: DepthNoise,
}

/// The default front camera: 1.0 m in front of the table centre and 0.65 m above the table
/// top, looking at the table centre (an assumption, like robosuite's `agentview`).
pub fn default_front_pose() -> Pose {
    look_at(Point3::new(1.0, 0.0, 1.45), Point3::new(0.0, 0.0, 0.82))
}

/// The default wrist camera in the hand frame: 5 cm beside the hand's centre, looking along
/// the fingers (robosuite's `eye_in_hand`, an assumption).
pub fn default_wrist_pose() -> Pose {
    Pose::translation(0.05, 0.0, 0.04)
}

impl Default for SimConfig {
    fn default() -> Self {
        let front = default_front_pose();
        Self {
            control_rate_hz: 20.0,
            substeps: 10,
            physics: PhysicsParams::default(),
            osc: OscParams::default(),
            initial_q: panda::READY,
            front_cloud_camera: CameraSpec {
                width: 640,
                height: 480,
                fov_y_rad: 45f64.to_radians(),
                max_range_m: 3.0,
                mount: CameraMount::World(front),
            },
            front_image_camera: CameraSpec {
                width: 84,
                height: 84,
                fov_y_rad: 45f64.to_radians(),
                max_range_m: 10.0,
                mount: CameraMount::World(front),
            },
            wrist_image_camera: CameraSpec {
                width: 84,
                height: 84,
                fov_y_rad: 75f64.to_radians(),
                max_range_m: 10.0,
                mount: CameraMount::Hand(default_wrist_pose()),
            },
            depth_noise: DepthNoise::default(),
        }
    }
}

impl SimConfig {
    /// The control period, s.
    pub fn control_period_s(&self) -> f64 {
        1.0 / self.control_rate_hz
    }

    /// Checks the numbers.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |what: &str, why: &str| Err(SimError::Config(format!("{what}: {why}")));
        if !(self.control_rate_hz.is_finite() && self.control_rate_hz > 0.0) {
            return bad("control_rate_hz", "must be > 0");
        }
        if self.substeps == 0 {
            return bad("substeps", "must be >= 1");
        }
        if !(self.osc.stale_timeout_s > 0.0 && self.osc.halt_time_s > 0.0) {
            return bad("osc", "timeouts must be > 0");
        }
        Ok(())
    }
}

/// The robot's joint state.
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    /// Positions in [`JOINT_NAMES`] order (rad; m for the fingers).
    pub position: [f64; 9],
    /// Velocities over the last control period (rad/s; m/s).
    pub velocity: [f64; 9],
    /// The joints of the scene's articulated objects (the Coffee machine's `lid_hinge`), by
    /// name: as a ros2_control robot with an articulated fixture would report them after its
    /// own joints. Empty for a scene without any.
    pub fixture_joints: Vec<FixtureJoint>,
}

/// A joint of an articulated object in the scene (not the robot's).
#[derive(Debug, Clone, PartialEq)]
pub struct FixtureJoint {
    /// The task's joint name, e.g. `lid_hinge`.
    pub name: String,
    /// Position, rad (measured from the link's pose about the joint axis).
    pub position_rad: f64,
    /// Velocity over the last control period, rad/s.
    pub velocity_rad_per_s: f64,
}

/// An object as the simulator reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectReport {
    /// Task name.
    pub name: String,
    /// Fixture or movable.
    pub role: ObjectRole,
    /// Pose in the robot base frame (with the episode's pose error, if any).
    pub pose_in_base: Pose,
    /// Colour (r, g, b, a).
    pub rgba: [f64; 4],
}

/// The task's status now.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskStatus {
    /// Task name.
    pub task: String,
    /// Seed of the episode.
    pub seed: u64,
    /// Control steps since the reset.
    pub step: u64,
    /// Per goal literal, and overall success.
    pub report: GoalReport,
}

impl TaskStatus {
    /// The literals that hold.
    pub fn holding(&self) -> Vec<&str> {
        self.report
            .goals
            .iter()
            .filter(|g| g.holds)
            .map(|g| g.literal.as_str())
            .collect()
    }
}

/// What happened in one control step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Smallest fraction of the arm motion made in a substep (below 1: contact stopped it).
    pub min_arm_fraction: f64,
    /// What stopped the arm in the step, if something did (moving part, obstacle).
    pub arm_blocked_by: Option<(crate::world::Owner, crate::world::Owner)>,
    /// Object grasped during the step.
    pub grasped: Option<usize>,
    /// Object released during the step.
    pub released: Option<usize>,
}

/// The simulated robot and its scene.
#[derive(Debug)]
pub struct Simulator {
    config: SimConfig,
    task: TaskDef,
    seed: u64,
    noise: NoiseLevel,
    pose_errors: Vec<Pose>,
    world: SimWorld,
    controllers: Controllers,
    step: u64,
    velocity: [f64; 9],
    /// Velocities of the fixtures' joints over the last control period, rad/s, by name.
    fixture_velocity: BTreeMap<String, f64>,
}

impl Simulator {
    /// A simulator of `task` reset with `seed` and `noise`.
    pub fn new(
        config: SimConfig,
        task: TaskDef,
        seed: u64,
        noise: NoiseLevel,
    ) -> Result<Self, SimError> {
        config.validate()?;
        let poses = task.sample_initial_poses(seed)?;
        let world = Self::build_world(&config, &task, &poses)?;
        let limits =
            ArmLimits::from_chain(&world.panda().arm, panda::ACCELERATION_LIMITS_RAD_PER_S2)
                .ok_or_else(|| SimError::Model("the arm chain does not have 7 joints".into()))?;
        let controllers = Controllers::new(
            limits,
            config.osc,
            world.finger_limit_m(),
            &config.initial_q,
        );
        Ok(Self {
            pose_errors: pose_errors(noise, seed, task.objects.len()),
            config,
            task,
            seed,
            noise,
            world,
            controllers,
            step: 0,
            velocity: [0.0; 9],
            fixture_velocity: BTreeMap::new(),
        })
    }

    /// A simulator of a task shipped with hitl_core, by name.
    pub fn builtin(
        config: SimConfig,
        task: &str,
        seed: u64,
        noise: NoiseLevel,
    ) -> Result<Self, SimError> {
        Self::new(config, load_task(task)?, seed, noise)
    }

    fn build_world(
        config: &SimConfig,
        task: &TaskDef,
        poses: &BTreeMap<String, Pose>,
    ) -> Result<SimWorld, SimError> {
        let open = 0.04;
        SimWorld::new(
            task,
            poses,
            &config.initial_q,
            open,
            config.physics,
            config.control_period_s(),
            config.substeps,
        )
    }

    /// Resets to a new episode: the scene of `task` sampled with `seed`, the arm at the
    /// initial configuration with the gripper open, the joint position controller active, and
    /// the object pose errors of `noise` drawn for the episode.
    pub fn reset(&mut self, task: TaskDef, seed: u64, noise: NoiseLevel) -> Result<(), SimError> {
        let poses = task.sample_initial_poses(seed)?;
        self.world = Self::build_world(&self.config, &task, &poses)?;
        self.controllers.reset(&self.config.initial_q);
        self.pose_errors = pose_errors(noise, seed, task.objects.len());
        self.task = task;
        self.seed = seed;
        self.noise = noise;
        self.step = 0;
        self.velocity = [0.0; 9];
        self.fixture_velocity.clear();
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The task.
    pub fn task(&self) -> &TaskDef {
        &self.task
    }

    /// The episode's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The episode's pose-noise level.
    pub fn noise_level(&self) -> NoiseLevel {
        self.noise
    }

    /// Control steps since the reset.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// Simulation time since the reset, s.
    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.config.control_period_s()
    }

    /// The physics world (read-only).
    pub fn world(&self) -> &SimWorld {
        &self.world
    }

    /// The physics world, for scripted test states (placing objects, forcing grasps).
    pub fn world_mut(&mut self) -> &mut SimWorld {
        &mut self.world
    }

    /// The controllers.
    pub fn controllers(&self) -> &Controllers {
        &self.controllers
    }

    /// `controller_manager/switch_controller`.
    pub fn switch_controllers(
        &mut self,
        activate: &[String],
        deactivate: &[String],
        strictness: Strictness,
    ) -> Result<Vec<ControllerName>, SwitchError> {
        let q = *self.world.q_arm();
        self.controllers
            .switch(activate, deactivate, strictness, &q)
    }

    /// `joint_position_controller/commands`.
    pub fn command_joint_positions(&mut self, values: &[f64]) -> Result<(), CommandError> {
        self.controllers.command_joint_positions(values)
    }

    /// `osc_controller/delta_twist_cmds`: linear (m/s) then angular (rad/s) TCP velocity in
    /// the base frame, sent at simulation time `stamp_s`.
    pub fn command_twist(&mut self, twist: &[f64], stamp_s: f64) -> Result<(), CommandError> {
        self.controllers.command_twist(twist, stamp_s)
    }

    /// `gripper_controller/commands`: one value, −1 open … +1 closed.
    pub fn command_gripper(&mut self, values: &[f64]) -> Result<(), CommandError> {
        self.controllers.command_gripper(values)
    }

    /// Advances one control period.
    pub fn step(&mut self) -> StepReport {
        let period = self.config.control_period_s();
        let dt = period / f64::from(self.config.substeps);
        let q_before = *self.world.q_arm();
        let f_before = self.world.finger_m();
        let joints_before = self.world.joint_positions();
        let mut report = StepReport {
            min_arm_fraction: 1.0,
            ..StepReport::default()
        };
        let t0 = self.time_s();
        let mut jac = Matrix6xX::<f64>::zeros(ARM_DOF);
        for k in 0..self.config.substeps {
            let now = t0 + f64::from(k) * dt;
            let q = *self.world.q_arm();
            let chain = &self.world.panda().arm;
            let target = self.controllers.arm_step(&q, now, dt, |q| {
                chain
                    .jacobian_into(q, &mut jac)
                    .expect("the arm chain takes 7 joints");
                jac.clone()
            });
            let finger_target = self.controllers.finger_target_m();
            let out: MotionOutcome = self.world.substep(&target, finger_target);
            let q_after = *self.world.q_arm();
            self.controllers.arm_moved(&q, &q_after, dt);
            report.min_arm_fraction = report.min_arm_fraction.min(out.arm_fraction);
            report.grasped = report.grasped.or(out.grasped);
            report.arm_blocked_by = report.arm_blocked_by.or(out.arm_blocked_by);
            report.released = report.released.or(out.released);
        }
        self.step += 1;
        let q = self.world.q_arm();
        for i in 0..ARM_DOF {
            self.velocity[i] = (q[i] - q_before[i]) / period;
        }
        let fv = (self.world.finger_m() - f_before) / period;
        self.velocity[7] = fv;
        self.velocity[8] = fv;
        if !joints_before.is_empty() {
            let after = self.world.joint_positions();
            self.fixture_velocity = joints_before
                .into_iter()
                .filter_map(|(n, before)| {
                    let v = (after.get(&n)? - before) / period;
                    Some((n, v))
                })
                .collect();
        }
        report
    }

    /// The joint state.
    pub fn joint_state(&self) -> JointState {
        let mut position = [0.0; 9];
        position[..ARM_DOF].copy_from_slice(self.world.q_arm());
        position[7] = self.world.finger_m();
        position[8] = self.world.finger_m();
        let fixture_joints = self
            .world
            .joint_positions()
            .into_iter()
            .map(|(name, position_rad)| FixtureJoint {
                velocity_rad_per_s: self.fixture_velocity.get(&name).copied().unwrap_or(0.0),
                name,
                position_rad,
            })
            .collect();
        JointState {
            position,
            velocity: self.velocity,
            fixture_joints,
        }
    }

    /// The TCP (`panda_hand_tcp`) pose in the robot base frame.
    pub fn ee_pose_in_base(&self) -> Pose {
        self.world.robot_base().inverse() * self.world.tcp_pose()
    }

    /// Every object (fixtures too) in the robot base frame, with the episode's pose errors
    /// when `with_noise` (what perception-free TAMP sees) or the true poses.
    pub fn objects(&self, with_noise: bool) -> Vec<ObjectReport> {
        let base_inv = self.world.robot_base().inverse();
        self.world
            .objects()
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let mut pose = self.world.object_pose(i);
                if with_noise {
                    pose = apply_error(&pose, &self.pose_errors[i]);
                }
                ObjectReport {
                    name: o.name.clone(),
                    role: o.role,
                    pose_in_base: base_inv * pose,
                    rgba: o.rgba,
                }
            })
            .collect()
    }

    /// The true state the task's checks look at (world frame).
    pub fn world_state(&self) -> WorldState {
        let mut s = WorldState::default();
        for (i, o) in self.world.objects().iter().enumerate() {
            s.poses.insert(o.name.clone(), self.world.object_pose(i));
        }
        s.poses
            .insert(hitl_core::task::TABLE.to_string(), self.task.table_pose());
        if let Some(g) = self.world.held() {
            s.grasped
                .insert(self.world.objects()[g.object].name.clone());
        }
        for (a, b) in self.world.touching_pairs() {
            s.add_contact(&a, &b);
        }
        s.joints = self.world.joint_positions();
        s
    }

    /// The task's goals evaluated on the true state.
    pub fn task_status(&self) -> Result<TaskStatus, SimError> {
        let report = self.task.evaluate(&self.world_state())?;
        Ok(TaskStatus {
            task: self.task.name.clone(),
            seed: self.seed,
            step: self.step,
            report,
        })
    }

    /// The front camera's point cloud in the robot base frame (noise seeded by the episode
    /// seed and the step, so the same step of the same episode gives the same cloud).
    pub fn render_front_cloud(&self) -> PointCloud {
        let seed = self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ self.step;
        self.config.front_cloud_camera.render_cloud(
            &self.world,
            self.world.robot_base(),
            &self.config.depth_noise,
            seed,
        )
    }

    /// What [`Self::render_front_cloud`] renders, copied out so that it can be rendered on
    /// another thread while the simulation steps on (the same cloud, noise seed included).
    pub fn front_cloud_job(&self) -> CameraJob {
        CameraJob {
            camera: self.config.front_cloud_camera,
            scene: self.world.render_scene(),
            cloud: Some((
                *self.world.robot_base(),
                self.config.depth_noise,
                self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ self.step,
            )),
        }
    }

    /// What [`Self::render_front_image`] renders, copied out (see [`Self::front_cloud_job`]).
    pub fn front_image_job(&self) -> CameraJob {
        CameraJob {
            camera: self.config.front_image_camera,
            scene: self.world.render_scene(),
            cloud: None,
        }
    }

    /// What [`Self::render_wrist_image`] renders, copied out (see [`Self::front_cloud_job`]).
    pub fn wrist_image_job(&self) -> CameraJob {
        CameraJob {
            camera: self.config.wrist_image_camera,
            scene: self.world.render_scene(),
            cloud: None,
        }
    }

    /// The front RGB image.
    pub fn render_front_image(&self) -> RgbImage {
        self.config.front_image_camera.render_rgb(&self.world)
    }

    /// The wrist RGB image.
    pub fn render_wrist_image(&self) -> RgbImage {
        self.config.wrist_image_camera.render_rgb(&self.world)
    }
}

/// A camera frame to render, with a copy of the scene as it was at one step (see
/// [`Simulator::front_cloud_job`]); `Send`, so a camera thread can render it.
#[derive(Clone)]
pub struct CameraJob {
    camera: CameraSpec,
    scene: crate::world::RenderScene,
    /// For a cloud: its frame, noise and noise seed.
    cloud: Option<(Pose, DepthNoise, u64)>,
}

impl CameraJob {
    /// Renders the point cloud (a cloud job).
    pub fn render_cloud(&self) -> PointCloud {
        let (frame, noise, seed) =
            self.cloud
                .unwrap_or((Pose::identity(), DepthNoise::default(), 0));
        self.camera.render_cloud(&self.scene, &frame, &noise, seed)
    }

    /// Renders the RGB image.
    pub fn render_rgb(&self) -> RgbImage {
        self.camera.render_rgb(&self.scene)
    }
}

/// Loads a task shipped with hitl_core by name.
pub fn load_task(name: &str) -> Result<TaskDef, SimError> {
    match hitl_core::task::builtin(name) {
        Some(t) => Ok(t?),
        None => Err(SimError::UnknownTask(name.to_string())),
    }
}
