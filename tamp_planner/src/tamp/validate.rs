//! Independent checks of a plan: symbolic replay of the preconditions, human actions where
//! the task says, continuity, and a dense collision re-check of every trajectory against the
//! scene as the plan changes it (objects carried, placed).

use std::collections::BTreeMap;

use hitl_core::se3::Pose;
use hitl_core::task::TaskDef;
use tamp_symbolic::{simulate, Arg};

use super::grasps::OPEN_FINGER_M;
use super::streams::{held_world, GraspValue, SegmentKind, Value};
use super::{Observation, Scene, TampPlanner, TaskPlan};
use crate::motion::space::{distance, path_valid};
use crate::motion::{ArmCollisionChecker, ArmConfig};

/// Resolution of the validation's collision re-check, radians.
pub const VALIDATION_RESOLUTION_RAD: f64 = 1.0 / 128.0;

/// Why a plan is not valid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValidationError {
    /// The plan does not replay symbolically.
    #[error("symbolic replay: {0}")]
    Symbolic(String),
    /// Human actions do not match the task's attach goals.
    #[error("human actions: {0}")]
    Human(String),
    /// A trajectory does not start where the arm is.
    #[error("action {index} ({action}): trajectory starts {gap_rad:.2e} rad from the arm")]
    Discontinuous {
        /// Action index.
        index: usize,
        /// Action name.
        action: String,
        /// Distance, rad.
        gap_rad: f64,
    },
    /// A trajectory collides when re-checked densely.
    #[error("action {index} ({action}): segment {segment} collides at 1/128 rad")]
    Collision {
        /// Action index.
        index: usize,
        /// Action name.
        action: String,
        /// Segment index.
        segment: usize,
    },
    /// The plan is malformed (missing values).
    #[error("action {index} ({action}): {reason}")]
    Malformed {
        /// Action index.
        index: usize,
        /// Action name.
        action: String,
        /// What.
        reason: String,
    },
}

/// What validation looked at.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ValidationReport {
    /// Trajectories re-checked.
    pub trajectories: usize,
    /// Collision checks made.
    pub checks: u64,
}

fn checker<'w>(
    planner: &TampPlanner,
    world: &'w hitl_core::CollisionWorld,
    finger_m: f64,
) -> ArmCollisionChecker<'w> {
    let base = planner
        .motion()
        .panda
        .configuration(&hitl_core::panda::READY, finger_m.clamp(0.0, OPEN_FINGER_M))
        .expect("READY is valid");
    ArmCollisionChecker::new(world, &planner.motion().panda.arm, base, 0.0)
        .expect("the Panda arm has 7 joints")
}

