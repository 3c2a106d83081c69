//! Times PointCloud2 parsing of a scene's cloud (diagnostic).
use std::time::Instant;
fn main() {
    let path = std::env::args().nth(1).expect("scene.json");
    let (_, cloud) = perception::scene::load_scene(std::path::Path::new(&path)).unwrap();
    let (layout, data) = cloud.to_pointcloud2();
    let mut best = f64::INFINITY;
    for _ in 0..30 {
        let t = Instant::now();
        let c = perception::cloud::parse_pointcloud2(&layout, &data).unwrap();
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
        assert_eq!(c.len(), cloud.len());
    }
    println!("parse min {best:.3} ms");
}
