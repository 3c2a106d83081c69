//! End-to-end: rendered scenes of every task (640 × 480, seeded) through the whole pipeline,
//! scored against ground truth. Accuracy is asserted at the paper's L1 level (5 mm, 5°); the
//! pipeline's measured errors are well inside it (see the README). No timing assertions.

use perception::eval::{score, L1_ROTATION_RAD, L1_TRANSLATION_M};
use perception::model::load_models_json;
use perception::pipeline::{ObjectStatus, Pipeline, PipelineParams, TablePrior};
use perception::render::DepthNoise;
use perception::scene::load_scene;
use perception::synth::{generate, Task};

fn table_of(scene: &perception::scene::SceneFile) -> TablePrior {
    TablePrior {
        top_z_m: scene.table.top_z_world,
        center_xy_m: scene.table.center_xy_world,
        size_xy_m: [scene.table.size[0], scene.table.size[1]],
    }
}

#[test]
fn every_task_within_l1_across_seeds() {
    for task in Task::ALL {
        for seed in 100..103 {
            let s = generate(task, seed, 640, 480);
            let out = s.render(&DepthNoise::default());
            let file = s.scene_file(&out);
            let pipeline = Pipeline::new(s.models.clone(), PipelineParams::default());
            let est = pipeline
                .estimate(&out.cloud, &s.world_from_camera, &table_of(&file))
                .unwrap();
            // The table plane: normal up, offset at the table top.
            assert!(est.plane.plane.normal.z > 0.9999, "{task:?} {seed}");
            assert!((est.plane.plane.offset_m + file.table.top_z_world).abs() < 0.002);
            for sc in score(&est, &file.objects, &s.models) {
                assert!(!sc.occluded, "generated scenes keep objects in view");
                assert_eq!(
                    sc.status,
                    ObjectStatus::Detected,
                    "{task:?} seed {seed} {}",
                    sc.model_id
                );
                let (t, r) = (
                    sc.translation_error_m.unwrap(),
                    sc.rotation_error_rad.unwrap(),
                );
                assert!(
                    t < L1_TRANSLATION_M && r < L1_ROTATION_RAD,
                    "{task:?} seed {seed} {}: {t} m, {r} rad",
                    sc.model_id
                );
            }
            // Coffee's machine is clutter: a cluster no model claims.
            if task == Task::Coffee {
                assert!(est.clusters.iter().any(|c| c.model_id.is_none()));
            }
        }
    }
}

