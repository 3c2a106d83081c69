//! Seeded synthetic scenes of the paper's tasks (Square, Stack Three, Coffee), rendered with
//! [`crate::render`] and written in the bench's scene format. Object facts follow
//! `shared/TASKS.md` and the task files of `hitl_core` (colours included); the camera is a
//! front camera on the far side of the table, looking back at the robot.

use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};

use crate::model::{pose_xyz_yaw, ObjectModel, Part, Shape, DEFAULT_SAMPLE_SPACING_M};
use crate::render::{
    look_at, render, DepthNoise, Intrinsics, RenderObject, RenderOutput, RenderScene,
};
use crate::scene::{save_scene, SceneFile, SceneFiles, SceneObject, SceneTable};
use crate::util::{isometry_to_matrix, quat_xyzw, Rng};
use crate::PerceptionError;

/// A task whose scenes can be generated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    /// Square nut and the two pegs.
    Square,
    /// Three cubes.
    StackThree,
    /// The coffee pod (and the machine, which is not a model: clutter).
    Coffee,
}

impl Task {
    /// All tasks.
    pub const ALL: [Task; 3] = [Task::Square, Task::StackThree, Task::Coffee];

    /// The task's name (`square`, `stack_three`, `coffee`).
    pub fn name(self) -> &'static str {
        match self {
            Task::Square => "square",
            Task::StackThree => "stack_three",
            Task::Coffee => "coffee",
        }
    }

    /// The task by name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == s)
    }

    /// Table top height, metres.
    pub fn table_top_z_m(self) -> f64 {
        match self {
            Task::Square => 0.82,
            _ => 0.8,
        }
    }
}

/// Table top size (x, y), metres (hitl_core's tables: half extents 0.4 × 0.4).
pub const TABLE_SIZE_XY_M: [f64; 2] = [0.8, 0.8];
/// Visible height of the Square pegs above the table (0.95 − 0.82), metres: the peg models
/// are this part only (the rest is inside the table).
pub const PEG_VISIBLE_HEIGHT_M: f64 = 0.13;

fn rgb(c: [f64; 3]) -> [u8; 3] {
    c.map(|v| (v * 255.0).round() as u8)
}

/// The object models of a task (model frame as in [`crate::model`]).
pub fn task_models(task: Task) -> Vec<ObjectModel> {
    let s = DEFAULT_SAMPLE_SPACING_M;
    match task {
        Task::Square => {
            let grey = rgb([0.6, 0.6, 0.6]);
            let hh = 0.5 * PEG_VISIBLE_HEIGHT_M;
            let mut sq = ObjectModel::cuboid("square_peg", [0.016, 0.016, hh], grey, s);
            sq.kind = "peg".into();
            let mut round = ObjectModel::cylinder("round_peg", 0.02, hh, grey, s);
            round.kind = "peg".into();
            vec![
                ObjectModel::square_nut("square_nut", rgb([0.8, 0.6, 0.1]), true, s),
                sq,
                round,
            ]
        }
        Task::StackThree => vec![
            ObjectModel::cube("cube_a", 0.02, rgb([0.8, 0.12, 0.12]), s),
            ObjectModel::cube("cube_b", 0.025, rgb([0.12, 0.67, 0.16]), s),
            ObjectModel::cube("cube_c", 0.02, rgb([0.16, 0.24, 0.8]), s),
        ],
        Task::Coffee => vec![ObjectModel::pod("coffee_pod", rgb([0.47, 0.24, 0.55]), s)],
    }
}

/// A generated scene before rendering.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticScene {
    /// The task.
    pub task: Task,
    /// The seed.
    pub seed: u64,
    /// The task's models.
    pub models: Vec<ObjectModel>,
    /// What to render (models and clutter).
    pub scene: RenderScene,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// World-from-camera.
    pub world_from_camera: Isometry3<f64>,
    /// Ground truth: model id and world-from-model pose, for the models in the scene.
    pub truth: Vec<(String, Isometry3<f64>)>,
}

fn object(model: &ObjectModel, pose: Isometry3<f64>) -> RenderObject {
    RenderObject {
        label: model.id.clone(),
        parts: model.parts.clone(),
        pose_world: pose,
        color_rgb: model.color_rgb,
    }
}

