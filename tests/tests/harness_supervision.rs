//! The harness as a process supervisor, with the nodes that need no planner or gate
//! (`sim_robot`, `fleet_queue`): it starts them as `ros2 run` would, reports a node that dies,
//! restarts it with `--respawn`, ends the run when a shared node dies, stops everything on
//! Ctrl-C, and leaves nothing behind even when it is killed itself. Options are checked before
//! anything starts.
//!
//! Each test moves its thread into a private network namespace with only loopback (which needs
//! root, as `scripts/netns-run` does) before it starts the harness; the harness's nodes live in
//! it too. Needs `sim_robot` and `fleet_queue` built beside the harness (`cargo nextest run
//! --workspace` builds them; alone: `cargo build -p sim_robot -p fleet_queue`). Run:
//! `scripts/netns-run cargo nextest run -p tests --test harness_supervision`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use tests::process::NodeProcess;

/// The longest any single wait may take.
const STEP: Duration = Duration::from_secs(30);

fn harness() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_harness"))
}

/// The directory with the node executables (beside the harness), checked.
fn bin_dir() -> PathBuf {
    tests::binaries::beside_harness(&harness(), &["sim_robot", "fleet_queue"])
}

fn out_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harness-test-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn start(test: &str, extra: &[&str]) -> (NodeProcess, PathBuf) {
    let out = out_dir(test);
    let bins = bin_dir();
    let mut args = vec![
        "--up",
        "--only",
        "sim_robot,fleet_queue",
        "--robots",
        "2",
        "--startup-timeout-s",
        "25",
    ];
    args.extend_from_slice(extra);
    let out_s = out.display().to_string();
    let bins_s = bins.display().to_string();
    args.extend_from_slice(&["--out", &out_s, "--bin-dir", &bins_s]);
    (NodeProcess::spawn("harness", &harness(), &args, &[]), out)
}

/// The pid the harness printed for `node` (`started robot_1/sim_robot (pid 123)`), the last one.
fn pid_of(stderr: &str, node: &str) -> Pid {
    let pid = stderr
        .lines()
        .rev()
        .find_map(|l| {
            let rest = l
                .strip_prefix(&format!("harness: started {node} (pid "))
                .or_else(|| l.strip_prefix(&format!("harness: restarted {node} (pid ")))?;
            rest.split(')').next()?.parse::<i32>().ok()
        })
        .unwrap_or_else(|| panic!("no pid for {node} in:\n{stderr}"));
    Pid::from_raw(pid)
}

/// Whether `pid` is a live process (not gone, not a zombie waiting for its reaper).
fn alive(pid: Pid) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            // "pid (comm) S ..." — the state follows the last ')'.
            let state = stat
                .rsplit_once(')')
                .and_then(|(_, rest)| rest.split_whitespace().next())
                .unwrap_or("?");
            state != "Z" && state != "X"
        }
        Err(_) => false,
    }
}

