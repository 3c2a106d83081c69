//! Motion planning for the Panda arm in a `hitl_core` collision world.
//!
//! - [`space`]: configurations, bounds, the [`ValidityChecker`] trait, the `hitl_core`-backed
//!   [`ArmCollisionChecker`] and straight-line edge checks at a resolution in radians.
//! - [`nn`]: brute-force nearest neighbours over a vectorisable layout.
//! - [`rrt`]: bidirectional RRT-Connect with multiple goals, seeded, with time and iteration
//!   budgets.
//! - [`simplify`]: shortcutting (reduce, random shortcuts, greedy).
//! - [`timing`]: time parameterization within joint velocity and acceleration limits,
//!   sampled at a control rate into a [`JointTrajectory`].
//! - [`problems`]: the `mbm-panda-problems/v1` benchmark file format and its worlds.
//!
//! [`PandaMotion`] ties them together for the Panda with its fingers held at a fixed opening.

pub mod nn;
pub mod problems;
pub mod rrt;
pub mod simplify;
pub mod space;
pub mod timing;

use std::sync::Arc;
use std::time::Instant;

use hitl_core::collision::{CollisionWorld, RobotCollisionModel};
use hitl_core::panda::{Panda, PandaError};

pub use rrt::{MotionPlan, PlanError, PlanStats, RrtConnect, RrtConnectParams};
pub use simplify::{simplify_path, SimplifyParams, SimplifyStats};
pub use space::{
    ArmCollisionChecker, ArmConfig, ConfigError, EdgeCheck, JointBounds, SpaceError,
    ValidityChecker, ARM_DOF,
};
pub use timing::{time_parameterize, JointTrajectory, TimingError, TimingLimits, TrajectoryPoint};

/// Total finger opening used by the motion benchmark, metres (MotionBenchMaker's Panda has its
/// fingers fixed open; `hitl_core` models them as prismatic joints, each at half this value).
pub const BENCH_FINGER_OPENING_M: f64 = 0.065;

/// Default control rate for sampled trajectories, Hz.
pub const DEFAULT_CONTROL_RATE_HZ: f64 = 20.0;

/// Errors setting up Panda motion planning.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The embedded description failed to load.
    #[error(transparent)]
    Panda(#[from] PandaError),
    /// The planning space could not be built.
    #[error(transparent)]
    Space(#[from] SpaceError),
    /// The finger opening is outside the joint's range.
    #[error("finger opening {opening_m} m is outside 0 … {max_m} m")]
    FingerOpening {
        /// Requested total opening, metres.
        opening_m: f64,
        /// Largest total opening, metres.
        max_m: f64,
    },
}

/// The Panda set up for arm motion planning: its description, a shared collision model, the
/// planning bounds and the full robot configuration used for the fixed joints (fingers).
#[derive(Debug, Clone)]
pub struct PandaMotion {
    /// The loaded description.
    pub panda: Panda,
    /// The collision model, shared by every world built for this robot.
    pub robot: Arc<RobotCollisionModel>,
    /// Planning bounds (the URDF position limits unless replaced).
    pub bounds: JointBounds,
    /// The full configuration whose non-arm entries (the fingers) stay fixed.
    pub base_config: Vec<f64>,
}

impl PandaMotion {
    /// Loads the Panda with its fingers fixed at a total opening of `finger_opening_m`
    /// (each finger joint at half of it) and the URDF position limits as bounds.
    pub fn new(finger_opening_m: f64) -> Result<Self, SetupError> {
        let panda = Panda::load()?;
        let f = panda
            .model
            .dof_index("panda_finger_joint1")
            .and_then(|d| panda.model.dof_joint(d).limits);
        let max_m = f.map_or(0.0, |l| 2.0 * l.upper);
        if !(0.0..=max_m).contains(&finger_opening_m) {
            return Err(SetupError::FingerOpening {
                opening_m: finger_opening_m,
                max_m,
            });
        }
        let base_config = panda
            .configuration(&hitl_core::panda::READY, 0.5 * finger_opening_m)
            .map_err(|e| SpaceError::BaseConfig(e.to_string()))?;
        let bounds = JointBounds::from_chain(&panda.arm)?;
        let robot = Arc::new(panda.collision.clone());
        Ok(Self {
            panda,
            robot,
            bounds,
            base_config,
        })
    }

    /// A validity checker for `world` (built around [`Self::robot`]) with `margin_m`.
    pub fn checker<'w>(
        &self,
        world: &'w CollisionWorld,
        margin_m: f64,
    ) -> Result<ArmCollisionChecker<'w>, SpaceError> {
        ArmCollisionChecker::new(world, &self.panda.arm, self.base_config.clone(), margin_m)
    }

    /// The arm joint names, chain order.
    pub fn joint_names(&self) -> Vec<String> {
        self.panda.arm.joint_names().to_vec()
    }
}

/// A planned, simplified path with timings.
#[derive(Debug, Clone, PartialEq)]
pub struct SimplifiedPlan {
    /// The simplified path (start and goal exact).
    pub path: Vec<ArmConfig>,
    /// Which goal was reached.
    pub goal_index: usize,
    /// Search statistics.
    pub plan_stats: PlanStats,
    /// Shortcutting statistics.
    pub simplify_stats: SimplifyStats,
    /// Time spent in RRT-Connect, seconds.
    pub plan_s: f64,
    /// Time spent shortcutting, seconds.
    pub simplify_s: f64,
}

/// Plans with `planner`, then shortcuts the path with `simplify`, checking with the planner's
/// [`RrtConnect::edge_check`] (same resolution, clearance and terminals).
pub fn plan_and_simplify<C: ValidityChecker + ?Sized>(
    planner: &mut RrtConnect,
    checker: &mut C,
    start: &ArmConfig,
    goals: &[ArmConfig],
    simplify: &SimplifyParams,
) -> Result<SimplifiedPlan, PlanError> {
    let t0 = Instant::now();
    let plan = planner.plan(checker, start, goals)?;
    let t1 = Instant::now();
    let mut path = plan.path;
    let simplify_stats = simplify_path(checker, &mut path, planner.edge_check(), simplify);
    let t2 = Instant::now();
    Ok(SimplifiedPlan {
        path,
        goal_index: plan.goal_index,
        plan_stats: plan.stats,
        simplify_stats,
        plan_s: (t1 - t0).as_secs_f64(),
        simplify_s: (t2 - t1).as_secs_f64(),
    })
}
