//! Times the pipeline's stages one by one on a scene (diagnostic; thread CPU time is not used,
//! so run it on a quiet machine or read the minimum).
use std::time::Instant;

use perception::dbscan::{dbscan, DbscanParams};
use perception::pipeline::{Pipeline, PipelineParams, TablePrior};
use perception::plane::{fit_plane_ransac, remove_plane, PlaneParams, PlanePrior};
use perception::voxel::voxel_downsample;
use perception::workspace::crop_to_world;

fn main() {
    let path = std::env::args().nth(1).expect("scene.json");
    let (scene, cloud) = perception::scene::load_scene(std::path::Path::new(&path)).unwrap();
    let table = TablePrior {
        top_z_m: scene.table.top_z_world,
        center_xy_m: scene.table.center_xy_world,
        size_xy_m: [scene.table.size[0], scene.table.size[1]],
    };
    let pipe = Pipeline::new(Vec::new(), PipelineParams::default());
    let world = crop_to_world(&cloud, &scene.world_from_camera(), &pipe.workspace(&table)).unwrap();
    let params = PlaneParams {
        prior: Some(PlanePrior::horizontal_table(table.top_z_m, 0.17, 0.03)),
        ..PlaneParams::default()
    };
    let fit = fit_plane_ransac(&world, &params).unwrap();
    let above = remove_plane(&world, &fit.plane, 0.005, 0.3);
    let vox = voxel_downsample(&above, pipe.params.voxel_size_m).unwrap();
    let mut best = f64::INFINITY;
    let mut n = 0;
    for _ in 0..20 {
        let t = Instant::now();
        let c = dbscan(&vox, &DbscanParams::default()).unwrap();
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
        n = c.clusters.len();
    }
    println!("voxels {} clusters {n} dbscan min {best:.3} ms", vox.len());
}