fn wait_gone(pids: &[Pid], what: &str) {
    let t0 = Instant::now();
    while pids.iter().any(|p| alive(*p)) {
        assert!(
            t0.elapsed() < STEP,
            "{what}: still running: {:?}",
            pids.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

const NODES: [&str; 3] = ["fleet_queue", "robot_0/sim_robot", "robot_1/sim_robot"];

#[test]
fn bad_options_and_missing_executables_are_refused_before_anything_starts() {
    let cases: [(&[&str], &str); 4] = [
        (&["--robots", "0"], "must be in 1..=64"),
        (&["--mode", "fast"], "one of hitl, conventional, policy"),
        (&["--only", "gate"], "unknown role `gate`"),
        (
            &["--bin-dir", "/nonexistent-dir"],
            "missing executables (the harness builds nothing)",
        ),
    ];
    for (args, needle) in cases {
        let p = NodeProcess::spawn("harness", &harness(), args, &[]);
        let f = p.finish(STEP);
        assert_eq!(f.status.code(), Some(2), "{args:?}: {}", f.stderr);
        assert!(f.stderr.contains(needle), "{args:?}: {}", f.stderr);
        assert!(!f.stderr.contains("started"), "{args:?}: {}", f.stderr);
    }
    let help = NodeProcess::spawn("harness", &harness(), &["--help"], &[]).finish(STEP);
    assert!(help.status.success());
    assert!(help.stdout.iter().any(|l| l.contains("--episodes E")));
}

#[test]
fn ctrl_c_stops_every_node_and_a_crashed_robot_node_is_reported_and_restarted() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    let (mut h, out) = start("respawn", &["--respawn"]);
    h.wait_for_stderr("supervising (--up)", STEP);
    let stderr = h.stderr();
    let pids: Vec<Pid> = NODES.iter().map(|n| pid_of(&stderr, n)).collect();
    // Started as ros2 run would, with a log each.
    assert!(
        stderr.contains("sim_robot --ros-args -r __ns:=/robot_1 -p task:=square -p seed:=1"),
        "{stderr}"
    );
    assert!(Path::new(&out).join("logs/robot_1_sim_robot.log").is_file());

    // A robot's simulator dies: reported with its status, and restarted.
    kill(pids[2], Signal::SIGKILL).unwrap();
    h.wait_for_stderr(
        "robot_1/sim_robot exited during the run (killed by SIGKILL)",
        STEP,
    );
    h.wait_for_stderr("restarted robot_1/sim_robot (pid", STEP);
    let restarted = pid_of(&h.stderr(), "robot_1/sim_robot");
    assert_ne!(restarted, pids[2]);
    assert!(alive(restarted));

    // Ctrl-C: every node stops, nothing is left.
    kill(h_pid(&h), Signal::SIGINT).unwrap();
    let f = h.finish(STEP);
    assert!(f.status.success(), "{}: {}", f.status, f.stderr);
    assert!(!f.stderr.contains("needed SIGKILL"), "{}", f.stderr);
    wait_gone(&[pids[0], pids[1], restarted], "after Ctrl-C");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn a_dead_shared_node_ends_the_run_and_a_killed_harness_leaves_nothing_behind() {
    tests::netns::enter_private_namespace().expect("a private network namespace");
    // Without --respawn, the fleet queue's death ends the run with status 1.
    let (mut h, out) = start("fatal", &[]);
    h.wait_for_stderr("all 3 node(s) up", STEP);
    let stderr = h.stderr();
    let pids: Vec<Pid> = NODES.iter().map(|n| pid_of(&stderr, n)).collect();
    kill(pids[0], Signal::SIGKILL).unwrap();
    let f = h.finish(STEP);
    assert_eq!(f.status.code(), Some(1), "{}", f.stderr);
    assert!(
        f.stderr
            .contains("fleet_queue exited during the run (killed by SIGKILL)"),
        "{}",
        f.stderr
    );
    assert!(f.stderr.contains("cannot go on without it"), "{}", f.stderr);
    wait_gone(&pids, "after the fatal exit");
    let _ = std::fs::remove_dir_all(out);

    // The harness itself is killed (no chance to clean up): the parent-death signal takes
    // every node with it.
    let (mut h, out) = start("killed", &[]);
    h.wait_for_stderr("all 3 node(s) up", STEP);
    let stderr = h.stderr();
    let pids: Vec<Pid> = NODES.iter().map(|n| pid_of(&stderr, n)).collect();
    kill(h_pid(&h), Signal::SIGKILL).unwrap();
    let f = h.finish(STEP);
    assert_eq!(f.status.code(), None, "killed by a signal");
    wait_gone(&pids, "after the harness was killed");
    let _ = std::fs::remove_dir_all(out);
}

/// The harness's own pid, from its `harness: pid N, output in DIR` line.
fn h_pid(h: &NodeProcess) -> Pid {
    let stderr = h.stderr();
    let pid = stderr
        .lines()
        .find_map(|l| {
            l.strip_prefix("harness: pid ")?
                .split(',')
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no harness pid line in:\n{stderr}"));
    Pid::from_raw(pid)
}
