//! Sensors: point cloud, images, ground truth with pose noise, joint states.

mod common;

use common::*;
use hitl_core::se3::pose_distance;
use sim_robot::render::{CameraMount, DepthNoise};
use sim_robot::{NoiseLevel, SimConfig, Simulator};

fn small_cloud_config() -> SimConfig {
    let mut c = SimConfig::default();
    c.front_cloud_camera.width = 160;
    c.front_cloud_camera.height = 120;
    c
}

#[test]
fn the_point_cloud_sees_the_table_and_the_objects_in_their_colours_in_the_base_frame() {
    let mut cfg = small_cloud_config();
    cfg.depth_noise.enabled = false;
    let s = Simulator::builtin(cfg, "stack_three", 4, NoiseLevel::None).unwrap();
    let cloud = s.render_front_cloud();
    assert_eq!(cloud.points.len(), 160 * 120);
    assert!(
        cloud.valid_count() > 160 * 120 / 4,
        "{} returns",
        cloud.valid_count()
    );
    let base = *s.world().robot_base();
    let table_z_in_base = 0.8 - base.translation.z;
    // Every point lies on some surface: without noise, table points are exactly on its top.
    let table_rgb = [191u8, 179, 153];
    let on_table: Vec<_> = cloud
        .points
        .iter()
        .zip(&cloud.colors)
        .filter(|(_, c)| **c == table_rgb)
        .collect();
    assert!(on_table.len() > 1000);
    for (p, _) in &on_table {
        // Points seen on the top face (not its front and side faces) are exactly on it.
        let world_x = f64::from(p[0]) + base.translation.x;
        let world_y = f64::from(p[1]) + base.translation.y;
        if world_x.abs() < 0.39 && world_y.abs() < 0.39 {
            assert!(
                (f64::from(p[2]) - table_z_in_base).abs() < 1e-4,
                "table point at z {}",
                p[2]
            );
        } else {
            assert!(f64::from(p[2]) < table_z_in_base + 1e-4);
        }
    }
    // Each cube is seen, in its colour, near its true position.
    for o in s.objects(false) {
        let rgb = o.rgba.map(|v| (v * 255.0).round() as u8);
        let pts: Vec<_> = cloud
            .points
            .iter()
            .zip(&cloud.colors)
            .filter(|(_, c)| c[..] == rgb[..3])
            .map(|(p, _)| nalgebra::Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
            .collect();
        assert!(pts.len() > 5, "{} seen by {} points", o.name, pts.len());
        let mean = pts.iter().sum::<nalgebra::Vector3<f64>>() / pts.len() as f64;
        let d = (mean - o.pose_in_base.translation.vector).norm();
        assert!(d < 0.03, "{}: cloud centre {d} m from the object", o.name);
    }
}

#[test]
fn depth_noise_follows_the_model_and_is_seeded() {
    let cfg = small_cloud_config();
    let s = Simulator::builtin(cfg.clone(), "stack_three", 4, NoiseLevel::None).unwrap();
    let noisy = s.render_front_cloud();
    let bits = |c: &sim_robot::render::PointCloud| -> Vec<u32> {
        c.points.iter().flatten().map(|v| v.to_bits()).collect()
    };
    assert!(
        bits(&noisy) == bits(&s.render_front_cloud()),
        "same step, same noise"
    );
    let mut exact_cfg = cfg;
    exact_cfg.depth_noise.enabled = false;
    let e = Simulator::builtin(exact_cfg, "stack_three", 4, NoiseLevel::None).unwrap();
    let exact = e.render_front_cloud();
    // Depth error along the optical axis, relative to the model's sigma.
    let cam = s.config().front_cloud_camera.world_pose(s.world());
    let base = *s.world().robot_base();
    let to_cam = cam.inverse() * base;
    let model = DepthNoise::default();
    let mut z_scores = Vec::new();
    for (a, b) in noisy.points.iter().zip(&exact.points) {
        if !(a[0].is_finite() && b[0].is_finite()) {
            continue;
        }
        let pa = to_cam * nalgebra::Point3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]));
        let pb = to_cam * nalgebra::Point3::new(f64::from(b[0]), f64::from(b[1]), f64::from(b[2]));
        z_scores.push((pa.z - pb.z) / model.sigma_m(pb.z));
    }
    let n = z_scores.len() as f64;
    let mean = z_scores.iter().sum::<f64>() / n;
    let var = z_scores.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / n;
    assert!(
        mean.abs() < 0.05 && (var - 1.0).abs() < 0.1,
        "mean {mean}, var {var}"
    );
}