/// Generates the scene of `task` for `seed` at `width × height` pixels (640 × 480 in the bench).
pub fn generate(task: Task, seed: u64, width: usize, height: usize) -> SyntheticScene {
    let mut rng = Rng::new(seed ^ (task as u64).wrapping_mul(0x9E37_79B9));
    let top = task.table_top_z_m();
    let models = task_models(task);
    let mut objects = Vec::new();
    let mut truth = Vec::new();
    match task {
        Task::Square => {
            let nut = &models[0];
            let pose = pose_xyz_yaw(
                [rng.range(-0.115, -0.11), rng.range(0.11, 0.225), top + 0.01],
                rng.range(0.0, TAU),
            );
            objects.push(object(nut, pose));
            truth.push((nut.id.clone(), pose));
            for (m, y) in [(&models[1], 0.10), (&models[2], -0.10)] {
                let pose = pose_xyz_yaw([0.23, y, top + 0.5 * PEG_VISIBLE_HEIGHT_M], 0.0);
                objects.push(object(m, pose));
                truth.push((m.id.clone(), pose));
            }
        }
        Task::StackThree => {
            let mut placed: Vec<(f64, f64, f64)> = Vec::new();
            for m in &models {
                let half = m.dimensions["half_extents_m"][0];
                let r = half * 2f64.sqrt();
                let (x, y) = loop {
                    let (x, y) = (rng.range(-0.1, 0.1), rng.range(-0.1, 0.1));
                    if placed
                        .iter()
                        .all(|&(px, py, pr)| (x - px).hypot(y - py) > r + pr + 0.01)
                    {
                        break (x, y);
                    }
                };
                placed.push((x, y, r));
                let pose = pose_xyz_yaw([x, y, top + half], rng.range(0.0, TAU));
                objects.push(object(m, pose));
                truth.push((m.id.clone(), pose));
            }
        }
        Task::Coffee => {
            let pod = &models[0];
            let pose = pose_xyz_yaw(
                [rng.range(-0.13, -0.07), rng.range(0.17, 0.23), top + 0.0231],
                rng.range(0.0, TAU),
            );
            objects.push(object(pod, pose));
            truth.push((pod.id.clone(), pose));
            // The machine (clutter, not a model): base plate, body, and the pod holder cup.
            let machine = pose_xyz_yaw([0.0, -0.1, top], -PI / 6.0);
            objects.push(RenderObject {
                label: "coffee_machine".into(),
                parts: vec![
                    Part::at(
                        Shape::Box {
                            half_extents_m: [0.09, 0.08, 0.006],
                        },
                        [0.0, 0.0, 0.006],
                    ),
                    Part::at(
                        Shape::Box {
                            half_extents_m: [0.04, 0.08, 0.11],
                        },
                        [-0.05, 0.0, 0.11],
                    ),
                    Part::at(
                        Shape::Cylinder {
                            radius_m: 0.0295,
                            half_height_m: 0.028,
                        },
                        [0.03, 0.0, 0.16],
                    ),
                    Part::at(
                        Shape::Box {
                            half_extents_m: [0.03, 0.012, 0.01],
                        },
                        [0.0, 0.0, 0.15],
                    ),
                ],
                pose_world: machine,
                color_rgb: [70, 70, 76],
            });
        }
    }
    let eye = [
        0.75 + rng.range(-0.04, 0.04),
        rng.range(-0.05, 0.05),
        1.40 + rng.range(-0.04, 0.04),
    ];
    let target = [rng.range(-0.05, 0.01), rng.range(-0.03, 0.03), top];
    let scene = RenderScene {
        table_top_z_m: top,
        table_center_xy_m: [0.0, 0.0],
        table_size_xy_m: TABLE_SIZE_XY_M,
        table_thickness_m: 0.05,
        table_color_rgb: rgb([0.75, 0.7, 0.6]),
        floor_z_m: Some(0.0),
        floor_color_rgb: [110, 105, 100],
        objects,
        light_direction_world: Vector3::new(rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 1.0),
        ambient: rng.range(0.3, 0.5),
    };
    SyntheticScene {
        task,
        seed,
        models,
        scene,
        intrinsics: Intrinsics::from_fovy(width, height, 50f64.to_radians()),
        world_from_camera: look_at(eye, target),
        truth,
    }
}

impl SyntheticScene {
    /// Renders the cloud (seeded by the scene's seed).
    pub fn render(&self, noise: &DepthNoise) -> RenderOutput {
        render(
            &self.scene,
            &self.intrinsics,
            &self.world_from_camera,
            noise,
            self.seed.wrapping_add(1),
        )
    }

    /// The scene JSON for a rendered output (ground truth with visible fractions).
    pub fn scene_file(&self, out: &RenderOutput) -> SceneFile {
        let objects = self
            .truth
            .iter()
            .map(|(id, pose)| {
                let k = self
                    .scene
                    .objects
                    .iter()
                    .position(|o| &o.label == id)
                    .expect("truth objects are rendered");
                let m = self
                    .models
                    .iter()
                    .find(|m| &m.id == id)
                    .expect("truth objects are models");
                SceneObject {
                    model_id: id.clone(),
                    color: m.color_rgb.map(f64::from),
                    position_world: pose.translation.vector.into(),
                    quaternion_xyzw_world: quat_xyzw(pose),
                    visible_fraction: Some(out.visible_fraction(k)),
                }
            })
            .collect();
        SceneFile {
            files: SceneFiles { ply: String::new() },
            intrinsics: self.intrinsics,
            t_world_camera: isometry_to_matrix(&self.world_from_camera),
            table: SceneTable {
                top_z_world: self.scene.table_top_z_m,
                size: self.scene.table_size_xy_m.to_vec(),
                center_xy_world: self.scene.table_center_xy_m,
            },
            objects,
            task: Some(self.task.name().into()),
            seed: Some(self.seed),
        }
    }

    /// Renders and writes `<dir>/<task>_<seed>.json` + `.ply`. Returns the JSON path.
    ///
    /// # Errors
    /// [`PerceptionError::Io`].
    pub fn write(&self, dir: &Path, noise: &DepthNoise) -> Result<PathBuf, PerceptionError> {
        let out = self.render(noise);
        let mut file = self.scene_file(&out);
        save_scene(
            dir,
            &format!("{}_{:03}", self.task.name(), self.seed),
            &mut file,
            &out.cloud,
        )
    }
}

/// The models of all tasks (ids are unique across tasks).
pub fn all_models() -> Vec<ObjectModel> {
    Task::ALL.into_iter().flat_map(task_models).collect()
}
