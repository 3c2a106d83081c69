//! Benchmarks the perception pipeline on scene files (see the crate README for the format).
//!
//! ```text
//! perception_bench --models <models.json> [--repeat N] <scene.json>...
//! ```
//! Prints one JSON line per scene and a summary JSON line last. Each run starts from the
//! scene's PLY packed as a PointCloud2 buffer (x, y, z, rgb float32; what a driver publishes),
//! so decoding it (`input_ms`) is part of the total. Single-threaded.
//!
//! Per scene: `ms` (wall clock) and `cpu_ms` (this thread's CPU time) are medians over the
//! `--repeat` runs, `min_ms` the wall-clock minimum; then per ground-truth object the status,
//! estimated pose, fit figures and the symmetry-aware error. The summary has the medians over
//! scenes of those, the worst total, the error medians and maxima, and the fraction of
//! non-occluded objects within L1 (5 mm and 5°).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use perception::eval::{false_positives, score, OCCLUDED_BELOW_VISIBLE_FRACTION};
use perception::model::load_models_json;
use perception::pipeline::{Pipeline, PipelineParams, StageTimes, TablePrior};
use perception::scene::load_scene;
use perception::util::{median, quat_xyzw};
use serde_json::{json, Map, Value};

const STAGES: [&str; 8] = [
    "input", "plane", "segment", "voxel", "cluster", "color", "pose", "total",
];

fn stage_values(t: &StageTimes) -> [f64; 8] {
    [
        t.input_ms,
        t.plane_ms,
        t.segment_ms,
        t.voxel_ms,
        t.cluster_ms,
        t.color_ms,
        t.pose_ms,
        t.total_ms,
    ]
}

fn round(v: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (v * s).round() / s
}

/// Per-stage statistic over runs (rows) → JSON object `{stage_ms: value}`.
fn stage_map(rows: &[[f64; 8]], stat: impl Fn(&[f64]) -> Option<f64>) -> Map<String, Value> {
    STAGES
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let col: Vec<f64> = rows.iter().map(|r| r[k]).collect();
            (format!("{s}_ms"), json!(stat(&col).map(|v| round(v, 3))))
        })
        .collect()
}

