//! Crash safety: a writer killed with SIGKILL loses at most the last second; `reindex` repairs
//! the bag, which then reads back with every message older than that.
//!
//! The child is `bags_testbin write --realtime`, which prints `wrote <n> <log_time_ns>` after
//! each message has been handed to the file. Bounded: the child would end by itself after 20 s;
//! it is killed after about 2.5 s of data.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use bags::reindex::{self, reindex};
use bags::BagReader;

#[test]
fn killed_writer_loses_at_most_one_second() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ep");
    let mut child = Command::new(env!("CARGO_BIN_EXE_bags_testbin"))
        .args([
            "write",
            dir.to_str().unwrap(),
            "--robots",
            "1",
            "--seconds",
            "20",
            "--realtime",
        ])
        .args(["--custom", "task=square", "--custom", "seed=7"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut times = Vec::new();
    for line in BufReader::new(stdout).lines() {
        let line = line.unwrap();
        let mut parts = line.split_whitespace().skip(1);
        let n: u64 = parts.next().unwrap().parse().unwrap();
        let t: u64 = parts.next().unwrap().parse().unwrap();
        assert_eq!(n as usize, times.len() + 1);
        times.push(t);
        if times.len() >= 350 {
            break;
        }
    }
    child.kill().unwrap(); // SIGKILL on Unix.
    let status = child.wait().unwrap();
    assert!(!status.success());
    assert!(
        !dir.join("metadata.yaml").exists(),
        "a killed writer leaves no metadata.yaml"
    );
    assert!(matches!(
        BagReader::open(&dir),
        Err(bags::reader::ReadError::MissingMetadata(_))
    ));

    // Every message logged at least 1 s before the last reported write is on disk.
    let last = *times.last().unwrap();
    let must_have = times.iter().filter(|&&t| t + 1_000_000_000 <= last).count() as u64;
    assert!(
        must_have > 100,
        "the child wrote {} messages over less than 1 s",
        times.len()
    );

    let report = reindex(&dir).unwrap();
    assert_eq!(report.files.len(), 1);
    assert!(!report.files[0].was_complete);
    let bag = BagReader::open(&dir).unwrap();
    assert!(bag.check().unwrap().is_empty());
    let found = bag.metadata().message_count;
    assert!(
        found >= must_have,
        "recovered {found} messages, expected at least {must_have}"
    );
    // What was recovered is a prefix of what was written: the first messages, in order.
    let msgs: Vec<_> = bag.messages().collect::<Result<_, _>>().unwrap();
    assert_eq!(msgs.len() as u64, found);
    for (m, t) in msgs.iter().zip(&times) {
        assert_eq!(m.log_time_ns, *t);
    }
    assert_eq!(bag.metadata().topics_with_message_count.len(), 4);
    // custom_data set at the start survives the kill.
    let custom = &bag.metadata().custom_data;
    assert_eq!(
        (custom["task"].as_str(), custom["seed"].as_str()),
        ("square", "7")
    );
    // The rewritten file is complete: reindexing again keeps it.
    let again = reindex(&dir).unwrap();
    assert!(again.files[0].was_complete);
    assert_eq!(again.metadata.message_count, found);
}

#[test]
fn reindex_errors_are_clear() {
    let tmp = tempfile::tempdir().unwrap();
    assert!(matches!(
        reindex(tmp.path().join("nope")),
        Err(reindex::ReindexError::NotADirectory(_))
    ));
    assert!(matches!(
        reindex(tmp.path()),
        Err(reindex::ReindexError::NoStorageFile(_))
    ));
    std::fs::write(tmp.path().join("x_0.mcap"), b"not an mcap file").unwrap();
    assert!(matches!(
        reindex(tmp.path()),
        Err(reindex::ReindexError::NotMcap { .. })
    ));
    assert_eq!(
        std::fs::read(tmp.path().join("x_0.mcap")).unwrap(),
        b"not an mcap file",
        "left untouched"
    );
    let mut truncated_header = mcap::MAGIC.to_vec();
    truncated_header.extend([1, 200, 0, 0, 0, 0, 0, 0, 0]);
    std::fs::write(tmp.path().join("x_0.mcap"), &truncated_header).unwrap();
    assert!(matches!(
        reindex(tmp.path()),
        Err(reindex::ReindexError::NotMcap { .. })
    ));
}
