//! Simulation speed: control steps per second for 1 and 6 robots (separate worlds, stepped in
//! turn on one thread) without rendering, the real-time factor at the control rate, and the
//! time to render the 640×480 point cloud and the 84×84 images. Prints a table and, last, one
//! JSON line. Asserts nothing.
//!
//! `cargo bench -p sim_robot --bench sim_bench` (optionally `-- --steps N`).

use std::time::Instant;

use sim_robot::{NoiseLevel, SimConfig, Simulator};

/// An episode-like command stream: the OSC moving the hand about, the gripper cycling.
fn drive(sims: &mut [Simulator], steps: usize) {
    for k in 0..steps {
        for s in sims.iter_mut() {
            let t = s.time_s();
            let phase = (k as f64 * 0.05).sin();
            let _ = s.command_twist(&[0.05 * phase, 0.03, -0.02 * phase, 0.0, 0.0, 0.1], t);
            if k % 40 == 0 {
                let _ = s.command_gripper(&[if k % 80 == 0 { 1.0 } else { -1.0 }]);
            }
            s.step();
        }
    }
}

fn make(task: &str, seed: u64) -> Simulator {
    let mut s = Simulator::builtin(SimConfig::default(), task, seed, NoiseLevel::None)
        .expect("shipped task");
    let to = |v: &str| vec![v.to_string()];
    s.switch_controllers(
        &to("osc_controller"),
        &to("joint_position_controller"),
        sim_robot::Strictness::Strict,
    )
    .expect("switch");
    s
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args
        .iter()
        .position(|a| a == "--steps")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(400);
    let rate_hz = SimConfig::default().control_rate_hz;
    let mut results = Vec::new();
    for task in ["stack_three", "square"] {
        for robots in [1usize, 6] {
            let mut sims: Vec<Simulator> = (0..robots).map(|i| make(task, i as u64)).collect();
            drive(&mut sims, 10);
            let t0 = Instant::now();
            drive(&mut sims, steps);
            let wall = t0.elapsed().as_secs_f64();
            let steps_per_s = (steps * robots) as f64 / wall;
            let rtf = steps_per_s / robots as f64 / rate_hz;
            println!(
                "{task:12} {robots} robot(s): {steps_per_s:8.0} control steps/s in all, real-time factor per robot {rtf:6.1}"
            );
            results.push(format!(
                "{{\"task\":\"{task}\",\"robots\":{robots},\"steps_per_s\":{steps_per_s:.1},\"rtf_per_robot\":{rtf:.2}}}"
            ));
        }
    }
    let s = make("square", 0);
    let mut cloud_ms = Vec::new();
    let mut image_ms = Vec::new();
    let mut valid = 0;
    for _ in 0..5 {
        let t0 = Instant::now();
        let c = s.render_front_cloud();
        cloud_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        valid = c.valid_count();
        let t0 = Instant::now();
        let _ = s.render_front_image();
        let _ = s.render_wrist_image();
        image_ms.push(t0.elapsed().as_secs_f64() * 1e3 / 2.0);
    }
    let cloud = median(cloud_ms);
    let image = median(image_ms);
    println!(
        "640x480 cloud: {cloud:.1} ms (median of 5, {valid} returns); 84x84 image: {image:.2} ms"
    );
    println!(
        "{{\"sim\":[{}],\"cloud_640x480_ms\":{cloud:.2},\"cloud_returns\":{valid},\"image_84x84_ms\":{image:.3},\"control_rate_hz\":{rate_hz},\"substeps\":{}}}",
        results.join(","),
        SimConfig::default().substeps
    );
}