#[test]
fn files_round_trip_and_buffer_path_agree() {
    let dir = std::env::temp_dir().join(format!("perc-e2e-{}", std::process::id()));
    let s = generate(Task::StackThree, 7, 640, 480);
    let models_path = perception::model::save_models_json(&s.models, &dir, "models.json").unwrap();
    let scene_path = s.write(&dir, &DepthNoise::default()).unwrap();
    let models = load_models_json(&models_path).unwrap();
    let (scene, cloud) = load_scene(&scene_path).unwrap();
    assert!(cloud.is_organised() && cloud.width == 640 && cloud.height == 480);
    let pipeline = Pipeline::new(models.clone(), PipelineParams::default());
    let direct = pipeline
        .estimate(&cloud, &scene.world_from_camera(), &table_of(&scene))
        .unwrap();
    let (layout, data) = cloud.to_pointcloud2();
    let buffered = pipeline
        .estimate_pointcloud2(
            &layout,
            &data,
            &scene.world_from_camera(),
            &table_of(&scene),
        )
        .unwrap();
    for (a, b) in direct.objects.iter().zip(&buffered.objects) {
        assert_eq!(a.status, b.status);
        let (pa, pb) = (a.world_from_model.unwrap(), b.world_from_model.unwrap());
        assert!((pa.translation.vector - pb.translation.vector).norm() < 1e-9);
    }
    assert!(score(&buffered, &scene.objects, &models)
        .iter()
        .all(|s| s.within_l1));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_occluded_and_unmatched_are_reported() {
    // Stack Three models on a Square scene: every cube is missing; the nut and pegs are
    // clusters no model claims.
    let square = generate(Task::Square, 3, 640, 480);
    let out = square.render(&DepthNoise::default());
    let file = square.scene_file(&out);
    let cubes = perception::synth::task_models(Task::StackThree);
    let est = Pipeline::new(cubes, PipelineParams::default())
        .estimate(&out.cloud, &square.world_from_camera, &table_of(&file))
        .unwrap();
    assert!(est.objects.iter().all(|o| o.status == ObjectStatus::Missing
        && o.world_from_model.is_none()
        && o.confidence == 0.0));
    assert_eq!(
        est.clusters.iter().filter(|c| c.model_id.is_none()).count(),
        3
    );

    // A wall between the camera and cube B hides most of it: flagged (occluded or rejected),
    // never a confident detection; the other cubes stay detected.
    let mut s = generate(Task::StackThree, 4, 640, 480);
    let b = s.truth.iter().find(|(id, _)| id == "cube_b").unwrap().1;
    let cam = s.world_from_camera.translation.vector;
    let mid = b.translation.vector + (cam - b.translation.vector).normalize() * 0.12;
    let to_cam = cam - b.translation.vector;
    let yaw = to_cam.y.atan2(to_cam.x);
    s.scene.objects.push(perception::render::RenderObject {
        label: "wall".into(),
        parts: vec![perception::model::Part::at(
            perception::model::Shape::Box {
                half_extents_m: [0.005, 0.03, 0.08],
            },
            [0.0; 3],
        )],
        pose_world: perception::model::pose_xyz_yaw(
            [mid.x, mid.y, s.scene.table_top_z_m + 0.08],
            yaw,
        ),
        color_rgb: [60, 60, 60],
    });
    let out = s.render(&DepthNoise::default());
    let file = s.scene_file(&out);
    let vb = file
        .objects
        .iter()
        .find(|o| o.model_id == "cube_b")
        .unwrap()
        .visible_fraction
        .unwrap();
    assert!(
        vb < 0.5,
        "the wall should hide most of cube B (visible {vb})"
    );
    let est = Pipeline::new(s.models.clone(), PipelineParams::default())
        .estimate(&out.cloud, &s.world_from_camera, &table_of(&file))
        .unwrap();
    let ob = est.objects.iter().find(|o| o.model_id == "cube_b").unwrap();
    assert_ne!(ob.status, ObjectStatus::Detected, "{ob:?}");
    assert!(ob.confidence < 0.5);
    for id in ["cube_a", "cube_c"] {
        assert_eq!(
            est.objects
                .iter()
                .find(|o| o.model_id == id)
                .unwrap()
                .status,
            ObjectStatus::Detected
        );
    }
}

/// Issue 15: `{}` models, or a scene naming a model the file lacks, exit non-zero with the
/// reason (they used to exit 0 with nothing detected).
#[test]
fn bench_cli_refuses_empty_models_and_unknown_model_ids() {
    let dir = std::env::temp_dir().join(format!("perc-bench-bad-{}", std::process::id()));
    let s = generate(Task::StackThree, 1, 640, 480);
    let scene = s.write(&dir, &DepthNoise::default()).unwrap();
    std::fs::write(dir.join("empty.json"), "{}").unwrap();
    let others: Vec<_> = s
        .models
        .iter()
        .filter(|m| m.id != "cube_a")
        .cloned()
        .collect();
    let partial = perception::model::save_models_json(&others, &dir, "partial.json").unwrap();
    for (models, want) in [
        (dir.join("empty.json"), "no models".to_owned()),
        (partial, "\"cube_a\" is not in".to_owned()),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_perception_bench"))
            .args(["--repeat", "1", "--models"])
            .arg(&models)
            .arg(&scene)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{} accepted", models.display());
        assert!(stderr.contains(&want), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bench_cli_prints_scene_lines_and_a_summary_last() {
    let dir = std::env::temp_dir().join(format!("perc-bench-{}", std::process::id()));
    let s = generate(Task::Coffee, 1, 640, 480);
    let models = perception::model::save_models_json(&s.models, &dir, "models.json").unwrap();
    let scene = s.write(&dir, &DepthNoise::default()).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_perception_bench"))
        .args(["--repeat", "1", "--models"])
        .arg(&models)
        .arg(&scene)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    let obj = &lines[0]["objects"][0];
    assert_eq!(obj["model_id"], "coffee_pod");
    assert_eq!(obj["within_l1"], true);
    assert!(lines[0]["ms"]["total_ms"].as_f64().unwrap() > 0.0);
    let summary = &lines[1];
    assert_eq!(summary["summary"], true);
    assert_eq!(summary["within_l1_fraction"], 1.0);
    for key in [
        "median_ms",
        "median_cpu_ms",
        "median_translation_error_m",
        "max_rotation_error_deg",
    ] {
        assert!(!summary[key].is_null(), "{key}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
