//! The `fleet_queue` node over DDS, with two fake robots (gates) and a fake operator in one peer.
//!
//! The test moves its thread into a private network namespace with only loopback (the `tests`
//! package's `netns::enter_private_namespace`, which needs root, as `scripts/netns-run` does)
//! before it starts the node process or opens a participant; it never touches a real network.
//! Every wait has a deadline. Run: `scripts/netns-run cargo nextest run -p fleet_queue`.
#![cfg(feature = "node")]

mod common;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::{spawn_queue, tagged_twist, Peer, STEP};
use hitl_tamp_msgs::msg::RobotStatus;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::TwistStamped;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::std_msgs::msg as std_msgs;

/// Drains `sub`, returning the `linear.x` tags and stamps seen.
fn drain_twists(sub: &ros2_client::Subscription<TwistStamped>) -> Vec<(f64, i32)> {
    let mut seen = Vec::new();
    while let Ok(Some((m, _))) = sub.take() {
        seen.push((m.twist.linear.x, m.header.stamp.sec));
    }
    seen
}

#[test]
fn two_robots_are_served_in_fifo_order_input_reaches_only_the_active_one_and_lost_robots_are_dropped(
) {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_fleet_queue"));
    // A short timeout keeps the test short; the default (1 s) is the same code path.
    let queue = spawn_queue(&bin, &["-p", "heartbeat_timeout_s:=0.5"]);
    let mut peer = Peer::new();
    let r0 = peer.robot("robot_0");
    let r1 = peer.robot("robot_1");

    // The gates' heartbeats at 5 Hz, from a thread; a robot leaves `beating` when its heartbeat
    // should stop, and its phase there is what it reports.
    let beating = Mutex::new(vec![
        ("robot_0".to_owned(), RobotStatus::TAMP),
        ("robot_1".to_owned(), RobotStatus::TAMP),
    ]);
    let done = AtomicBool::new(false);
    // Stops the heartbeat thread however the scope's body ends: on a failed assertion too,
    // or `thread::scope` would wait forever for the thread and the test would hang instead of
    // reporting the failure (regression: a failure showed as a 300 s nextest kill).
    struct StopOnDrop<'a>(&'a AtomicBool);
    impl Drop for StopOnDrop<'_> {
        fn drop(&mut self) {
            self.0.store(true, Ordering::SeqCst);
        }
    }
    std::thread::scope(|scope| {
        let _stop = StopOnDrop(&done);
        scope.spawn(|| {
            while !done.load(Ordering::SeqCst) {
                let now: Vec<_> = beating.lock().unwrap().clone();
                for (robot, phase) in &now {
                    peer.beat(robot, *phase);
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        });
        let set_phase = |robot: &str, phase: Option<u8>| {
            let mut b = beating.lock().unwrap();
            b.retain(|(r, _)| r != robot);
            if let Some(p) = phase {
                b.push((robot.to_owned(), p));
            }
        };

        // Both robots are known from their heartbeats; nobody holds the operator.
        let s = peer.status_where("both robots", STEP, |s| s.robots.len() == 2);
        assert!(s.active_robot.is_empty() && s.queue.is_empty(), "{s:#?}");
        assert_eq!(s.robots[0].robot, "robot_0");
        assert_eq!(s.robots[0].phase, RobotStatus::TAMP);

        // Bad requests get clear answers (and prove the service path works both ways).
        peer.wait_for_services();
        let r = peer.release_idempotent("robot_9");
        assert!(!r.released && r.message.contains("unknown"), "{r:?}");
        let r = peer.call_release("robot_0", true);
        assert!(
            !r.released && r.message.contains("neither active nor queued"),
            "{r:?}"
        );
        let e = peer.call_enqueue("", "attach");
        assert!(!e.accepted && e.message.contains("empty"), "{e:?}");
        let e = peer.call_enqueue("robot_0", "");
        assert!(
            !e.accepted && e.message.contains("action name is empty"),
            "{e:?}"
        );
        let e = peer.call_enqueue("robot 0", "attach");
        assert!(
            !e.accepted && e.message.contains("not a namespace"),
            "{e:?}"
        );
        // Input with nobody active goes nowhere (and crashes nothing).
        peer.op_twist.publish(tagged_twist(-1.0, 1)).unwrap();

        // FIFO: robot_0 first gets the operator, robot_1 waits behind it.
        let e0 = peer.call_enqueue("robot_0", "attach");
        assert!(e0.accepted && e0.queue_position == 0, "{e0:?}");
        set_phase("robot_0", Some(RobotStatus::HUMAN));
        let e1 = peer.call_enqueue("robot_1", "attach");
        assert!(e1.accepted && e1.queue_position == 1, "{e1:?}");
        set_phase("robot_1", Some(RobotStatus::WAITING_FOR_OPERATOR));
        let again = peer.call_enqueue("robot_1", "attach");
        assert!(
            !again.accepted && again.message.contains("already queued"),
            "{again:?}"
        );
        let s = peer.status_where("robot_0 active, robot_1 queued", STEP, |s| {
            s.active_robot == "robot_0" && s.queue == ["robot_1"]
        });
        assert_eq!(s.robots[0].phase, RobotStatus::HUMAN);
        assert_eq!(s.robots[0].needed_action, "attach");
        assert_eq!(s.robots[1].phase, RobotStatus::WAITING_FOR_OPERATOR);

        // Operator input reaches robot_0, unchanged (stamp included), and nothing else.
        let t0 = Instant::now();
        let mut to_r0 = Vec::new();
        while to_r0.is_empty() && t0.elapsed() < STEP {
            peer.op_twist.publish(tagged_twist(0.5, 100)).unwrap();
            std::thread::sleep(Duration::from_millis(20));
            to_r0 = drain_twists(&r0.twist);
        }
        assert!(!to_r0.is_empty(), "robot_0 got no twist");
        peer.op_gripper
            .publish(std_msgs::Float64MultiArray {
                data: vec![0.75],
                ..Default::default()
            })
            .unwrap();
        peer.op_done.publish(std_msgs::Empty::default()).unwrap();
        let t0 = Instant::now();
        let (mut grip, mut done_seen) = (None, false);
        while (grip.is_none() || !done_seen) && t0.elapsed() < STEP {
            if let Ok(Some((m, _))) = r0.gripper.take() {
                grip = Some(m.data);
            }
            done_seen |= matches!(r0.done.take(), Ok(Some(_)));
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(grip, Some(vec![0.75]));
        assert!(done_seen, "robot_0 got no segment_done");

        // Release hands the operator to robot_1, and input follows.
        let r = peer.call_release("robot_0", true);
        assert!(
            r.released && r.message.contains("robot_1 has the operator"),
            "{r:?}"
        );
        set_phase("robot_0", Some(RobotStatus::TAMP));
        set_phase("robot_1", Some(RobotStatus::HUMAN));
        let s = peer.status_where("robot_1 active", STEP, |s| s.active_robot == "robot_1");
        assert!(s.queue.is_empty());
        assert_eq!(s.demos_completed, 1);
        assert!(s.operator_busy_s > 0.0 && s.operator_idle_s > 0.0, "{s:#?}");
        let t0 = Instant::now();
        let mut to_r1 = Vec::new();
        while to_r1.is_empty() && t0.elapsed() < STEP {
            peer.op_twist.publish(tagged_twist(0.25, 200)).unwrap();
            std::thread::sleep(Duration::from_millis(20));
            to_r1 = drain_twists(&r1.twist);
        }
        to_r0.extend(drain_twists(&r0.twist));
        // The twist sent while nobody was active may reach the queue after the enqueue call
        // (a topic and a service are separate readers, with no order between them), so robot_0
        // may get it, but only first: one writer's samples arrive in order. Anything else, or
        // anything after the release, is input not meant for robot_0 (regression: the test
        // failed on `[(-1.0, 1), (0.5, 100)]`, a correct routing).
        let own = match to_r0.first() {
            Some(&(-1.0, 1)) => &to_r0[1..],
            _ => &to_r0[..],
        };
        assert!(
            !own.is_empty() && own.iter().all(|&m| m == (0.5, 100)),
            "robot_0 got input not meant for it: {to_r0:?}"
        );
        assert!(
            to_r1.iter().all(|&m| m == (0.25, 200)),
            "robot_1 got input not meant for it: {to_r1:?}"
        );
        assert!(matches!(r1.gripper.take(), Ok(None)));

        // robot_0 asks again and waits behind robot_1; robot_1's heartbeat stops while it is
        // active: it is dropped within 1 s and robot_0 is served.
        let e0 = peer.call_enqueue("robot_0", "attach");
        assert!(e0.accepted && e0.queue_position == 1, "{e0:?}");
        set_phase("robot_0", Some(RobotStatus::WAITING_FOR_OPERATOR));
        set_phase("robot_1", None);
        let silent = Instant::now();
        let s = peer.status_where("robot_1 dropped, robot_0 served", STEP, |s| {
            s.active_robot == "robot_0"
        });
        let dropped_after = silent.elapsed();
        assert!(
            dropped_after < Duration::from_secs(1),
            "robot_1 dropped only after {dropped_after:?}"
        );
        assert_eq!(s.dropped_robots.len(), 1, "{:?}", s.dropped_robots);
        assert!(
            s.dropped_robots[0].starts_with("robot_1: no heartbeat for 0.5 s")
                && s.dropped_robots[0].contains("operator moved to robot_0"),
            "{:?}",
            s.dropped_robots
        );
        assert_eq!(s.robots[1].phase, RobotStatus::LOST);
        // A dropped robot cannot release.
        let r = peer.call_release("robot_1", true);
        assert!(!r.released, "{r:?}");

        // robot_0's gate reports its robot LOST: dropped at once, the operator is idle.
        set_phase("robot_0", Some(RobotStatus::LOST));
        let s = peer.status_where("robot_0 dropped", STEP, |s| s.dropped_robots.len() == 2);
        assert!(s.active_robot.is_empty());
        assert!(
            s.dropped_robots[1].starts_with("robot_0: its gate reports the robot lost"),
            "{:?}",
            s.dropped_robots
        );
        done.store(true, Ordering::SeqCst);
    });

    // Still alive after all that, and it stops cleanly.
    queue.terminate();
    let finished = queue.finish(STEP);
    assert!(
        finished.status.success(),
        "fleet_queue exited with {}: {}",
        finished.status,
        finished.stderr
    );
    assert!(!finished.stderr.contains("panicked"), "{}", finished.stderr);
}
