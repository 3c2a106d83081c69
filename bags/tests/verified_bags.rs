//! Issue 15, "bags are verified": a chunk damaged after writing is found on read (file and
//! chunk offset named), `hitl_bags info --verify` and `export` refuse the bag, `reindex` keeps
//! what precedes the damaged chunk, marks the bag repaired and drops the outcome whose END it
//! lost; `export` refuses a task that is not the bags' and a `--valid` outside (0, 1).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bags::constraints::scripted::{write_demo, Script};
use bags::reader::ReadError;
use bags::{cdr, msgdef, reindex, synthetic, BagReader, BagWriter, EncoderOptions, Topic};
use hitl_tamp_msgs::msg::EpisodeEvent;

const EPISODE: &str = "robot_0/0001";

fn event(kind: u8) -> Vec<u8> {
    cdr::encode(&EpisodeEvent {
        event: kind,
        episode_id: EPISODE.into(),
        robot: "robot_0".into(),
        task: "square".into(),
        outcome: 0,
        ..EpisodeEvent::default()
    })
    .unwrap()
}

/// A recorded-like episode: START, `n` joint states in small chunks, END; custom_data as the
/// recorder writes it (outcome SUCCESS from END).
fn write_episode(dir: &Path, n: u64) {
    let mut w = BagWriter::create(
        dir,
        msgdef::builtin(),
        EncoderOptions {
            chunk_size_bytes: 4096,
            ..EncoderOptions::default()
        },
    )
    .unwrap();
    for (k, v) in [
        ("episode_id", EPISODE),
        ("robot", "robot_0"),
        ("task", "square"),
    ] {
        w.set_custom_data(k, v).unwrap();
    }
    let ep = w
        .add_topic(&Topic::new(
            "/robot_0/episode",
            "hitl_tamp_msgs/msg/EpisodeEvent",
        ))
        .unwrap();
    let js = w
        .add_topic(&Topic::new(
            "/robot_0/joint_states",
            "sensor_msgs/msg/JointState",
        ))
        .unwrap();
    let t0 = 1_000_000_000_000u64;
    w.write(ep, t0, t0, &event(EpisodeEvent::START)).unwrap();
    for i in 0..n {
        let t = t0 + (i + 1) * 10_000_000;
        w.write(js, t, t, &synthetic::joint_state(t, i)).unwrap();
    }
    let t = t0 + (n + 1) * 10_000_000;
    w.write(ep, t, t, &event(EpisodeEvent::END)).unwrap();
    for (k, v) in [
        ("outcome", "SUCCESS"),
        ("outcome_code", "0"),
        ("outcome_message", "done"),
        ("end_stamp_ns", "1"),
    ] {
        w.set_custom_data(k, v).unwrap();
    }
    w.close().unwrap();
}

fn mcap_file(dir: &Path) -> PathBuf {
    BagReader::open(dir).unwrap().files()[0].clone()
}

/// Byte offsets and lengths of the file's chunk records, from its summary.
fn chunks(file: &Path) -> Vec<(u64, u64)> {
    let bytes = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    summary
        .chunk_indexes
        .iter()
        .map(|c| (c.chunk_start_offset, c.chunk_length))
        .collect()
}

/// Flips 64 bytes in the middle of the chunk record at `offset` (its records, past the header).
fn damage(file: &Path, (offset, len): (u64, u64)) {
    let mut bytes = std::fs::read(file).unwrap();
    let mid = usize::try_from(offset + len / 2).unwrap();
    for b in &mut bytes[mid..mid + 64] {
        *b ^= 0xA5;
    }
    std::fs::write(file, bytes).unwrap();
}

fn hitl_bags(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hitl_bags"))
        .args(args)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_damaged_chunk_is_named_with_its_offset_and_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("bag");
    write_episode(&bag, 400);
    let file = mcap_file(&bag);
    let all = chunks(&file);
    assert!(all.len() >= 4, "{} chunks", all.len());
    let bad = all[all.len() / 2];
    damage(&file, bad);

    // The reader: an error naming the file and the chunk's offset, and no message of it.
    let reader = BagReader::open(&bag).unwrap();
    let mut read = 0;
    let mut error = None;
    for m in reader.messages() {
        match m {
            Ok(_) => read += 1,
            Err(e) => error = Some(e),
        }
    }
    match error {
        Some(ReadError::BadChunkCrc { path, offset, .. }) => {
            assert_eq!(path, file);
            assert_eq!(offset, Some(bad.0));
        }
        other => panic!("expected a chunk CRC error, got {other:?}"),
    }
    assert!(read > 0 && read < 402, "{read} messages before the error");
    let text = reader.check().unwrap_err().to_string();
    assert!(
        text.contains(s(&file)) && text.contains(&format!("offset {}", bad.0)),
        "{text}"
    );

    // The CLI: `info --verify` and `export` refuse it, naming the file and offset.
    let out = hitl_bags(&["info", "--verify", s(&bag)]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("CRC") && stderr(&out).contains(&format!("offset {}", bad.0)),
        "{}",
        stderr(&out)
    );
    let good = tmp.path().join("good");
    write_demo(&good, &Script::default()).unwrap();
    let npz = tmp.path().join("x.npz");
    let out = hitl_bags(&["export", s(&good), s(&bag), "-o", s(&npz)]);
    assert!(!out.status.success(), "export took a damaged bag");
    assert!(
        stderr(&out).contains("CRC") && stderr(&out).contains(s(&file)),
        "{}",
        stderr(&out)
    );
    assert!(!npz.exists(), "nothing is written when a bag is refused");
}

