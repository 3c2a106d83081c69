//! The `motion_bench` binary: output lines, summary, `--emit-paths` paths re-checked with the
//! library, and clear failures on bad input. No DDS, no network.

use std::process::Command;

use serde_json::Value;
use tamp_planner::motion::problems::{build_world, parse_problems};
use tamp_planner::motion::space::{path_valid, ArmConfig};
use tamp_planner::motion::{PandaMotion, BENCH_FINGER_OPENING_M};

fn problems(name: &str) -> String {
    format!("{}/problems/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn run(args: &[&str]) -> (i32, Vec<Value>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_motion_bench"))
        .args(args)
        .output()
        .expect("motion_bench runs");
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
        .collect();
    (
        out.status.code().unwrap_or(-1),
        lines,
        String::from_utf8(out.stderr).unwrap(),
    )
}

#[test]
fn edge_cases_are_reported_line_by_line_with_a_summary_last() {
    let (code, lines, err) = run(&[&problems("edge_cases.json"), "--timeout-ms", "150"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(lines.len(), 5);
    let kinds: Vec<&str> = lines[..4]
        .iter()
        .map(|l| l["error"].as_str().unwrap_or(""))
        .collect();
    assert_eq!(
        kinds,
        [
            "start_in_collision",
            "goals_in_collision",
            "start_malformed",
            "not_solved"
        ]
    );
    for l in &lines[..4] {
        assert_eq!(l["set"], "edge");
        assert_eq!(l["solved"], false);
        assert!(l["path_length"].is_null());
        assert!(l["plan_us"].as_f64().unwrap() >= 0.0);
    }
    // The unreachable problem used its budget (and not much more).
    let t = lines[3]["plan_us"].as_f64().unwrap();
    assert!((150e3..1.5e6).contains(&t), "{t} us");
    let s = &lines[4];
    assert_eq!(s["summary"], true);
    let e = &s["sets"]["edge"];
    assert_eq!(e["problems"], 4);
    assert_eq!(e["valid"], 1);
    assert_eq!(e["solved"], 0);
    assert_eq!(e["solved_rate"], 0.0);
    assert_eq!(e["invalid_rejected"], 3);
    assert!(e["median_us"].is_null());
    assert_eq!(s["overall"]["problems"], 4);
}

#[test]
fn mbm_joint_limits_accept_a_start_beyond_the_datasheet_limits() {
    // Edge case 2 has joint 4 at 0.05 rad: outside the datasheet (URDF) limit −0.0698 rad,
    // inside MotionBenchMaker's 0.0873 rad.
    let file = problems("edge_cases.json");
    let (code, lines, err) = run(&[&file, "--timeout-ms", "100"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(lines[2]["error"], "start_malformed");
    assert!(lines[2]["message"].as_str().unwrap().contains("joint 3"));
    let (code, lines, err) = run(&[&file, "--timeout-ms", "100", "--joint-limits", "mbm"]);
    assert_eq!(code, 0, "{err}");
    assert_ne!(lines[2]["error"], "start_malformed", "{}", lines[2]);
    assert_eq!(lines.last().unwrap()["joint_limits"], "mbm");
}

#[test]
fn emitted_paths_pass_an_independent_recheck() {
    let file = problems("panda_scenes.json");
    let (code, lines, err) = run(&[&file, "--set", "tabletop", "--emit-paths", "--seed", "3"]);
    assert_eq!(code, 0, "{err}");
    let parsed = parse_problems(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let set = parsed.sets.iter().find(|s| s.name == "tabletop").unwrap();
    assert_eq!(lines.len(), set.problems.len() + 1);
    let s = PandaMotion::new(BENCH_FINGER_OPENING_M).unwrap();
    for (l, p) in lines.iter().zip(&set.problems) {
        assert_eq!(l["index"], p.index);
        assert_eq!(l["solved"], true, "{l}");
        for key in ["plan_us", "simplify_us", "path_length"] {
            assert!(l[key].as_f64().unwrap() >= 0.0, "{key}");
        }
        let path: Vec<ArmConfig> = serde_json::from_value(l["path"].clone()).unwrap();
        assert_eq!(path[0], p.start);
        assert!(p.goals.contains(path.last().unwrap()));
        let world = build_world(s.robot.clone(), &p.obstacles).unwrap();
        let mut c = s.checker(&world, 0.0).unwrap();
        assert!(
            path_valid(&mut c, &path, 1.0 / 128.0),
            "tabletop/{}",
            p.index
        );
    }
    let summary = lines.last().unwrap();
    let t = &summary["sets"]["tabletop"];
    assert_eq!(t["solved_rate"], 1.0);
    let (median, p95) = (
        t["median_us"].as_f64().unwrap(),
        t["p95_us"].as_f64().unwrap(),
    );
    assert!(median > 0.0 && median <= p95);
    assert_eq!(summary["overall"]["verify_failures"], 0);
}

#[test]
fn bad_input_fails_naming_the_problem_and_field() {
    let dir = std::env::temp_dir().join(format!("motion_bench_cli_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(problems("edge_cases.json")).unwrap();
    // Drop one joint value from the first goal of problem 2.
    let broken = text.replacen("\"goals\":[[0.8,", "\"goals\":[[", 3);
    assert_ne!(broken, text);
    let path = dir.join("broken.json");
    std::fs::write(&path, &broken).unwrap();
    let (code, lines, err) = run(&[path.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(lines.is_empty());
    assert!(
        err.contains("(set \"edge\", index 0).goals[0]") && err.contains("expected 7 numbers"),
        "{err}"
    );
    let (code, _, err) = run(&[path.to_str().unwrap(), "--resolution-rad", "0.1"]);
    assert_eq!(code, 2);
    assert!(err.contains("index 0"), "bad file reported first: {err}");
    let (code, _, err) = run(&[&problems("edge_cases.json"), "--resolution-rad", "0.1"]);
    assert_eq!(code, 2);
    assert!(err.contains("resolution_rad"), "{err}");
    let (code, _, err) = run(&[]);
    assert_eq!(code, 2);
    assert!(err.contains("usage"), "{err}");
    let (code, _, err) = run(&["/nonexistent/problems.json"]);
    assert_eq!(code, 2);
    assert!(err.contains("/nonexistent/problems.json"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