/// Validates a solved `plan` of `task` from `obs` (see the module docs). Actions after a
/// deferred one are checked symbolically only.
pub fn validate_plan(
    planner: &TampPlanner,
    task: &TaskDef,
    obs: &Observation,
    plan: &TaskPlan,
) -> Result<ValidationReport, ValidationError> {
    let sol = plan
        .solution
        .as_ref()
        .ok_or_else(|| ValidationError::Symbolic("no solution".into()))?;
    simulate(planner.domain(), &plan.problem, sol)
        .map_err(|e| ValidationError::Symbolic(e.to_string()))?;
    // Human actions: exactly the task's attach goals not yet attached, each an `attach`.
    let mut want: Vec<(String, String)> = task
        .attachments()
        .into_iter()
        .filter(|p| !obs.attached.contains(p))
        .collect();
    for (i, a) in sol.actions.iter().enumerate() {
        if a.name == "attach" && !a.human {
            return Err(ValidationError::Human(format!(
                "action {i} attach is not human"
            )));
        }
        if a.human {
            let o = a.args.first().map(Arg::label).unwrap_or_default();
            let t = a.args.last().map(Arg::label).unwrap_or_default();
            let k = want
                .iter()
                .position(|(x, y)| x == o && y == t)
                .ok_or_else(|| {
                    ValidationError::Human(format!(
                        "action {i} {} attaches ({o}, {t}), not a pending attach goal",
                        a.name
                    ))
                })?;
            want.remove(k);
        }
    }
    if !want.is_empty() {
        return Err(ValidationError::Human(format!(
            "no human action for {want:?}"
        )));
    }
    // Geometric replay.
    let scene: Scene = planner
        .scene(task, obs)
        .map_err(|e| ValidationError::Symbolic(format!("scene: {e}")))?;
    let mut poses: BTreeMap<String, Pose> = scene.poses.clone();
    let mut held: Option<GraspValue> = obs.held.as_ref().map(|h| GraspValue {
        id: 0,
        object: h.object.clone(),
        tcp_t_obj: h.grasp,
        finger_m: obs.finger_m,
        entry: None,
    });
    let mut q: ArmConfig = scene.q0;
    let mut report = ValidationReport::default();
    for (index, a) in sol.actions.iter().enumerate() {
        if a.deferred || a.human {
            // The human's outcome is unknown: the rest is provisional (replanned).
            break;
        }
        let malformed = |reason: &str| ValidationError::Malformed {
            index,
            action: a.name.clone(),
            reason: reason.to_string(),
        };
        match a.name.as_str() {
            "move" | "move-holding" => {
                let Some(Arg::Value {
                    value: Value::Traj(t),
                    ..
                }) = a.args.get(1)
                else {
                    return Err(malformed("no trajectory"));
                };
                let wp = t.waypoints();
                let first = wp.first().ok_or_else(|| malformed("empty trajectory"))?;
                let gap = distance(first, &q);
                if gap > 1e-6 {
                    return Err(ValidationError::Discontinuous {
                        index,
                        action: a.name.clone(),
                        gap_rad: gap,
                    });
                }
                // The scene as the plan has left it.
                let mut world = scene.world.clone();
                for (name, p) in &poses {
                    if held.as_ref().is_some_and(|h| h.object == *name) {
                        continue;
                    }
                    match world.object_id(name) {
                        Some(id) => {
                            if world.object_pose(id).ok() != Some(*p) {
                                world
                                    .set_object_pose(id, *p)
                                    .map_err(|e| malformed(&e.to_string()))?;
                            }
                        }
                        None => {
                            let def = task
                                .object(name)
                                .ok_or_else(|| malformed("unknown object"))?;
                            world
                                .add_object(
                                    name,
                                    hitl_core::collision::ObjectKind::Movable,
                                    *p,
                                    def.shapes_at(&scene.joints),
                                )
                                .map_err(|e| malformed(&e.to_string()))?;
                        }
                    }
                }
                let without = match &held {
                    Some(h) => {
                        let mut w = world.clone();
                        if let Some(id) = w.object_id(&h.object) {
                            w.remove_object(id).map_err(|e| malformed(&e.to_string()))?;
                        }
                        Some(w)
                    }
                    None => None,
                };
                let carrying = match &held {
                    Some(h) => Some(
                        held_world(task, without.as_ref().expect("held"), &scene.joints, h)
                            .ok_or_else(|| malformed("held object cannot be attached"))?,
                    ),
                    None => None,
                };
                for (k, s) in t.segments.iter().enumerate() {
                    let (w, f) = match (&s.kind, &held) {
                        (SegmentKind::Free, None) => (&world, OPEN_FINGER_M),
                        (SegmentKind::Holding, Some(h)) => {
                            (carrying.as_ref().expect("held"), h.finger_m)
                        }
                        (SegmentKind::Lift, Some(h)) => {
                            (without.as_ref().expect("held"), h.finger_m)
                        }
                        _ => return Err(malformed("segment kind does not match the hand")),
                    };
                    let mut c = checker(planner, w, f);
                    let ok = path_valid(&mut c, &s.path, VALIDATION_RESOLUTION_RAD);
                    report.checks += crate::motion::ValidityChecker::checks(&c);
                    if !ok {
                        return Err(ValidationError::Collision {
                            index,
                            action: a.name.clone(),
                            segment: k,
                        });
                    }
                }
                report.trajectories += 1;
                q = *wp.last().expect("non-empty");
            }
            "pick" | "place" => {
                let (
                    Some(Arg::Value {
                        value: Value::Grasp(g),
                        ..
                    }),
                    Some(p),
                    Some(Arg::Value {
                        value: Value::Conf(c),
                        ..
                    }),
                ) = (a.args.get(1), a.args.get(2), a.args.get(3))
                else {
                    return Err(malformed("missing grasp, pose or configuration"));
                };
                if distance(&c.q, &q) > 1e-6 {
                    return Err(ValidationError::Discontinuous {
                        index,
                        action: a.name.clone(),
                        gap_rad: distance(&c.q, &q),
                    });
                }
                let object = g.object.clone();
                if a.name == "pick" {
                    held = Some(g.as_ref().clone());
                    poses.remove(&object);
                } else {
                    let pose = match p {
                        Arg::Value {
                            value: Value::Pose(p),
                            ..
                        } => p.pose,
                        Arg::Named(n) => scene
                            .poses
                            .get(n.trim_start_matches("p0_"))
                            .copied()
                            .ok_or_else(|| malformed("unknown pose"))?,
                        _ => return Err(malformed("deferred pose")),
                    };
                    poses.insert(object, pose);
                    held = None;
                }
            }
            _ => {}
        }
    }
    Ok(report)
}
