//! The PDDL problem of a request, generated from the task definition and the observed state.

use std::fmt::Write;

use hitl_core::task::{ObjectRole, TaskDef, TABLE};

use super::Observation;

/// Name of the observed configuration in the problem.
pub const Q0: &str = "q0";

/// Name of the observed pose of `object` in the problem.
pub fn pose_name(object: &str) -> String {
    format!("p0_{object}")
}

/// Name of the observed grasp of the held `object` in the problem.
pub fn grasp_name(object: &str) -> String {
    format!("g0_{object}")
}

/// Bodies that start anchored (something can be attached to them and they are never picked):
/// the table, fixtures, movable targets of attachments that are never attached themselves,
/// and whatever is already attached.
pub fn anchored(task: &TaskDef, attached: &[(String, String)]) -> Vec<String> {
    let attachments = task.attachments();
    let mut out = vec![TABLE.to_string()];
    for o in &task.objects {
        let is_target = attachments.iter().any(|(_, t)| *t == o.name);
        let is_object = attachments.iter().any(|(a, _)| *a == o.name);
        let done = attached.iter().any(|(a, _)| *a == o.name);
        if o.role == ObjectRole::Fixture || (is_target && !is_object) || done {
            out.push(o.name.clone());
        }
    }
    out
}

/// The problem text for `task` in `obs` (validated before). `held_attach_grasp`: the held
/// grasp is one of the object's attach grasps (so the human can attach from it without a
/// re-grasp).
pub fn problem_text(task: &TaskDef, obs: &Observation, held_attach_grasp: bool) -> String {
    let anchored = anchored(task, &obs.attached);
    let held = obs.held.as_ref().map(|h| h.object.as_str());
    let movables: Vec<&str> = task
        .objects
        .iter()
        .filter(|o| o.role == ObjectRole::Movable)
        .map(|o| o.name.as_str())
        .collect();
    let fixtures: Vec<&str> = task
        .objects
        .iter()
        .filter(|o| o.role == ObjectRole::Fixture)
        .map(|o| o.name.as_str())
        .chain([TABLE])
        .collect();
    let mut s = String::new();
    let _ = writeln!(s, "(define (problem {})\n  (:domain hitl-tamp)", task.name);
    let _ = write!(s, "  (:objects");
    for m in &movables {
        let _ = write!(s, " {m}");
    }
    let _ = write!(s, " - movable");
    for f in &fixtures {
        let _ = write!(s, " {f}");
    }
    let _ = write!(s, " - fixture {Q0}");
    for m in &movables {
        if Some(*m) == held {
            let _ = write!(s, " {}", grasp_name(m));
        } else {
            let _ = write!(s, " {}", pose_name(m));
        }
    }
    let _ = writeln!(s, ")");
    let _ = write!(s, "  (:init (Conf {Q0}) (AtConf {Q0}) (CanMove)");
    if held.is_none() {
        let _ = write!(s, " (Empty)");
    }
    for a in &anchored {
        let _ = write!(s, " (Anchored {a})");
    }
    for m in &movables {
        let is_anchored = anchored.iter().any(|a| a == m);
        if !is_anchored {
            let _ = write!(s, " (Graspable {m}) (Stackable {m} {TABLE})");
        }
        if Some(*m) == held {
            let g = grasp_name(m);
            let _ = write!(s, " (Grasp {m} {g}) (AtGrasp {m} {g})");
            if held_attach_grasp {
                let _ = write!(s, " (AttachGrasp {m} {g})");
            }
        } else {
            let p = pose_name(m);
            let _ = write!(s, " (Pose {m} {p}) (AtPose {m} {p})");
        }
    }
    for (o, t) in task.attachments() {
        if obs.attached.iter().any(|(a, b)| *a == o && *b == t) {
            let _ = write!(s, " (Attached {o} {t})");
        } else {
            let _ = write!(s, " (Attachable {o} {t})");
        }
    }
    let _ = writeln!(s, " (= (total-cost) 0))");
    let _ = write!(s, "  (:goal (and");
    for (o, t) in task.attachments() {
        let _ = write!(s, " (Attached {o} {t})");
    }
    let _ = writeln!(s, " (Empty)))\n  (:metric minimize (total-cost)))");
    s
}
