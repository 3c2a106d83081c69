//! Object models and the table prior from a `hitl_core` task definition
//! ([`hitl_core::task::TaskDef`], e.g. `hitl_core::task::builtin("square")`): the shapes,
//! colours and symmetries perception needs, for every object of the task, fixtures included.
//!
//! - **Shapes.** An object's root-link primitives (parts, the boxes of tubes and grids) become
//!   the model's [`Part`]s. Links on joints (the coffee machine's lid) move, so they are left
//!   out: their points are clutter to the pipeline. Spheres and capsules are not supported by
//!   the model sampler ([`TaskModelError::UnsupportedShape`]).
//! - **Frames.** The model frame is the task's object frame, so a pose the pipeline reports is
//!   the pose `objects/ground_truth` would give, except for objects that rest on a side (a
//!   region's `base_rpy` with roll or pitch): their model frame is the object frame turned by
//!   the base rotation, so that +z points up as the pipeline's upright hypotheses expect;
//!   [`TaskObject::model_from_object`] converts back.
//! - **Clipping.** A fixture standing in the table (the Square pegs go 3 cm into it) is cut at
//!   the table top: what is below cannot be seen, and the model must rest on the table at its
//!   true height. Parts whose axes are not vertical are kept whole.
//! - **Symmetry.** Computed from the parts: every rotation of the cube group (about the model
//!   origin) that maps the set of parts onto itself, each box onto a box of the same extents and
//!   each cylinder onto a cylinder of the same size; plus the continuous spin about +z when
//!   every part is a cylinder on the z axis. This gives a cube 24 rotations, the Square nut 2
//!   (its handle breaks the ring's 4-fold symmetry), the clipped square peg 4 (not 8: the
//!   clipped peg is not centred on its origin) and the round peg the spin only.
//! - **Colour.** The task's `rgba` as 0–255.

use std::collections::BTreeMap;

use hitl_core::geometry::Shape as CoreShape;
use hitl_core::task::{ObjectDef, ObjectRole, TaskDef};
use nalgebra::{Isometry3, Matrix3, UnitQuaternion, Vector3};

use crate::model::{ObjectModel, Part, Shape, Symmetry, DEFAULT_SAMPLE_SPACING_M};
use crate::pipeline::TablePrior;

/// Why a task object could not be turned into a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskModelError {
    /// The object has a primitive the model sampler has no surface for.
    #[error("task {task:?}, object {object:?}: {shape} parts are not supported (boxes and cylinders are)")]
    UnsupportedShape {
        /// Task name.
        task: String,
        /// Object name.
        object: String,
        /// The primitive (`sphere`, `capsule`).
        shape: &'static str,
    },
    /// Nothing of the object is left above the table (or it has no root-link parts).
    #[error("task {task:?}, object {object:?}: no visible geometry above the table top")]
    NoVisibleGeometry {
        /// Task name.
        task: String,
        /// Object name.
        object: String,
    },
}

/// One object of a task, as perception models it.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskObject {
    /// The task's object name (also the model id).
    pub name: String,
    /// Fixture or movable.
    pub role: ObjectRole,
    /// The model (id = `name`).
    pub model: ObjectModel,
    /// Model frame from the task's object frame: identity unless the object rests on a side.
    /// A model pose `world_from_model` is the object pose `world_from_model * model_from_object`.
    pub model_from_object: Isometry3<f64>,
    /// Whether parts were cut at the table top.
    pub clipped: bool,
    /// The model pose the task file fixes (fixtures, and movable objects with a fixed start):
    /// `world_from_object * model_from_object⁻¹` of the object's `pose`; `None` for objects
    /// placed in a region at each reset.
    pub nominal_world_from_model: Option<Isometry3<f64>>,
}

impl TaskObject {
    /// The task's object pose for a model pose.
    pub fn object_pose(&self, world_from_model: &Isometry3<f64>) -> Isometry3<f64> {
        world_from_model * self.model_from_object
    }

    /// The model pose for a task object pose.
    pub fn model_pose(&self, world_from_object: &Isometry3<f64>) -> Isometry3<f64> {
        world_from_object * self.model_from_object.inverse()
    }
}

/// A task's models, table prior and robot base.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskModels {
    /// Task name.
    pub task: String,
    /// Every object of the task, in the task file's order.
    pub objects: Vec<TaskObject>,
    /// The table, world frame.
    pub table: TablePrior,
    /// The robot base's pose in the world (clouds and messages are in the base frame).
    pub world_from_base: Isometry3<f64>,
}

