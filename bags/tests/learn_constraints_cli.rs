//! `hitl_bags learn-constraints` on scripted Square demos: the file of decision 0006 is written,
//! skipped bags are named on stderr, and nothing learned is an error.

use std::process::Command;

use bags::constraints::scripted::{write_demo, Script};

#[test]
fn learn_constraints_writes_the_file_and_names_skipped_bags() {
    let tmp = tempfile::tempdir().unwrap();
    let mut args = vec![
        "learn-constraints".to_owned(),
        "--task".into(),
        "square".into(),
        "--delta-m".into(),
        "0.05".into(),
    ];
    for i in 0..3 {
        let dir = tmp.path().join(format!("demo{i}"));
        write_demo(&dir, &Script::default()).unwrap();
        args.push(dir.display().to_string());
    }
    let bad = tmp.path().join("no_segments");
    write_demo(
        &bad,
        &Script {
            segments: false,
            ..Script::default()
        },
    )
    .unwrap();
    args.push(bad.display().to_string());
    let out = tmp.path().join("square.json");
    args.extend(["-o".into(), out.display().to_string()]);
    let run = Command::new(env!("CARGO_BIN_EXE_hitl_bags"))
        .args(&args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(
        stderr.contains("no_segments") && stderr.contains("segment"),
        "{stderr}"
    );
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(file["format"], "hitl-tamp-constraints/v1");
    assert_eq!(file["task"], "square");
    assert_eq!(file["actions"][0]["object"], "square_nut");
    assert_eq!(
        file["actions"][0]["pre_attach"].as_array().unwrap().len(),
        3
    );

    // Only unusable bags: exit status 1 and no file.
    let none = tmp.path().join("none.json");
    let run = Command::new(env!("CARGO_BIN_EXE_hitl_bags"))
        .args(["learn-constraints", "--task", "square", "-o"])
        .arg(&none)
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(!none.exists());
}
