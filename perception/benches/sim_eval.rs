//! Perception on the simulator's own clouds: every task scene rendered by sim_robot's library
//! (the node's `camera/front/points`: 640 × 480, base frame, axial depth noise) across seeds,
//! the pipeline run with the models made from the task definition, and every object scored
//! against the simulator's true pose (symmetry-aware).
//!
//! ```text
//! cargo bench -p perception --bench sim_eval -- [--seeds N] [--seed-start S] [--tasks a,b]
//!     [--yaw-hypotheses N] [--yaw-hypotheses-large N] [--refine-max N]
//!     [--footprint-hypotheses N] [--footprint-yaw-steps N] [--merge-gap METRES]
//!     [--voxel-colors mixed|models|BIN]     (pipeline parameters, defaults otherwise)
//!     [--no-priors]    (no fixture poses from the task file as extra coarse hypotheses)
//!     [--clusters]     (also print each scene's clusters and where each model was placed)
//!     [--repeat N]     (run the pipeline N times per scene; times are the per-scene medians)
//! ```
//! One JSON line per scene, then one summary line per task and an overall summary last: the
//! fraction of non-occluded objects (visible fraction ≥ 0.5) within L1 (5 mm and 5°; objects
//! without a pose count as misses), median and maximum errors, and pipeline times (CPU ms of
//! this thread, wall ms; the median CPU ms of each stage as `median_stage_cpu_ms`). Release profile (the bench profile), single thread.

#[path = "../tests/common/sim_scene.rs"]
mod sim_scene;

use anyhow::{bail, Context, Result};
use perception::eval::{evaluate_task_scene, TaskObjectScore};
use perception::pipeline::{Pipeline, PipelineParams};
use perception::task::default_task_models;
use perception::util::median;
use serde_json::{json, Value};

fn round(v: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (v * s).round() / s
}

fn max(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::max)
}

#[derive(Default)]
struct Tally {
    scenes: usize,
    failed_scenes: usize,
    objects: usize,
    non_occluded: usize,
    within: usize,
    movable_non_occluded: usize,
    movable_within: usize,
    t_err: Vec<f64>,
    r_err: Vec<f64>,
    cpu_ms: Vec<f64>,
    wall_ms: Vec<f64>,
    /// Per stage (input, plane, segment, voxel, cluster, color, pose): CPU ms per scene.
    stage_cpu_ms: [Vec<f64>; 7],
    render_ms: Vec<f64>,
    misses: Vec<Value>,
}

impl Tally {
    fn add(&mut self, task: &str, seed: u64, o: &TaskObjectScore) {
        self.objects += 1;
        if let (Some(t), Some(r)) = (o.translation_error_m, o.rotation_error_rad) {
            self.t_err.push(t);
            self.r_err.push(r.to_degrees());
        }
        if o.occluded {
            return;
        }
        self.non_occluded += 1;
        self.within += usize::from(o.within_l1);
        if !o.fixture {
            self.movable_non_occluded += 1;
            self.movable_within += usize::from(o.within_l1);
        }
        if !o.within_l1 {
            self.misses.push(json!({
                "task": task, "seed": seed, "object": o.name, "status": o.status,
                "translation_error_m": o.translation_error_m.map(|v| round(v, 5)),
                "rotation_error_deg": o.rotation_error_rad.map(|v| round(v.to_degrees(), 3)),
                "fitness": o.fitness.map(|v| round(v, 3)),
            }));
        }
    }

    fn merge(&mut self, other: &Tally) {
        self.scenes += other.scenes;
        self.failed_scenes += other.failed_scenes;
        self.objects += other.objects;
        self.non_occluded += other.non_occluded;
        self.within += other.within;
        self.movable_non_occluded += other.movable_non_occluded;
        self.movable_within += other.movable_within;
        self.t_err.extend(&other.t_err);
        self.r_err.extend(&other.r_err);
        self.cpu_ms.extend(&other.cpu_ms);
        self.wall_ms.extend(&other.wall_ms);
        for (a, b) in self.stage_cpu_ms.iter_mut().zip(&other.stage_cpu_ms) {
            a.extend(b);
        }
        self.render_ms.extend(&other.render_ms);
        self.misses.extend(other.misses.iter().cloned());
    }