impl TaskModels {
    /// The models, in the order of [`Self::objects`] (what [`crate::pipeline::Pipeline::new`] takes).
    pub fn models(&self) -> Vec<ObjectModel> {
        self.objects.iter().map(|o| o.model.clone()).collect()
    }

    /// The task file's fixed model poses, in the order of [`Self::objects`]
    /// (what [`crate::pipeline::Pipeline::with_priors`] takes).
    pub fn priors(&self) -> Vec<Option<Isometry3<f64>>> {
        self.objects
            .iter()
            .map(|o| o.nominal_world_from_model)
            .collect()
    }

    /// An object by name.
    pub fn object(&self, name: &str) -> Option<&TaskObject> {
        self.objects.iter().find(|o| o.name == name)
    }
}

/// Models for every object of `task`, surface sampled every `spacing_m` metres.
///
/// # Errors
/// [`TaskModelError`] for an object with spheres or capsules, or with nothing above the table.
pub fn task_models(task: &TaskDef, spacing_m: f64) -> Result<TaskModels, TaskModelError> {
    let objects = task
        .objects
        .iter()
        .map(|o| task_object(task, o, spacing_m))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(TaskModels {
        task: task.name.clone(),
        objects,
        table: TablePrior {
            top_z_m: task.table_top_z_m,
            center_xy_m: task.table.xy_m,
            size_xy_m: [
                2.0 * task.table.half_extents_m[0],
                2.0 * task.table.half_extents_m[1],
            ],
        },
        world_from_base: task.robot_base.pose(),
    })
}

/// [`task_models`] at the default spacing ([`DEFAULT_SAMPLE_SPACING_M`]).
///
/// # Errors
/// As [`task_models`].
pub fn default_task_models(task: &TaskDef) -> Result<TaskModels, TaskModelError> {
    task_models(task, DEFAULT_SAMPLE_SPACING_M)
}

