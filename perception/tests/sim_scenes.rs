//! The pipeline on the simulator's own clouds (sim_robot's library renders the Square scene;
//! no DDS): the nut and both pegs are found within L1 (5 mm, 5°) with the models made from the
//! task definition. The sweep over tasks and seeds is `cargo bench -p perception --bench sim_eval`.

mod common;

use common::sim_scene;
use perception::eval::evaluate_task_scene;
use perception::pipeline::{ObjectStatus, Pipeline, PipelineParams};
use perception::task::default_task_models;

#[test]
fn square_nut_and_pegs_are_found_within_l1_on_the_simulators_clouds() {
    let task = hitl_core::task::builtin("square").unwrap().unwrap();
    let models = default_task_models(&task).unwrap();
    let pipeline = Pipeline::new(models.models(), PipelineParams::default());
    for seed in [0, 1] {
        let scene = sim_scene::render("square", seed);
        let result = evaluate_task_scene(&pipeline, &models, &scene.task_scene()).unwrap();
        let plane = result.estimate.plane.plane;
        assert!(
            plane.normal.z > 0.999 && (-plane.offset_m - 0.82).abs() < 0.003,
            "table plane {plane:?}"
        );
        assert_eq!(result.objects.len(), 3);
        for o in &result.objects {
            assert!(!o.occluded, "seed {seed}: {o:?}");
            assert_eq!(o.status, ObjectStatus::Detected, "seed {seed}: {o:?}");
            assert!(o.within_l1, "seed {seed}: {o:?}");
            assert!(o.confidence > 0.3, "seed {seed}: {o:?}");
        }
        // The robot arm and anything else unmodelled must not have been taken for an object.
        for c in &result.estimate.clusters {
            if let Some(id) = &c.model_id {
                assert!(models.object(id).is_some());
            }
        }
    }
}

/// Coffee Broad seeds that failed before commits 89aa0c9 / 18b1ca8: 102 (the machine fitted
/// half a turn off) and 118 (the machine's body, its open lid touching, dropped for a
/// fragment that fits perfectly: `missing`). Fails at 3fc667c, passes at 18b1ca8 (0.3 s).
#[test]
fn the_coffee_machine_is_found_within_l1_on_broad_scenes_that_once_failed() {
    let task = hitl_core::task::builtin("coffee_broad").unwrap().unwrap();
    let models = default_task_models(&task).unwrap();
    let pipeline =
        Pipeline::new(models.models(), PipelineParams::default()).with_priors(models.priors());
    for seed in [102, 118] {
        let scene = sim_scene::render("coffee_broad", seed);
        let result = evaluate_task_scene(&pipeline, &models, &scene.task_scene()).unwrap();
        let machine = result
            .objects
            .iter()
            .find(|o| o.name == "coffee_machine")
            .expect("the machine is scored");
        assert!(!machine.occluded, "seed {seed}: {machine:?}");
        assert_eq!(
            machine.status,
            ObjectStatus::Detected,
            "seed {seed}: {machine:?}"
        );
        assert!(machine.within_l1, "seed {seed}: {machine:?}");
    }
}