    fn summary(&self, task: &str) -> Value {
        let frac = |a: usize, b: usize| (b > 0).then(|| round(a as f64 / b as f64, 4));
        let r = |v: Option<f64>, d: i32| v.map(|x| round(x, d));
        json!({
            "summary": task,
            "scenes": self.scenes,
            "failed_scenes": self.failed_scenes,
            "objects": self.objects,
            "non_occluded_objects": self.non_occluded,
            "within_l1": self.within,
            "within_l1_fraction": frac(self.within, self.non_occluded),
            "movable_within_l1_fraction": frac(self.movable_within, self.movable_non_occluded),
            "median_translation_error_m": r(median(&self.t_err), 5),
            "max_translation_error_m": r(max(&self.t_err), 5),
            "median_rotation_error_deg": r(median(&self.r_err), 3),
            "max_rotation_error_deg": r(max(&self.r_err), 3),
            "median_cpu_ms": r(median(&self.cpu_ms), 2),
            "max_cpu_ms": r(max(&self.cpu_ms), 2),
            "median_wall_ms": r(median(&self.wall_ms), 2),
            "median_stage_cpu_ms": STAGES
                .iter()
                .zip(&self.stage_cpu_ms)
                .map(|(name, v)| (name.to_string(), json!(r(median(v), 2))))
                .collect::<serde_json::Map<String, Value>>(),
            "median_sim_render_ms": r(median(&self.render_ms), 1),
            "misses": self.misses,
        })
    }
}

/// Stage names, in pipeline order.
const STAGES: [&str; 7] = [
    "input", "plane", "segment", "voxel", "cluster", "color", "pose",
];

fn stage_values(t: &perception::pipeline::StageTimes) -> [f64; 7] {
    [
        t.input_ms,
        t.plane_ms,
        t.segment_ms,
        t.voxel_ms,
        t.cluster_ms,
        t.color_ms,
        t.pose_ms,
    ]
}

fn median_or_zero(v: &[f64]) -> f64 {
    median(v).unwrap_or(0.0)
}

