//! Benchmarks the perception pipeline on scene files (see the crate README for the format).
//!
//! ```text
//! perception_bench --models <models.json> [--repeat N] <scene.json>...
//! ```
//! Prints one JSON line per scene (stage milliseconds — medians over `--repeat` runs — and per
//! ground-truth object the estimated pose, fit figures and symmetry-aware error) and a summary
//! JSON line last. Each run starts from the scene's PLY packed as a PointCloud2 buffer (x, y,
//! z, rgb float32; what a driver publishes), so decoding it (`input_ms`) is part of the total.
//! Single-threaded. Per scene, `ms` holds the median and `min_ms` the minimum over the repeats
//! (the minimum is the figure least disturbed by other load on the machine).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use perception::eval::{false_positives, score};
use perception::model::load_models_json;
use perception::pipeline::{Pipeline, PipelineParams, StageTimings, TablePrior};
use perception::scene::load_scene;
use perception::util::{median, quat_xyzw};
use serde_json::{json, Value};

const STAGES: [&str; 8] = [
    "input", "plane", "segment", "voxel", "cluster", "color", "pose", "total",
];

fn stage_values(t: &StageTimings) -> [f64; 8] {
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

    let mut per_stage: Vec<Vec<f64>> = vec![Vec::new(); STAGES.len()];
    let mut per_stage_min: Vec<Vec<f64>> = vec![Vec::new(); STAGES.len()];
    let (mut t_err, mut r_err) = (Vec::new(), Vec::new());
    let (mut n_objects, mut n_visible, mut n_visible_ok, mut n_fp, mut n_failed) =
        (0usize, 0usize, 0usize, 0usize, 0usize);
    for path in &scenes {
        let (scene, cloud) =
            load_scene(path).with_context(|| format!("loading {}", path.display()))?;
        let (layout, data) = cloud.to_pointcloud2();
        let table = TablePrior {
            top_z_m: scene.table.top_z_world,
            center_xy_m: scene.table.center_xy_world,
            size_xy_m: [scene.table.size[0], scene.table.size[1]],
        };
        let cam = scene.world_from_camera();
        let mut runs = Vec::with_capacity(repeat);
        let mut last = None;
        for _ in 0..repeat {
            match pipeline.estimate_pointcloud2(&layout, &data, &cam, &table) {
                Ok(e) => {
                    runs.push(stage_values(&e.timings));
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
                .filter(|o| o.visible_fraction.is_none_or(|v| v >= 0.5))
                .count();
            continue;
        };
        let ms: Vec<f64> = (0..STAGES.len())
            .map(|k| median(&runs.iter().map(|r| r[k]).collect::<Vec<_>>()).unwrap_or(0.0))
            .collect();
        let min_ms: Vec<f64> = (0..STAGES.len())
            .map(|k| runs.iter().map(|r| r[k]).fold(f64::INFINITY, f64::min))
            .collect();
        for (k, v) in ms.iter().enumerate() {
            per_stage[k].push(*v);
            per_stage_min[k].push(min_ms[k]);
        }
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
        let stage_ms: serde_json::Map<String, Value> = STAGES
            .iter()
            .zip(&ms)
            .map(|(k, v)| (format!("{k}_ms"), json!(round(*v, 3))))
            .collect();
        let stage_min_ms: serde_json::Map<String, Value> = STAGES
            .iter()
            .zip(&min_ms)
            .map(|(k, v)| (format!("{k}_ms"), json!(round(*v, 3))))
            .collect();
        println!(
            "{}",
            json!({
                "scene": path.display().to_string(),
                "ms": stage_ms,
                "min_ms": stage_min_ms,
                "counts": est.counts,
                "unmatched_clusters": est.clusters.iter().filter(|c| c.model_id.is_none()).count(),
                "false_positives": fps,
                "objects": objects,
            })
        );
    }
    let med = |v: &[f64]| median(v).map(|x| round(x, 4));
    let max = |v: &[f64]| v.iter().copied().reduce(f64::max).map(|x| round(x, 4));
    let median_ms: serde_json::Map<String, Value> = STAGES
        .iter()
        .zip(&per_stage)
        .map(|(k, v)| (format!("{k}_ms"), json!(med(v))))
        .collect();
    let median_min_ms: serde_json::Map<String, Value> = STAGES
        .iter()
        .zip(&per_stage_min)
        .map(|(k, v)| (format!("{k}_ms"), json!(med(v))))
        .collect();
    println!(
        "{}",
        json!({
            "summary": true,
            "scenes": scenes.len(),
            "failed_scenes": n_failed,
            "repeat": repeat,
            "median_ms": median_ms,
            "median_of_min_ms": median_min_ms,
            "max_total_ms": max(&per_stage[STAGES.len() - 1]),
            "objects": n_objects,
            "non_occluded_objects": n_visible,
            "within_l1_fraction": if n_visible > 0 { round(n_visible_ok as f64 / n_visible as f64, 4) } else { 0.0 },
            "median_translation_error_m": med(&t_err).map(|v| round(v, 5)),
            "max_translation_error_m": max(&t_err).map(|v| round(v, 5)),
            "median_rotation_error_deg": med(&r_err).map(|v| round(v, 3)),
            "max_rotation_error_deg": max(&r_err).map(|v| round(v, 3)),
            "false_positives": n_fp,
        })
    );
    Ok(())
}
