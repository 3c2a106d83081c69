//! Latency of the `teleop_gate` node on loopback, in a private network namespace, against the
//! real `sim_robot` node and the in-test peer of `tests/common` (fake planner and fleet queue
//! that grants at once, operator):
//!
//! - **TAMP → human switch**: from the TAMP segment's END to the HUMAN segment's START, and to
//!   the first command on `osc_controller/delta_twist_cmds` (the gate's zero twist after the
//!   switch), as the peer receives them. This includes the `/fleet/enqueue` round trip.
//! - **twist in → OSC command out**: from the operator publishing on `teleop/delta_twist_cmds`
//!   to the peer receiving the gate's command on `osc_controller/delta_twist_cmds` (each twist
//!   carries a unique marker in `angular.z`).
//!
//! Each cycle is one planned move (0.2 s) and one human segment ended by `segment_done`, in one
//! long episode. Run (root, for the namespace):
//!
//! ```text
//! cargo build --release -p sim_robot
//! scripts/netns-run cargo bench -p teleop_gate --bench gate_latency [-- --cycles 30]
//! ```
//!
//! The last line of the output is one JSON object.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::{Duration, Instant};

use common::{goal, Peer, PlanReply, STEP};
use hitl_tamp_msgs::action::RunEpisodeGoal;
use hitl_tamp_msgs::msg;
use tests::process::NodeProcess;

const ROBOT: &str = "robot_0";
const TWISTS_PER_CYCLE: usize = 20;

fn percentile_ms(samples: &[Duration], q: f64) -> f64 {
    let mut v: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i]
}

fn stats(samples: &[Duration]) -> String {
    format!(
        "{{\"samples\": {}, \"median_ms\": {:.3}, \"p99_ms\": {:.3}, \"max_ms\": {:.3}}}",
        samples.len(),
        percentile_ms(samples, 0.5),
        percentile_ms(samples, 0.99),
        percentile_ms(samples, 1.0)
    )
}