fn main() -> Result<()> {
    let mut repeat = 1usize;
    let mut use_priors = true;
    let mut show_clusters = false;
    let mut seeds = 20u64;
    let mut seed_start = 0u64;
    let mut tasks: Vec<String> = ["square", "stack_three", "coffee"]
        .map(String::from)
        .to_vec();
    let mut params = PipelineParams::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seeds" => seeds = args.next().context("--seeds N")?.parse()?,
            "--seed-start" => seed_start = args.next().context("--seed-start S")?.parse()?,
            "--tasks" => {
                tasks = args
                    .next()
                    .context("--tasks a,b")?
                    .split(',')
                    .map(String::from)
                    .collect()
            }
            "--yaw-hypotheses" => {
                params.pose.yaw_hypotheses = args.next().context("--yaw-hypotheses N")?.parse()?
            }
            "--yaw-hypotheses-large" => {
                params.pose.yaw_hypotheses_large =
                    args.next().context("--yaw-hypotheses-large N")?.parse()?
            }
            "--voxel-colors" => {
                let v = args.next().context("--voxel-colors mixed|models|BIN")?;
                params.voxel_colors = match v.as_str() {
                    "mixed" => perception::pipeline::VoxelColors::Mixed,
                    "models" => perception::pipeline::VoxelColors::ModelClasses,
                    bin => perception::pipeline::VoxelColors::Bins(bin.parse()?),
                };
            }
            "--refine-max" => {
                params.pose.refine_max = args.next().context("--refine-max N")?.parse()?
            }
            "--footprint-hypotheses" => {
                params.pose.footprint_hypotheses =
                    args.next().context("--footprint-hypotheses N")?.parse()?
            }
            "--footprint-yaw-steps" => {
                params.pose.footprint_yaw_steps =
                    args.next().context("--footprint-yaw-steps N")?.parse()?
            }
            "--merge-gap" => {
                params.merge_gap_m = args.next().context("--merge-gap METRES")?.parse()?
            }
            "--no-priors" => use_priors = false,
            "--clusters" => show_clusters = true,
            "--repeat" => {
                repeat = args.next().context("--repeat N")?.parse()?;
                if repeat == 0 {
                    bail!("--repeat must be at least 1");
                }
            }
            // cargo bench passes --bench to harness-less benches.
            "--bench" => {}
            other => bail!("unknown argument {other:?} (see the file header for the options)"),
        }
    }
    let mut all = Tally::default();
    let mut summaries = Vec::new();
    for task_name in &tasks {
        let task = hitl_core::task::builtin(task_name)
            .with_context(|| format!("no shipped task {task_name:?}"))??;
        let models = default_task_models(&task)?;
        let pipeline = Pipeline::new(models.models(), params).with_priors(if use_priors {
            models.priors()
        } else {
            Vec::new()
        });
        let mut tally = Tally::default();
        for seed in seed_start..seed_start + seeds {
            let scene = sim_scene::render(task_name, seed);
            tally.scenes += 1;
            tally.render_ms.push(scene.render_ms);
            let result = match evaluate_task_scene(&pipeline, &models, &scene.task_scene()) {
                Ok(r) => r,
                Err(e) => {
                    tally.failed_scenes += 1;
                    println!(
                        "{}",
                        json!({"task": task_name, "seed": seed, "error": e.to_string()})
                    );
                    continue;
                }
            };
            let mut tm = result.estimate.timings;
            if repeat > 1 {
                // Per-scene medians over the repeats (the first run is one of them).
                let mut runs = vec![tm];
                for _ in 1..repeat {
                    let e = pipeline.estimate_from(
                        &scene.cloud,
                        &scene.world_from_base,
                        &scene.world_from_camera.translation.vector,
                        &models.table,
                    )?;
                    runs.push(e.timings);
                }
                let med = |f: &dyn Fn(&perception::pipeline::StageTimings) -> f64| {
                    median_or_zero(&runs.iter().map(f).collect::<Vec<_>>())
                };
                tm.cpu.total_ms = med(&|t| t.cpu.total_ms);
                tm.wall.total_ms = med(&|t| t.wall.total_ms);
                let stages: Vec<[f64; 7]> = runs.iter().map(|t| stage_values(&t.cpu)).collect();
                let m: Vec<f64> = (0..7)
                    .map(|k| median_or_zero(&stages.iter().map(|s| s[k]).collect::<Vec<_>>()))
                    .collect();
                (
                    tm.cpu.input_ms,
                    tm.cpu.plane_ms,
                    tm.cpu.segment_ms,
                    tm.cpu.voxel_ms,
                    tm.cpu.cluster_ms,
                    tm.cpu.color_ms,
                    tm.cpu.pose_ms,
                ) = (m[0], m[1], m[2], m[3], m[4], m[5], m[6]);
            }
            tally.cpu_ms.push(tm.cpu.total_ms);
            tally.wall_ms.push(tm.wall.total_ms);
            for (v, x) in tally.stage_cpu_ms.iter_mut().zip(stage_values(&tm.cpu)) {
                v.push(x);
            }
            for o in &result.objects {
                tally.add(task_name, seed, o);
            }
            if show_clusters {
                let clusters: Vec<Value> = result
                    .estimate
                    .clusters
                    .iter()
                    .map(|c| {
                        json!({
                            "points": c.points,
                            "centroid_world_m": c.centroid_world_m.map(|v| round(v, 4)),
                            "model_id": c.model_id,
                        })
                    })
                    .collect();
                let objects: Vec<Value> = result
                    .estimate
                    .objects
                    .iter()
                    .map(|o| {
                        json!({
                            "model_id": o.model_id,
                            "cluster": o.cluster,
                            "position_world_m": o.world_from_model.map(|p| {
                                let v = p.translation.vector;
                                [round(v.x, 4), round(v.y, 4), round(v.z, 4)]
                            }),
                        })
                    })
                    .collect();
                println!(
                    "{}",
                    json!({"task": task_name, "seed": seed, "clusters": clusters, "estimates": objects})
                );
            }
            println!(
                "{}",
                json!({
                    "task": task_name,
                    "seed": seed,
                    "cpu_ms": round(tm.cpu.total_ms, 3),
                    "stage_cpu_ms": stage_values(&tm.cpu).map(|v| round(v, 3)),
                    "wall_ms": round(tm.wall.total_ms, 3),
                    "counts": result.estimate.counts,
                    "unmatched_clusters": result.estimate.clusters.iter().filter(|c| c.model_id.is_none()).count(),
                    "objects": result.objects.iter().map(|o| json!({
                        "name": o.name,
                        "status": o.status,
                        "visible_fraction": round(o.visible_fraction, 3),
                        "translation_error_m": o.translation_error_m.map(|v| round(v, 5)),
                        "rotation_error_deg": o.rotation_error_rad.map(|v| round(v.to_degrees(), 3)),
                        "fitness": o.fitness.map(|v| round(v, 3)),
                        "confidence": round(o.confidence, 3),
                        "within_l1": o.within_l1,
                    })).collect::<Vec<_>>(),
                })
            );
        }
        summaries.push(tally.summary(task_name));
        all.merge(&tally);
    }
    for s in summaries {
        println!("{s}");
    }
    println!("{}", all.summary("all"));
    Ok(())
}