#[test]
fn reindex_keeps_what_precedes_the_damaged_chunk_and_drops_the_lost_outcome() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("bag");
    write_episode(&bag, 400);
    let file = mcap_file(&bag);
    let all = chunks(&file);
    let bad = all[all.len() / 2];
    // What the chunks before the damaged one hold.
    let before: u64 = {
        let bytes = std::fs::read(&file).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        summary
            .chunk_indexes
            .iter()
            .filter(|c| c.chunk_start_offset < bad.0)
            .map(|c| {
                summary
                    .stream_chunk(&bytes, c)
                    .unwrap()
                    .filter(|m| m.is_ok())
                    .count() as u64
            })
            .sum()
    };
    damage(&file, bad);

    let report = reindex(&bag).unwrap();
    assert!(!report.files[0].was_complete, "a damaged file is rewritten");
    assert!(report.files[0]
        .stopped_at
        .as_deref()
        .is_some_and(|w| w.contains("CRC") && w.contains(&bad.0.to_string())));
    let reader = BagReader::open(&bag).unwrap();
    assert_eq!(reader.metadata().message_count, before);
    assert!(
        reader.check().unwrap().is_empty(),
        "the repaired bag verifies"
    );
    let c = &reader.metadata().custom_data;
    assert_eq!(c.get("repaired").map(String::as_str), Some("reindex"));
    assert!(c["repair_note"].contains("messages kept"), "{c:?}");
    // The END is gone with the damaged chunk: no outcome claimed any more.
    assert!(!c.contains_key("outcome"), "{c:?}");
    assert!(!c.contains_key("outcome_code"), "{c:?}");
    assert!(c["outcome_dropped"].starts_with("SUCCESS"), "{c:?}");
    assert_eq!(c["episode_id"], EPISODE);
    let out = hitl_bags(&["info", "--verify", s(&bag)]);
    assert!(out.status.success(), "{}", stderr(&out));
    // The export skips the repaired bag, naming it (decision 0010), and exports the others.
    let good = tmp.path().join("good");
    write_demo(&good, &Script::default()).unwrap();
    let npz = tmp.path().join("x.npz");
    let out = hitl_bags(&["export", s(&good), s(&bag), "-o", s(&npz)]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(s(&bag)) && stderr(&out).contains("skipped: repaired"),
        "{}",
        stderr(&out)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("\"demos\":1"));
}

#[test]
fn reindex_of_an_intact_bag_keeps_its_outcome() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("bag");
    write_episode(&bag, 50);
    std::fs::remove_file(bag.join("metadata.yaml")).unwrap();
    reindex(&bag).unwrap();
    let reader = BagReader::open(&bag).unwrap();
    let c = &reader.metadata().custom_data;
    assert_eq!(c["outcome"], "SUCCESS");
    assert!(
        !c.contains_key("repaired") && !c.contains_key("outcome_dropped"),
        "{c:?}"
    );
}

#[test]
fn export_refuses_another_task_and_a_valid_fraction_outside_0_1() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good");
    write_demo(&good, &Script::default()).unwrap();
    let npz = tmp.path().join("x.npz");
    let out = hitl_bags(&["export", s(&good), "-o", s(&npz), "--task", "coffee"]);
    assert!(!out.status.success(), "exported Square bags as coffee");
    assert!(
        stderr(&out).contains("square") && stderr(&out).contains("coffee"),
        "{}",
        stderr(&out)
    );
    let out = hitl_bags(&["export", s(&good), "-o", s(&npz), "--task", "nosuch"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("stack_three"),
        "lists the tasks: {}",
        stderr(&out)
    );
    for valid in ["nan", "2", "-0.1", "0", "1"] {
        let out = hitl_bags(&["export", s(&good), "-o", s(&npz), "--valid", valid]);
        assert!(!out.status.success(), "--valid {valid} accepted");
        assert!(stderr(&out).contains("--valid"), "{}", stderr(&out));
    }
    assert!(!npz.exists());
    // The bags' own task by default, and given explicitly.
    for extra in [&[][..], &["--task", "square"][..]] {
        let mut args = vec!["export", s(&good), "-o", s(&npz)];
        args.extend_from_slice(extra);
        let out = hitl_bags(&args);
        assert!(out.status.success(), "{}", stderr(&out));
    }
}