fn main() {
    let mut cycles = 30usize;
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--cycles") {
        cycles = args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .expect("--cycles N");
    }
    tests::netns::enter_private_namespace().expect("a private network namespace (run as root)");
    let ns = format!("__ns:=/{ROBOT}");
    let sim = NodeProcess::spawn(
        "sim_robot",
        &common::sim_bin(),
        &[
            "--ros-args",
            "-r",
            &ns,
            "-p",
            "task:=square",
            "-p",
            "front_image_rate_hz:=0.0",
            "-p",
            "wrist_image_rate_hz:=0.0",
            "-p",
            "front_points_rate_hz:=0.0",
        ],
        &[],
    );
    let gate = NodeProcess::spawn(
        "teleop_gate",
        &common::gate_bin(),
        &["--ros-args", "-r", &ns, "-p", "max_plans:=1000"],
        &[],
    );
    let mut peer = Peer::new(ROBOT);
    peer.poll = Duration::from_micros(100);
    peer.grant_on_enqueue = true;
    peer.plan_replies = (0..=cycles)
        .map(|i| PlanReply::MoveThenAttach {
            delta_rad: if i % 2 == 0 { 0.05 } else { -0.05 },
            duration_s: 0.2,
        })
        .collect();
    peer.wait_until("an IDLE heartbeat", STEP, |p| {
        p.phase() == Some(msg::RobotStatus::IDLE)
    });
    let id = peer.send_goal(goal("square", RunEpisodeGoal::HUMAN, 3600.0));
    let (cpu0_s, wall0) = (cpu_s(gate.pid()), Instant::now());

    let mut switch_segment = Vec::new();
    let mut switch_osc = Vec::new();
    let mut twist = Vec::new();
    let mut lost = 0usize;
    let mut marker = 0u64;
    for cycle in 0..cycles {
        // Wait for this cycle's HUMAN START; find the TAMP END before it.
        let seen = peer.segment_log.len();
        peer.wait_until("a HUMAN segment", STEP, |p| {
            p.segment_log[seen..]
                .iter()
                .any(|(_, s)| s.kind == msg::Segment::HUMAN && s.event == msg::Segment::START)
        });
        let log = &peer.segment_log;
        let (human_at, _) = log[seen..]
            .iter()
            .find(|(_, s)| s.kind == msg::Segment::HUMAN && s.event == msg::Segment::START)
            .expect("found above");
        let (tamp_end_at, _) = log
            .iter()
            .rev()
            .find(|(_, s)| s.kind == msg::Segment::TAMP && s.event == msg::Segment::END)
            .expect("a TAMP segment before the human one");
        let (tamp_end_at, human_at) = (*tamp_end_at, *human_at);
        switch_segment.push(human_at.saturating_duration_since(tamp_end_at));
        peer.wait_until("the first OSC command of the segment", STEP, |p| {
            p.osc_cmds.iter().any(|(at, _)| *at >= tamp_end_at)
        });
        let first_osc = peer
            .osc_cmds
            .iter()
            .find(|(at, _)| *at >= tamp_end_at)
            .expect("waited for")
            .0;
        switch_osc.push(first_osc.saturating_duration_since(tamp_end_at));

        // Twists with unique markers, 10 ms apart.
        let mut sent = Vec::new();
        for _ in 0..TWISTS_PER_CYCLE {
            marker += 1;
            let z = marker as f64 * 1e-6;
            peer.operator_twist([0.0; 3], [0.0, 0.0, z]);
            sent.push((z, Instant::now()));
            peer.pump_for(Duration::from_millis(10), Duration::from_secs(1), |_| {});
        }
        // Late ones (load spikes) still count if they come within 200 ms.
        peer.pump_for(Duration::from_millis(200), Duration::from_secs(1), |_| {});
        for (z, at) in sent {
            match peer.osc_cmds.iter().find(|(_, m)| m.twist.angular.z == z) {
                Some((got, _)) => twist.push(got.saturating_duration_since(at)),
                None => lost += 1,
            }
        }
        peer.segment_done();
        if cycle % 10 == 9 {
            eprintln!("progress: {} of {cycles} cycles", cycle + 1);
        }
    }
    let gate_cpu = (cpu_s(gate.pid()) - cpu0_s) / wall0.elapsed().as_secs_f64();
    peer.cancel(id);
    let _ = peer.result(id, STEP);
    for p in [&gate, &sim] {
        p.terminate();
    }
    drop((gate.finish(STEP), sim.finish(STEP)));

    println!(
        "TAMP -> human switch (TAMP END -> HUMAN START): median {:.2} ms, p99 {:.2} ms",
        percentile_ms(&switch_segment, 0.5),
        percentile_ms(&switch_segment, 0.99)
    );
    println!(
        "TAMP -> human switch (TAMP END -> first OSC command): median {:.2} ms, p99 {:.2} ms",
        percentile_ms(&switch_osc, 0.5),
        percentile_ms(&switch_osc, 0.99)
    );
    println!(
        "teleop twist -> osc_controller command: median {:.3} ms, p99 {:.3} ms over {} twists ({lost} not seen within 200 ms)",
        percentile_ms(&twist, 0.5),
        percentile_ms(&twist, 0.99),
        twist.len()
    );
    println!(
        "teleop_gate CPU: {:.1} % of a core over the cycles (TAMP motion and streaming)",
        100.0 * gate_cpu
    );
    println!(
        "{{\"bench\": \"teleop_gate_latency\", \"cycles\": {cycles}, \"tamp_end_to_human_start\": {}, \"tamp_end_to_first_osc_command\": {}, \"twist_to_osc_command\": {}, \"twists_not_seen_within_200ms\": {lost}, \"gate_cpu_fraction\": {gate_cpu:.4}}}",
        stats(&switch_segment),
        stats(&switch_osc),
        stats(&twist)
    );
}

/// CPU seconds (user + system) the process `pid` has used, from `/proc/PID/stat`.
fn cpu_s(pid: impl std::fmt::Display) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command (which is in parentheses and may hold spaces): utime and stime
    // are the 12th and 13th.
    let after = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let f: Vec<f64> = after
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse().ok())
        .collect();
    // Clock ticks: 100 per second on Linux.
    f.iter().sum::<f64>() / 100.0
}
