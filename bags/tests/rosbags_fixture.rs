//! The reader reads a bag written by `rosbags`' own MCAP writer (fixture made by
//! `make_rosbags_fixture.py`, see there for its contents).

use std::collections::BTreeMap;
use std::path::Path;

use bags::BagReader;

fn fixture() -> BagReader {
    BagReader::open(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbags_v9"))
        .unwrap()
}

#[test]
fn metadata_channels_and_counts() {
    let bag = fixture();
    let m = bag.metadata();
    assert_eq!(m.version, 9);
    assert_eq!(m.storage_identifier, "mcap");
    assert_eq!(m.message_count, 37);
    assert_eq!(m.custom_data["task"], "square");
    assert_eq!(m.custom_data["operator"], "scripted");
    let expected: BTreeMap<String, u64> = [
        ("/joint_states", 20),
        ("/ee_pose", 10),
        ("/camera/image_raw", 4),
        ("/chatter", 3),
    ]
    .into_iter()
    .map(|(t, n)| (t.to_owned(), n))
    .collect();
    assert_eq!(bag.count_messages().unwrap(), expected);
    assert!(bag.check().unwrap().is_empty());
    let channels = bag.channels().unwrap();
    let image = channels
        .iter()
        .find(|c| c.topic == "/camera/image_raw")
        .unwrap();
    assert_eq!(image.type_name, "sensor_msgs/msg/Image");
    assert_eq!(image.schema_encoding, "ros2msg");
    assert_eq!(image.offered_qos_profiles[0].reliability, "best_effort");
    assert!(image.definition.contains("MSG: std_msgs/Header"));
}

#[test]
fn message_bytes_and_times() {
    let bag = fixture();
    let msgs: Vec<_> = bag.messages().collect::<Result<_, _>>().unwrap();
    let t0 = 1_700_000_000u64 * 1_000_000_000;
    let chatter: Vec<_> = msgs.iter().filter(|m| m.topic == "/chatter").collect();
    // std_msgs/String: encapsulation header, u32 length (with NUL), bytes.
    for (i, m) in chatter.iter().enumerate() {
        let text = format!("hello {i}");
        assert_eq!(&m.data[..4], &[0, 1, 0, 0]);
        assert_eq!(
            u32::from_le_bytes(m.data[4..8].try_into().unwrap()) as usize,
            text.len() + 1
        );
        assert_eq!(&m.data[8..8 + text.len()], text.as_bytes());
        assert_eq!(m.log_time_ns, t0 + 7 * i as u64 * 10_000_000);
        assert_eq!(m.type_name, "std_msgs/msg/String");
    }
    let js: Vec<_> = msgs
        .iter()
        .filter(|m| m.topic == "/joint_states")
        .map(|m| m.log_time_ns)
        .collect();
    assert_eq!(js, (0..20).map(|i| t0 + i * 10_000_000).collect::<Vec<_>>());
}

#[test]
fn damaged_files_give_errors_not_panics() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbags_v9");
    let tmp = tempfile::tempdir().unwrap();
    for name in ["metadata.yaml", "rosbags_v9.mcap"] {
        std::fs::copy(src.join(name), tmp.path().join(name)).unwrap();
    }
    let mcap = tmp.path().join("rosbags_v9.mcap");
    let good = std::fs::read(&mcap).unwrap();
    // Smashed summary and footer (huge record lengths).
    let mut smashed = good.clone();
    let n = smashed.len();
    smashed[n - 40..].fill(0xff);
    std::fs::write(&mcap, &smashed).unwrap();
    let bag = BagReader::open(tmp.path()).unwrap();
    assert!(matches!(
        bag.channels(),
        Err(bags::reader::ReadError::Mcap { .. })
    ));
    // Truncated mid-record: the messages before the cut, then one error, then the end.
    std::fs::write(&mcap, &good[..good.len() / 2]).unwrap();
    let items: Vec<_> = bag.messages().collect();
    assert!(items.last().unwrap().is_err());
    assert!(items[..items.len() - 1].iter().all(Result::is_ok));
    // A missing file fails at open.
    std::fs::remove_file(&mcap).unwrap();
    assert!(matches!(
        BagReader::open(tmp.path()),
        Err(bags::reader::ReadError::Io { .. })
    ));
}
