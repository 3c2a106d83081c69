//! Latency of the `fleet_queue` node on loopback, printed as figures (no assertions):
//!
//! - routing: an operator twist on `/operator/delta_twist_cmds` → the same message on
//!   `/<active>/teleop/delta_twist_cmds` (ping-pong, one message in flight);
//! - hand-off: a `/fleet/release` request of the active robot sent → the next robot named
//!   `active_robot` in `/fleet/status` (the grant a gate waits for).
//!
//! Opens DDS: run inside the project's namespace,
//! `scripts/netns-run cargo bench -p fleet_queue --bench queue_latency [-- --samples N]`.
//! The last line is one JSON object.

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use common::{spawn_queue, tagged_twist, Peer, STEP};
use hitl_tamp_msgs::msg::RobotStatus;

fn percentile_ms(sorted_s: &[f64], q: f64) -> f64 {
    let rank = (q * sorted_s.len() as f64).ceil() as usize;
    sorted_s[rank.clamp(1, sorted_s.len()) - 1] * 1e3
}

fn summary(samples_s: &mut [f64]) -> serde_json::Value {
    samples_s.sort_by(f64::total_cmp);
    serde_json::json!({
        "n": samples_s.len(),
        "median_ms": percentile_ms(samples_s, 0.5),
        "p99_ms": percentile_ms(samples_s, 0.99),
        "max_ms": samples_s.last().map_or(0.0, |s| s * 1e3),
    })
}

fn block_with_timeout<T>(fut: impl std::future::Future<Output = T>, t: Duration) -> Option<T> {
    smol::block_on(smol::future::or(async { Some(fut.await) }, async {
        smol::Timer::after(t).await;
        None
    }))
}

fn main() -> Result<()> {
    let mut samples = 1000_usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--samples" => {
                samples = args
                    .next()
                    .context("--samples needs a value")?
                    .parse()
                    .context("--samples N")?;
            }
            // cargo bench passes --bench to every bench binary.
            "--bench" => {}
            "--help" | "-h" => {
                println!("queue_latency [--samples N]   (inside scripts/netns-run)");
                return Ok(());
            }
            other => bail!("unknown argument {other}"),
        }
    }
    tests::netns::enter_private_namespace().context("a private network namespace")?;
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_fleet_queue"));
    // Long timeout: the bench sends heartbeats only between measurements.
    let queue = spawn_queue(&bin, &["-p", "heartbeat_timeout_s:=30.0"]);
    let mut peer = Peer::new();
    let r0 = peer.robot("robot_0");
    let r1 = peer.robot("robot_1");
    // Heartbeats until the queue knows both robots (the first ones may precede discovery).
    let t0 = Instant::now();
    loop {
        peer.beat("robot_0", RobotStatus::TAMP);
        peer.beat("robot_1", RobotStatus::TAMP);
        let known = std::iter::from_fn(|| peer.status.take().ok().flatten())
            .any(|(s, _)| s.robots.len() == 2);
        if known {
            break;
        }
        if t0.elapsed() > STEP {
            bail!("the queue never listed both robots");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    peer.wait_for_services();
    peer.release_idempotent("robot_9");

    // Routing latency.
    let e = peer.call_enqueue("robot_0", "attach");
    assert!(e.accepted && e.queue_position == 0, "{e:?}");
    let t0 = Instant::now();
    while r0.twist.take().ok().flatten().is_none() {
        if t0.elapsed() > STEP {
            bail!("robot_0 got no routed twist within {STEP:?}");
        }
        peer.op_twist.publish(tagged_twist(0.0, 0))?;
        std::thread::sleep(Duration::from_millis(20));
    }
    while r0.twist.take().ok().flatten().is_some() {}
    let mut route_s = Vec::with_capacity(samples);
    for i in 0..samples + 50 {
        let tag = i as f64 + 1.0;
        let sent = Instant::now();
        peer.op_twist.publish(tagged_twist(tag, 0))?;
        loop {
            let got = block_with_timeout(r0.twist.async_take(), STEP)
                .context("a routed twist within the step")??;
            if got.0.twist.linear.x == tag {
                break;
            }
        }
        if i >= 50 {
            route_s.push(sent.elapsed().as_secs_f64());
        }
    }

    // Hand-off latency: robot_0 active, robot_1 waiting; release the active one, time until the
    // status names the other, then re-enqueue the released one behind it.
    let e = peer.call_enqueue("robot_1", "attach");
    assert!(e.accepted && e.queue_position == 1, "{e:?}");
    let handoffs = (samples / 5).max(20);
    let mut handoff_s = Vec::with_capacity(handoffs);
    let (mut active, mut waiting) = ("robot_0", "robot_1");
    for _ in 0..handoffs {
        while peer.status.take().ok().flatten().is_some() {}
        let sent = Instant::now();
        let id = peer
            .release
            .send_request(hitl_tamp_msgs::srv::ReleaseRobotRequest {
                robot: active.to_owned(),
                demo_completed: true,
            })?;
        peer.status_where("the hand-off", STEP, |s| s.active_robot == waiting);
        handoff_s.push(sent.elapsed().as_secs_f64());
        let resp = loop {
            match peer.release.receive_response() {
                Ok(Some((rid, resp))) if rid == id => break resp,
                _ if sent.elapsed() > STEP => bail!("no release response"),
                _ => std::thread::sleep(Duration::from_millis(1)),
            }
        };
        assert!(resp.released, "{resp:?}");
        peer.beat(active, RobotStatus::TAMP);
        let e = peer.call_enqueue(active, "attach");
        assert!(e.accepted && e.queue_position == 1, "{e:?}");
        std::mem::swap(&mut active, &mut waiting);
    }
    drop(r1);
    queue.terminate();
    let finished = queue.finish(STEP);
    if !finished.status.success() {
        bail!(
            "fleet_queue exited with {}: {}",
            finished.status,
            finished.stderr
        );
    }
    let route = summary(&mut route_s);
    let handoff = summary(&mut handoff_s);
    println!(
        "operator twist → /robot_0/teleop/delta_twist_cmds: median {:.3} ms, p99 {:.3} ms ({} samples)",
        route["median_ms"].as_f64().unwrap_or(0.0),
        route["p99_ms"].as_f64().unwrap_or(0.0),
        route_s.len()
    );
    println!(
        "release → next robot active in /fleet/status: median {:.3} ms, p99 {:.3} ms ({} samples)",
        handoff["median_ms"].as_f64().unwrap_or(0.0),
        handoff["p99_ms"].as_f64().unwrap_or(0.0),
        handoff_s.len()
    );
    println!(
        "{}",
        serde_json::json!({"operator_twist_to_teleop": route, "release_to_grant": handoff})
    );
    Ok(())
}