fn main() -> Result<()> {
    let mut models_path: Option<PathBuf> = None;
    let mut scenes: Vec<PathBuf> = Vec::new();
    let mut repeat = 5usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--models" => models_path = Some(args.next().context("--models needs a file")?.into()),
            "--repeat" => {
                repeat = args
                    .next()
                    .context("--repeat needs a number")?
                    .parse::<usize>()?
                    .max(1)
            }
            "-h" | "--help" => {
                println!("perception_bench --models <models.json> [--repeat N] <scene.json>...");
                return Ok(());
            }
            s if s.starts_with("--") => bail!("unknown option {s:?} (try --help)"),
            s => scenes.push(s.into()),
        }
    }
    let models_path = models_path.context("--models <models.json> is required")?;
    if scenes.is_empty() {
        bail!("no scene files given");
    }
    let models = load_models_json(&models_path)?;
    let pipeline = Pipeline::new(models.clone(), PipelineParams::default());
    let min = |v: &[f64]| v.iter().copied().reduce(f64::min);
    let max = |v: &[f64]| v.iter().copied().reduce(f64::max);

    // Per scene: median wall, median cpu, min wall.
    let (mut scene_wall, mut scene_cpu, mut scene_min) = (Vec::new(), Vec::new(), Vec::new());
    let (mut t_err, mut r_err) = (Vec::new(), Vec::new());
    let (mut n_objects, mut n_visible, mut n_visible_ok, mut n_fp, mut n_failed) = (0, 0, 0, 0, 0);
    for path in &scenes {
        let (scene, cloud) =
            load_scene(path).with_context(|| format!("loading {}", path.display()))?;
        // A scene object without its model would be scored as missed, silently.
        if let Some(o) = scene
            .objects
            .iter()
            .find(|o| !models.iter().any(|m| m.id == o.model_id))
        {
            bail!(
                "{}: object model {:?} is not in {} (models: {})",
                path.display(),
                o.model_id,
                models_path.display(),
                models
                    .iter()
                    .map(|m| m.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let (layout, data) = cloud.to_pointcloud2();
        let table = TablePrior {
            top_z_m: scene.table.top_z_world,
            center_xy_m: scene.table.center_xy_world,
            size_xy_m: [scene.table.size[0], scene.table.size[1]],
        };
        let cam = scene.world_from_camera();
        let (mut wall, mut cpu) = (Vec::with_capacity(repeat), Vec::with_capacity(repeat));
        let mut last = None;
        for _ in 0..repeat {
            match pipeline.estimate_pointcloud2(&layout, &data, &cam, &table) {
                Ok(e) => {
                    wall.push(stage_values(&e.timings.wall));
                    cpu.push(stage_values(&e.timings.cpu));
                    last = Some(e);
                }
                Err(e) => {
                    last = None;
                    println!(
                        "{}",
                        json!({"scene": path.display().to_string(), "error": e.to_string()})
                    );
                    break;
                }
            }
        }
        let Some(est) = last else {
            n_failed += 1;
            n_objects += scene.objects.len();
            n_visible += scene
                .objects
                .iter()
                .filter(|o| {
                    o.visible_fraction
                        .is_none_or(|v| v >= OCCLUDED_BELOW_VISIBLE_FRACTION)
                })
                .count();
            continue;
        };
        let wall_med: [f64; 8] = std::array::from_fn(|k| {
            median(&wall.iter().map(|r| r[k]).collect::<Vec<_>>()).unwrap_or(0.0)
        });
        let cpu_med: [f64; 8] = std::array::from_fn(|k| {
            median(&cpu.iter().map(|r| r[k]).collect::<Vec<_>>()).unwrap_or(0.0)
        });
        let wall_min: [f64; 8] = std::array::from_fn(|k| {
            min(&wall.iter().map(|r| r[k]).collect::<Vec<_>>()).unwrap_or(0.0)
        });
        scene_wall.push(wall_med);
        scene_cpu.push(cpu_med);
        scene_min.push(wall_min);
        let scores = score(&est, &scene.objects, &models);
        let fps = false_positives(&est, &scene.objects);
        n_fp += fps.len();
        let objects: Vec<Value> = scores
            .iter()
            .map(|s| {
                n_objects += 1;
                if !s.occluded {
                    n_visible += 1;
                    n_visible_ok += usize::from(s.within_l1);
                }
                if let (Some(t), Some(r)) = (s.translation_error_m, s.rotation_error_rad) {
                    t_err.push(t);
                    r_err.push(r.to_degrees());
                }
                let o = est.objects.iter().find(|o| o.model_id == s.model_id);
                let pose = o.and_then(|o| o.world_from_model);
                let fit = o.and_then(|o| o.fit);
                json!({
                    "model_id": s.model_id,
                    "status": s.status,
                    "position_world": pose.map(|p| p.translation.vector.iter().map(|v| round(*v, 5)).collect::<Vec<_>>()),
                    "quaternion_xyzw_world": pose.map(|p| quat_xyzw(&p).map(|v| round(v, 5))),
                    "fitness": fit.map(|f| round(f.fitness, 4)),
                    "inlier_rmse_m": fit.map(|f| round(f.inlier_rmse_m, 6)),
                    "coverage": fit.map(|f| round(f.coverage, 3)),
                    "confidence": o.map(|o| round(o.confidence, 3)),
                    "translation_error_m": s.translation_error_m.map(|v| round(v, 5)),
                    "rotation_error_deg": s.rotation_error_rad.map(|v| round(v.to_degrees(), 3)),
                    "within_l1": s.within_l1,
                    "occluded": s.occluded,
                })
            })
            .collect();
        let one = |r: [f64; 8]| stage_map(&[r], |v| v.first().copied());
        println!(
            "{}",
            json!({
                "scene": path.display().to_string(),
                "ms": one(wall_med),
                "cpu_ms": one(cpu_med),
                "min_ms": one(wall_min),
                "counts": est.counts,
                "unmatched_clusters": est.clusters.iter().filter(|c| c.model_id.is_none()).count(),
                "false_positives": fps,
                "objects": objects,
            })
        );
    }
    let r4 = |v: Option<f64>, d: i32| v.map(|x| round(x, d));
    println!(
        "{}",
        json!({
            "summary": true,
            "scenes": scenes.len(),
            "failed_scenes": n_failed,
            "repeat": repeat,
            "median_ms": stage_map(&scene_wall, median),
            "median_cpu_ms": stage_map(&scene_cpu, median),
            "median_of_min_ms": stage_map(&scene_min, median),
            "max_total_ms": r4(max(&scene_wall.iter().map(|r| r[7]).collect::<Vec<_>>()), 3),
            "max_total_cpu_ms": r4(max(&scene_cpu.iter().map(|r| r[7]).collect::<Vec<_>>()), 3),
            "objects": n_objects,
            "non_occluded_objects": n_visible,
            "within_l1_fraction": if n_visible > 0 { round(n_visible_ok as f64 / n_visible as f64, 4) } else { 0.0 },
            "median_translation_error_m": r4(median(&t_err), 5),
            "max_translation_error_m": r4(max(&t_err), 5),
            "median_rotation_error_deg": r4(median(&r_err), 3),
            "max_rotation_error_deg": r4(max(&r_err), 3),
            "false_positives": n_fp,
        })
    );
    Ok(())
}