#[test]
fn images_are_84_by_84_rgb_and_the_wrist_camera_follows_the_hand() {
    let mut s = sim("stack_three", 4);
    let front = s.render_front_image();
    assert_eq!(
        (front.width, front.height, front.data.len()),
        (84, 84, 84 * 84 * 3)
    );
    let wrist = s.render_wrist_image();
    assert_eq!(wrist.data.len(), 84 * 84 * 3);
    // Moving the arm changes the wrist view, not the (fixed) front camera's pose.
    let mut q = *s.world().q_arm();
    q[0] += 0.5;
    move_joints(&mut s, &q, 100);
    assert_ne!(s.render_wrist_image(), wrist);
    assert_eq!(
        s.config().front_image_camera.world_pose(s.world()),
        sim_robot::sim::default_front_pose()
    );
    assert!(matches!(
        s.config().wrist_image_camera.mount,
        CameraMount::Hand(_)
    ));
    // The wrist camera at READY looks down at the table: most pixels are not background.
    let bg = [82u8, 87, 97];
    let not_bg = wrist.data.chunks(3).filter(|p| p != &bg).count();
    assert!(not_bg > 84 * 84 / 2, "{not_bg} pixels see something");
}

#[test]
fn ground_truth_noise_is_bounded_by_the_level_and_fixed_per_episode() {
    for level in [NoiseLevel::L1, NoiseLevel::L2] {
        let mut s = Simulator::builtin(SimConfig::default(), "square", 9, level).unwrap();
        let truth = s.objects(false);
        let noisy = s.objects(true);
        let mut any = false;
        for (t, n) in truth.iter().zip(&noisy) {
            let d = pose_distance(&t.pose_in_base, &n.pose_in_base);
            assert!(d.position_m <= level.position_m() + 1e-9, "{d:?}");
            assert!(d.angle_rad <= level.angle_rad() + 1e-6, "{d:?}");
            any |= d.position_m > 1e-4;
        }
        assert!(any);
        run(&mut s, 3);
        let again = s.objects(true);
        for (a, b) in noisy.iter().zip(&again) {
            assert!(pose_distance(&a.pose_in_base, &b.pose_in_base).position_m < 1e-3);
        }
    }
    let s = sim("square", 9);
    assert_eq!(s.objects(true), s.objects(false), "no noise at level NONE");
}

#[test]
fn reset_samples_the_task_regions_by_seed() {
    let mut s = sim("square", 1);
    let first = s.objects(false);
    let task = sim_robot::sim::load_task("square").unwrap();
    s.reset(task.clone(), 2, NoiseLevel::None).unwrap();
    let second = s.objects(false);
    assert_ne!(first, second);
    s.reset(task, 1, NoiseLevel::None).unwrap();
    assert_eq!(s.objects(false), first);
    assert_eq!(s.step_count(), 0);
    assert!(matches!(
        sim_robot::sim::load_task("nope"),
        Err(sim_robot::SimError::UnknownTask(_))
    ));
    // The nut is where the task's region says (world x in [-0.115, -0.11]).
    let nut = s.world().object_index("square_nut").unwrap();
    let x = s.world().object_pose(nut).translation.x;
    assert!((-0.115..=-0.11).contains(&x), "{x}");
}

/// Issue 15: the node renders its cameras on their own threads from a copy of the scene taken at
/// the step they are due (`Simulator::*_job`), so the control loop never waits for them. The
/// copy renders exactly what the world renders at that step, and keeps doing so while the world
/// steps on.
#[test]
fn camera_jobs_render_exactly_what_the_world_renders_at_their_step() {
    let mut s = Simulator::builtin(small_cloud_config(), "square", 5, NoiseLevel::None).unwrap();
    for _ in 0..3 {
        s.step();
    }
    let cloud = s.front_cloud_job();
    let front = s.front_image_job();
    let wrist = s.wrist_image_job();
    let (want_cloud, want_front, want_wrist) = (
        s.render_front_cloud(),
        s.render_front_image(),
        s.render_wrist_image(),
    );
    // The world moves on (the arm to another configuration) before the jobs are rendered.
    let mut q: Vec<f64> = s.joint_state().position[..7].to_vec();
    q[0] += 0.3;
    q[3] += 0.2;
    let _ = s.command_joint_positions(&q);
    for _ in 0..20 {
        s.step();
    }
    assert_ne!(
        s.render_wrist_image().data,
        want_wrist.data,
        "the hand moved"
    );
    let job_cloud = std::thread::spawn(move || cloud.render_cloud())
        .join()
        .unwrap();
    assert_eq!(job_cloud.width, want_cloud.width);
    assert_eq!(job_cloud.colors, want_cloud.colors);
    // NaN (no return) compares unequal: compare the bits.
    let bits = |c: &sim_robot::render::PointCloud| -> Vec<[u32; 3]> {
        c.points
            .iter()
            .map(|p| [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()])
            .collect()
    };
    assert_eq!(bits(&job_cloud), bits(&want_cloud));
    assert!(job_cloud.valid_count() > 0);
    assert_eq!(front.render_rgb().data, want_front.data);
    assert_eq!(wrist.render_rgb().data, want_wrist.data);
}