fn rgb(rgba: [f64; 4]) -> [u8; 3] {
    [rgba[0], rgba[1], rgba[2]].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// One object: parts in the model frame, clipped at the table, symmetry, colour.
fn task_object(
    task: &TaskDef,
    o: &ObjectDef,
    spacing_m: f64,
) -> Result<TaskObject, TaskModelError> {
    // Where the object starts: its fixed pose, or its region's height and base orientation.
    let (start_z_m, base_rotation) = match (&o.pose, &o.initial) {
        (Some(p), _) => {
            let pose = p.pose();
            (pose.translation.z, pose.rotation)
        }
        (None, Some(r)) => (r.z_m, r.base_rotation()),
        (None, None) => (task.table_top_z_m, UnitQuaternion::identity()),
    };
    // Model frame: the object frame turned so that its up direction at rest is +z. Only the
    // tilt (roll, pitch) is taken out; a fixed yaw stays part of the pose.
    let up_in_object = base_rotation.inverse() * Vector3::z();
    let tilt =
        UnitQuaternion::rotation_between(&up_in_object, &Vector3::z()).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
    let model_from_object = Isometry3::from_parts(Default::default(), tilt);
    let upright_fixture = (base_rotation * Vector3::z()).z > 1.0 - 1e-9;

    let mut parts = Vec::new();
    for (pose, shape) in o.shapes() {
        let shape = match shape {
            CoreShape::Cuboid { half_extents_m } => Shape::Box {
                half_extents_m: half_extents_m.into(),
            },
            CoreShape::Cylinder {
                radius_m,
                half_length_m,
            } => Shape::Cylinder {
                radius_m,
                half_height_m: half_length_m,
            },
            CoreShape::Sphere { .. } | CoreShape::Capsule { .. } => {
                return Err(TaskModelError::UnsupportedShape {
                    task: task.name.clone(),
                    object: o.name.clone(),
                    shape: if matches!(shape, CoreShape::Sphere { .. }) {
                        "sphere"
                    } else {
                        "capsule"
                    },
                })
            }
        };
        parts.push(Part {
            shape,
            pose: model_from_object * pose,
        });
    }
    // Cut at the table top (model frame z = table top − start height for an upright object).
    let mut clipped = false;
    if upright_fixture {
        let cut_z = task.table_top_z_m - start_z_m;
        let mut kept = Vec::new();
        for part in parts {
            match clip_above(&part, cut_z) {
                Clip::Whole => kept.push(part),
                Clip::Cut(p) => {
                    clipped = true;
                    kept.push(p);
                }
                Clip::Gone => clipped = true,
            }
        }
        parts = kept;
    }
    if parts.is_empty() {
        return Err(TaskModelError::NoVisibleGeometry {
            task: task.name.clone(),
            object: o.name.clone(),
        });
    }
    let symmetry = symmetry_of_parts(&parts);
    let kind = match parts.as_slice() {
        [Part {
            shape: Shape::Box { .. },
            ..
        }] => "box",
        [Part {
            shape: Shape::Cylinder { .. },
            ..
        }] => "cylinder",
        _ => "compound",
    };
    let mut model = ObjectModel::from_parts(&o.name, kind, parts, rgb(o.rgba), symmetry, spacing_m);
    add_point_symmetries(&mut model, spacing_m);
    let (lo, hi) = model.bounds();
    model.dimensions = BTreeMap::from([
        ("bounds_min_m".to_string(), lo.to_vec()),
        ("bounds_max_m".to_string(), hi.to_vec()),
    ]);
    let nominal_world_from_model = o
        .pose
        .as_ref()
        .map(|p| p.pose() * model_from_object.inverse());
    Ok(TaskObject {
        name: o.name.clone(),
        role: o.role,
        model,
        model_from_object,
        clipped,
        nominal_world_from_model,
    })
}

enum Clip {
    Whole,
    Cut(Part),
    Gone,
}

/// The part of `part` above the plane z = `cut_z` (model frame), for parts whose axis is
/// vertical; other parts are kept whole.
fn clip_above(part: &Part, cut_z: f64) -> Clip {
    let axis = part.pose.rotation * Vector3::z();
    let vertical = axis.z.abs() > 1.0 - 1e-9;
    let half = match part.shape {
        Shape::Box { half_extents_m: h } => {
            // The box's vertical extent: the local axis that maps to world z.
            let r = part.pose.rotation.to_rotation_matrix();
            let k = (0..3)
                .max_by(|&a, &b| r[(2, a)].abs().total_cmp(&r[(2, b)].abs()))
                .unwrap_or(2);
            if r[(2, k)].abs() < 1.0 - 1e-9 {
                return Clip::Whole;
            }
            h[k]
        }
        Shape::Cylinder { half_height_m, .. } => {
            if !vertical {
                return Clip::Whole;
            }
            half_height_m
        }
    };
    let c = part.pose.translation.z;
    let (lo, hi) = (c - half, c + half);
    if lo >= cut_z - 1e-9 {
        return Clip::Whole;
    }
    if hi <= cut_z + 1e-6 {
        return Clip::Gone;
    }
    let new_half = 0.5 * (hi - cut_z);
    let new_c = 0.5 * (hi + cut_z);
    let shape = match part.shape {
        Shape::Box { half_extents_m: h } => {
            let r = part.pose.rotation.to_rotation_matrix();
            let mut h = h;
            for (k, v) in h.iter_mut().enumerate() {
                if r[(2, k)].abs() > 1.0 - 1e-9 {
                    *v = new_half;
                }
            }
            Shape::Box { half_extents_m: h }
        }
        Shape::Cylinder { radius_m, .. } => Shape::Cylinder {
            radius_m,
            half_height_m: new_half,
        },
    };
    let mut pose = part.pose;
    pose.translation.z = new_c;
    Clip::Cut(Part { shape, pose })
}

/// Tolerance of the symmetry test on positions (m) and on matrix entries.
const SYMMETRY_TOL: f64 = 1e-6;

/// Whether rotating `a` by `r` (about the model origin) gives exactly the solid `b`.
fn maps_onto(r: &Matrix3<f64>, a: &Part, b: &Part) -> bool {
    let ra = r * a.pose.rotation.to_rotation_matrix().matrix();
    let ta = r * a.pose.translation.vector;
    if (ta - b.pose.translation.vector).norm() > SYMMETRY_TOL {
        return false;
    }
    // `a`'s axes expressed in `b`'s frame.
    let rel = b.pose.rotation.to_rotation_matrix().matrix().transpose() * ra;
    match (a.shape, b.shape) {
        (Shape::Box { half_extents_m: ha }, Shape::Box { half_extents_m: hb }) => {
            // A signed permutation carrying a's extents onto b's.
            (0..3).all(|row| {
                let mut found = false;
                for col in 0..3 {
                    let v = rel[(row, col)].abs();
                    if (v - 1.0).abs() <= SYMMETRY_TOL {
                        found = (ha[col] - hb[row]).abs() <= SYMMETRY_TOL;
                    } else if v > SYMMETRY_TOL {
                        return false;
                    }
                }
                found
            })
        }
        (
            Shape::Cylinder {
                radius_m: ra_m,
                half_height_m: ha_m,
            },
            Shape::Cylinder {
                radius_m: rb_m,
                half_height_m: hb_m,
            },
        ) => {
            (ra_m - rb_m).abs() <= SYMMETRY_TOL
                && (ha_m - hb_m).abs() <= SYMMETRY_TOL
                && (rel * Vector3::z()).z.abs() >= 1.0 - SYMMETRY_TOL
        }
        _ => false,
    }
}

/// Adds the cube-group rotations that the part test missed but that map the sampled surface
/// onto itself within one sample spacing: a solid can be cut into parts in ways that are not
/// symmetric themselves (a grid's rows merged into long boxes, its columns not), and the
/// surface is what ICP sees. Skipped for spin-symmetric models (their discrete part is exact).
fn add_point_symmetries(model: &mut ObjectModel, spacing_m: f64) {
    if model.symmetry.continuous_axis.is_some() || model.points.is_empty() {
        return;
    }
    let tree = crate::kdtree::KdTree::build(&model.points);
    let tol2 = (spacing_m * spacing_m) as f32;
    let stride = model.points.len().div_ceil(2000).max(1);
    for r in Symmetry::cube_group() {
        if model
            .symmetry
            .rotations
            .iter()
            .any(|k| (k - r).norm() < 1e-9)
        {
            continue;
        }
        let maps = model.points.iter().step_by(stride).all(|p| {
            let q = r * crate::util::v64(*p);
            tree.nearest([q.x as f32, q.y as f32, q.z as f32])
                .is_some_and(|(_, d2)| d2 <= tol2)
        });
        if maps {
            model.symmetry.rotations.push(r);
        }
    }
}

/// The symmetry of a set of parts (see the module docs).
pub fn symmetry_of_parts(parts: &[Part]) -> Symmetry {
    let mut rotations: Vec<Matrix3<f64>> = Symmetry::cube_group()
        .into_iter()
        .filter(|r| {
            parts
                .iter()
                .all(|a| parts.iter().any(|b| maps_onto(r, a, b)))
        })
        .collect();
    let spin = parts.iter().all(|p| {
        matches!(p.shape, Shape::Cylinder { .. })
            && p.pose.translation.vector.xy().norm() <= SYMMETRY_TOL
            && (p.pose.rotation * Vector3::z()).z.abs() >= 1.0 - SYMMETRY_TOL
    });
    if spin {
        // With the spin about z, rotations that differ by a turn about z are the same: keep
        // one that keeps +z (the identity) and one that flips it, if the parts allow it.
        let keeps = |r: &Matrix3<f64>| (r * Vector3::z()).z > 0.0;
        let up = rotations.iter().find(|r| keeps(r)).copied();
        let flip = rotations.iter().find(|r| !keeps(r)).copied();
        rotations = up.into_iter().chain(flip).collect();
    }
    Symmetry {
        rotations,
        continuous_axis: spin.then(Vector3::z),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_core::task::builtin;

    fn models(name: &str) -> TaskModels {
        let task = builtin(name).expect("shipped").expect("loads");
        default_task_models(&task).expect("models")
    }

    #[test]
    fn square_models_have_the_task_geometry_colours_and_symmetries() {
        let m = models("square");
        assert_eq!(m.table.top_z_m, 0.82);
        assert_eq!(m.table.size_xy_m, [0.8, 0.8]);
        assert!((m.world_from_base.translation.x + 0.56).abs() < 1e-12);
        let nut = m.object("square_nut").unwrap();
        assert_eq!(nut.model.color_rgb, [204, 153, 26]);
        assert_eq!(nut.model.symmetry.rotations.len(), 2);
        assert!(nut.model.symmetry.continuous_axis.is_none());
        assert!(!nut.clipped);
        let (lo, hi) = nut.model.bounds();
        assert!((lo[2] + 0.01).abs() < 1e-6 && (hi[2] - 0.01).abs() < 1e-6);
        assert!((hi[0] - 0.079).abs() < 1e-6, "handle reaches 0.079: {hi:?}");
        // The pegs are cut at the table top: 0.13 m stay, resting at table height.
        let peg = m.object("square_peg").unwrap();
        assert!(peg.clipped);
        let (lo, hi) = peg.model.bounds();
        assert!((lo[2] - (0.82 - 0.85)).abs() < 1e-6, "{lo:?}");
        assert!((hi[2] - 0.1).abs() < 1e-6);
        assert_eq!(peg.model.symmetry.rotations.len(), 4);
        assert!(peg.model.symmetry_deviation_m() < 1e-4);
        let round = m.object("round_peg").unwrap();
        assert_eq!(round.model.symmetry.continuous_axis, Some(Vector3::z()));
        assert_eq!(round.model.symmetry.rotations.len(), 1);
        assert_eq!(nut.model_from_object, Isometry3::identity());
    }

    #[test]
    fn cubes_pods_and_the_machine() {
        let m = models("stack_three");
        for name in ["cube_a", "cube_b", "cube_c"] {
            let c = m.object(name).unwrap();
            assert_eq!(c.model.symmetry.rotations.len(), 24, "{name}");
            assert!(!c.clipped);
        }
        assert_eq!(m.object("cube_a").unwrap().model.color_rgb, [230, 26, 26]);
        let m = models("coffee");
        let pod = m.object("coffee_pod").unwrap();
        assert_eq!(pod.model.symmetry.rotations.len(), 2);
        assert_eq!(pod.model.symmetry.continuous_axis, Some(Vector3::z()));
        let machine = m.object("coffee_machine").unwrap();
        assert_eq!(machine.model.symmetry.rotations.len(), 1);
        assert_eq!(machine.role, ObjectRole::Fixture);
        // The lid (a joint link) is not part of the model: nothing above the column top.
        let (_, hi) = machine.model.bounds();
        assert!(hi[2] < 0.149, "{hi:?}");
    }

    #[test]
    fn a_grid_ring_is_4_fold_symmetric_however_its_boxes_are_cut() {
        let m = models("three_piece_assembly");
        let base = m.object("base").unwrap();
        assert_eq!(base.model.symmetry.rotations.len(), 8);
        assert_eq!(base.model.symmetry.z_fold(), Some(4));
        assert!(base.model.symmetry_deviation_m() <= DEFAULT_SAMPLE_SPACING_M);
        // Piece 2 (a ring under a full layer) keeps its turns about z but not the flip.
        let piece = m.object("piece_2").unwrap();
        assert_eq!(piece.model.symmetry.z_fold(), Some(4));
        assert_eq!(piece.model.symmetry.rotations.len(), 4);
    }

    #[test]
    fn objects_resting_on_a_side_get_an_upright_model_frame() {
        let m = models("tool_hang");
        let frame = m.object("frame").unwrap();
        assert_ne!(frame.model_from_object, Isometry3::identity());
        let pose = Isometry3::translation(0.1, 0.2, 0.3);
        let back = frame.object_pose(&frame.model_pose(&pose));
        assert!((back.to_homogeneous() - pose.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn fixtures_carry_their_nominal_pose_and_region_objects_none() {
        let m = models("tool_hang");
        let priors = m.priors();
        assert_eq!(priors.len(), m.objects.len());
        for (o, prior) in m.objects.iter().zip(&priors) {
            match o.name.as_str() {
                // The stand is fixed at (-0.08, 0) on the table (0.8 m).
                "stand" => {
                    let t = prior.expect("the stand is a fixture").translation.vector;
                    assert!((t.x + 0.08).abs() < 1e-9 && t.y.abs() < 1e-9, "{t:?}");
                    assert!((o.object_pose(&prior.unwrap()).translation.z - 0.8).abs() < 1e-9);
                }
                _ => assert!(prior.is_none(), "{} is placed in a region", o.name),
            }
        }
        let square = models("square");
        let fixed: Vec<&str> = square
            .objects
            .iter()
            .zip(square.priors())
            .filter(|(_, p)| p.is_some())
            .map(|(o, _)| o.name.as_str())
            .collect();
        assert_eq!(fixed, ["square_peg", "round_peg"]);
    }

    #[test]
    fn clipping_and_symmetry_helpers() {
        let part = Part::at(
            Shape::Box {
                half_extents_m: [0.01, 0.02, 0.1],
            },
            [0.0, 0.0, 0.0],
        );
        let Clip::Cut(c) = clip_above(&part, 0.05) else {
            panic!("cut expected")
        };
        assert_eq!(
            c.shape,
            Shape::Box {
                half_extents_m: [0.01, 0.02, 0.025]
            }
        );
        assert!((c.pose.translation.z - 0.075).abs() < 1e-12);
        assert!(matches!(clip_above(&part, 0.2), Clip::Gone));
        assert!(matches!(clip_above(&part, -0.2), Clip::Whole));
        // A 0.01 × 0.02 box centred at the origin: the 4 rotations of a box.
        assert_eq!(symmetry_of_parts(&[part]).rotations.len(), 4);
    }
}
