//! The episode recorder's logic, free of DDS: which topics a robot's recorder records, and the
//! state machine that opens one bag per episode on `episode` START and closes it on END.
//!
//! The `recorder` node (feature `node`) subscribes to the topics of [`recorded_topics`] and
//! hands every sample, as the CDR bytes received, to [`EpisodeRecorder::handle`]. The bag of an
//! episode lives in `<out_dir>/<task>/<robot>/<episode id>/` (each part made safe for a file
//! name by [`path_component`], so `robot_0/0003` becomes `robot_0-0003`). Its `custom_data`
//! holds `episode_id`, `robot`, `task`, `seed`, `mode`, `operator`, `start_stamp_ns` from START
//! (written at once, so a killed recorder's bag keeps them), and `outcome`, `outcome_code`,
//! `outcome_message`, `end_stamp_ns` from END.

use std::fs;
use std::path::{Path, PathBuf};

use hitl_tamp_msgs::msg::EpisodeEvent;

use crate::cdr;
use crate::encoder::{EncoderOptions, Topic, TopicId};
use crate::metadata::BagMetadata;
use crate::msgdef;
use crate::qos::Qos;
use crate::writer::{BagWriter, WriteError};

/// Relative name of the gate's episode events.
pub const EPISODE_TOPIC: &str = "episode";
/// Relative name of the gate's segment events.
pub const SEGMENT_TOPIC: &str = "segment";

/// The QoS class of a recorded topic (the presets of `hitl_ros::qos` of the same names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QosClass {
    /// Streams (joint states, poses, objects): reliable, volatile, keep last 10.
    Sensor,
    /// Camera images and clouds: offered like [`QosClass::Sensor`], read best-effort by
    /// default (the recorder's `camera_reliability`), so that a recorder that falls behind on
    /// 4.9 MB clouds drops camera frames instead of filling the robot's send window.
    Camera,
    /// Controller commands: reliable, volatile, keep last 10.
    Command,
    /// Latched state (`task_state`): reliable, transient local, keep last 1.
    Latched,
    /// Events (`segment`, `episode`): reliable, transient local, keep last 100.
    Event,
}

impl QosClass {
    /// The profile its publishers offer, as written to the bag.
    pub fn offered(self) -> Qos {
        match self {
            QosClass::Sensor | QosClass::Camera | QosClass::Command => Qos::reliable(10),
            QosClass::Latched => Qos::transient_local(),
            QosClass::Event => Qos {
                durability: "transient_local".into(),
                ..Qos::reliable(100)
            },
        }
    }
}

/// One topic a recorder records.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedTopic {
    /// Name relative to the robot's namespace, e.g. `joint_states`.
    pub name: &'static str,
    /// Type, `pkg/msg/Type`.
    pub type_name: &'static str,
    /// QoS class.
    pub qos: QosClass,
}

/// What the recorder records besides the always-recorded topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicSelection {
    /// `camera/front/image_raw` and `camera/wrist/image_raw`.
    pub images: bool,
    /// `camera/front/points` (about 4.9 MB per cloud at 640 × 480).
    pub points: bool,
    /// `objects/estimated` (perception's output).
    pub estimated_objects: bool,
}

impl Default for TopicSelection {
    fn default() -> Self {
        Self {
            images: true,
            points: true,
            estimated_objects: true,
        }
    }
}

/// The topics of one robot's recorder (relative names; the node resolves them in its namespace).
pub fn recorded_topics(selection: TopicSelection) -> Vec<RecordedTopic> {
    use QosClass::{Camera, Command, Event, Latched, Sensor};
    let t = |name, type_name, qos| RecordedTopic {
        name,
        type_name,
        qos,
    };
    let mut topics = vec![
        t(EPISODE_TOPIC, "hitl_tamp_msgs/msg/EpisodeEvent", Event),
        t(SEGMENT_TOPIC, "hitl_tamp_msgs/msg/Segment", Event),
        t("joint_states", "sensor_msgs/msg/JointState", Sensor),
        t("ee_pose", "geometry_msgs/msg/PoseStamped", Sensor),
        t(
            "objects/ground_truth",
            "hitl_tamp_msgs/msg/ObjectStateArray",
            Sensor,
        ),
        t("task_state", "hitl_tamp_msgs/msg/TaskState", Latched),
        t(
            "joint_position_controller/commands",
            "std_msgs/msg/Float64MultiArray",
            Command,
        ),
        t(
            "osc_controller/delta_twist_cmds",
            "geometry_msgs/msg/TwistStamped",
            Command,
        ),
        t(
            "gripper_controller/commands",
            "std_msgs/msg/Float64MultiArray",
            Command,
        ),
    ];
    if selection.estimated_objects {
        topics.push(t(
            "objects/estimated",
            "hitl_tamp_msgs/msg/ObjectStateArray",
            Sensor,
        ));
    }
    if selection.images {
        topics.push(t("camera/front/image_raw", "sensor_msgs/msg/Image", Camera));
        topics.push(t("camera/wrist/image_raw", "sensor_msgs/msg/Image", Camera));
    }
    if selection.points {
        topics.push(t(
            "camera/front/points",
            "sensor_msgs/msg/PointCloud2",
            Camera,
        ));
    }
    topics
}

/// A recorded topic with its fully qualified name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolvedTopic {
    /// Fully qualified name, e.g. `/robot_0/joint_states`.
    pub name: String,
    /// Type, `pkg/msg/Type`.
    pub type_name: String,
    /// QoS offered by its publishers.
    pub qos: Qos,
    /// Whether this is the episode-event topic.
    pub is_episode: bool,
}

/// Errors of the recorder.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// Writing the bag failed.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// A topic index that the recorder was not given.
    #[error("unknown topic index {0}")]
    UnknownTopic(usize),
    /// A file operation outside the bag writer failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// What [`EpisodeRecorder::handle`] did besides writing a message.
#[derive(Debug, Clone, PartialEq)]
pub enum RecorderEvent {
    /// A bag was opened.
    Opened {
        /// Its directory.
        dir: PathBuf,
        /// The episode.
        episode_id: String,
    },
    /// A bag was closed.
    Closed {
        /// Its directory.
        dir: PathBuf,
        /// Its metadata as written.
        metadata: Box<BagMetadata>,
    },
    /// A bag that recorded nothing but the episode events was removed (an episode that was
    /// over before this recorder heard of it, e.g. the transient-local history a recorder
    /// receives when it starts).
    Discarded {
        /// The directory removed.
        dir: PathBuf,
        /// The episode.
        episode_id: String,
    },
    /// An episode event that was not acted on.
    Ignored {
        /// Why.
        reason: String,
    },
}

/// Name of the outcome constants of RunEpisode (and EpisodeEvent's `outcome`).
pub fn outcome_name(code: u8) -> String {
    match code {
        0 => "SUCCESS".into(),
        1 => "TAMP_FAILURE".into(),
        2 => "HUMAN_FAILURE".into(),
        3 => "POLICY_FAILURE".into(),
        4 => "HUMAN_TIMEOUT".into(),
        5 => "CANCELLED".into(),
        6 => "ROBOT_LOST".into(),
        7 => "INVALID_GOAL".into(),
        other => format!("UNKNOWN_{other}"),
    }
}

/// Name of the mode constants of RunEpisode (and EpisodeEvent's `mode`).
pub fn mode_name(code: u8) -> String {
    match code {
        0 => "HUMAN".into(),
        1 => "POLICY".into(),
        2 => "FULL_TELEOP".into(),
        other => format!("UNKNOWN_{other}"),
    }
}

/// `custom_data` outcome of a bag closed because the recorder stopped before END.
pub const OUTCOME_RECORDER_STOPPED: &str = "RECORDER_STOPPED";
/// `custom_data` outcome of a bag closed because a new START came before its END.
pub const OUTCOME_SUPERSEDED: &str = "SUPERSEDED";

/// `s` as one safe path component: characters other than ASCII letters, digits, `_`, `-` and
/// `.` become `-`; empty, `.` and `..` become `_`.
pub fn path_component(s: &str) -> String {
    let out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                c
            } else {
                '-'
            }
        })
        .collect();
    if out.is_empty() || out == "." || out == ".." {
        "_".into()
    } else {
        out
    }
}

fn stamp_ns(e: &EpisodeEvent) -> i128 {
    i128::from(e.header.stamp.sec) * 1_000_000_000 + i128::from(e.header.stamp.nanosec)
}

struct OpenBag {
    writer: BagWriter,
    episode_id: String,
    ids: Vec<Option<TopicId>>,
    data_messages: u64,
}

/// Records one robot's episodes, one bag each.
pub struct EpisodeRecorder {
    out_dir: PathBuf,
    robot: String,
    topics: Vec<ResolvedTopic>,
    options: EncoderOptions,
    open: Option<OpenBag>,
    messages_outside_episodes: u64,
}

impl std::fmt::Debug for EpisodeRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeRecorder")
            .field("out_dir", &self.out_dir)
            .field("robot", &self.robot)
            .field("recording", &self.open.as_ref().map(|b| &b.episode_id))
            .finish_non_exhaustive()
    }
}

impl EpisodeRecorder {
    /// A recorder for `robot` writing under `out_dir`; `topics` are indexed by position in
    /// [`Self::handle`].
    pub fn new(
        out_dir: impl Into<PathBuf>,
        robot: impl Into<String>,
        topics: Vec<ResolvedTopic>,
        options: EncoderOptions,
    ) -> Self {
        Self {
            out_dir: out_dir.into(),
            robot: robot.into(),
            topics,
            options,
            open: None,
            messages_outside_episodes: 0,
        }
    }

    /// The topics, in index order.
    pub fn topics(&self) -> &[ResolvedTopic] {
        &self.topics
    }

    /// The episode being recorded, if any.
    pub fn recording(&self) -> Option<&str> {
        self.open.as_ref().map(|b| b.episode_id.as_str())
    }

    /// The directory of the bag being written, if any.
    pub fn current_dir(&self) -> Option<&Path> {
        self.open.as_ref().map(|b| b.writer.dir())
    }

    /// Messages received while no episode was open (not recorded).
    pub fn messages_outside_episodes(&self) -> u64 {
        self.messages_outside_episodes
    }

    /// Handles one received sample of topic `index`: episode events open and close bags (and
    /// are recorded in them); other messages go into the open bag, if any.
    pub fn handle(
        &mut self,
        index: usize,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<Vec<RecorderEvent>, RecorderError> {
        let topic = self
            .topics
            .get(index)
            .ok_or(RecorderError::UnknownTopic(index))?;
        if !topic.is_episode {
            if let Some(bag) = &mut self.open {
                if let Some(id) = bag.ids[index] {
                    bag.writer.write(id, log_time_ns, publish_time_ns, data)?;
                    bag.data_messages += 1;
                }
            } else {
                self.messages_outside_episodes += 1;
            }
            return Ok(Vec::new());
        }
        let event = match cdr::decode::<EpisodeEvent>(data) {
            Ok(e) => e,
            Err(e) => {
                return Ok(vec![RecorderEvent::Ignored {
                    reason: format!("an undecodable episode event: {e}"),
                }])
            }
        };
        let mut events = Vec::new();
        match event.event {
            EpisodeEvent::START => {
                if let Some(bag) = self.open.take() {
                    events.push(self.close(bag, &[("outcome", OUTCOME_SUPERSEDED.to_owned())])?);
                }
                let dir = self.open_bag(&event)?;
                let bag = self.open.as_mut().expect("just opened");
                if let Some(id) = bag.ids[index] {
                    bag.writer.write(id, log_time_ns, publish_time_ns, data)?;
                }
                events.push(RecorderEvent::Opened {
                    dir,
                    episode_id: event.episode_id,
                });
            }
            EpisodeEvent::END => match self.open.take() {
                Some(mut bag) if bag.episode_id == event.episode_id => {
                    if let Some(id) = bag.ids[index] {
                        bag.writer.write(id, log_time_ns, publish_time_ns, data)?;
                    }
                    let custom = [
                        ("outcome", outcome_name(event.outcome)),
                        ("outcome_code", event.outcome.to_string()),
                        ("outcome_message", event.message.clone()),
                        ("end_stamp_ns", stamp_ns(&event).to_string()),
                    ];
                    if bag.data_messages == 0 {
                        let dir = bag.writer.dir().to_owned();
                        drop(bag);
                        fs::remove_dir_all(&dir).map_err(|source| RecorderError::Io {
                            path: dir.clone(),
                            source,
                        })?;
                        events.push(RecorderEvent::Discarded {
                            dir,
                            episode_id: event.episode_id,
                        });
                    } else {
                        events.push(self.close(bag, &custom)?);
                    }
                }
                other => {
                    let reason = match &other {
                        Some(bag) => format!(
                            "END of episode {:?} while recording {:?}",
                            event.episode_id, bag.episode_id
                        ),
                        None => {
                            format!("END of episode {:?} with no episode open", event.episode_id)
                        }
                    };
                    self.open = other;
                    events.push(RecorderEvent::Ignored { reason });
                }
            },
            other => events.push(RecorderEvent::Ignored {
                reason: format!("unknown episode event {other}"),
            }),
        }
        Ok(events)
    }

    fn open_bag(&mut self, event: &EpisodeEvent) -> Result<PathBuf, RecorderError> {
        let parent = self
            .out_dir
            .join(path_component(&event.task))
            .join(path_component(&self.robot));
        let stem = path_component(&event.episode_id);
        let mut dir = parent.join(&stem);
        let mut n = 1;
        while dir.exists() {
            dir = parent.join(format!("{stem}-{n}"));
            n += 1;
        }
        let mut writer = BagWriter::create(&dir, msgdef::builtin(), self.options.clone())?;
        let mut ids = Vec::with_capacity(self.topics.len());
        for t in &self.topics {
            let topic = Topic {
                name: t.name.clone(),
                type_name: t.type_name.clone(),
                offered_qos_profiles: vec![t.qos.clone()],
            };
            ids.push(Some(writer.add_topic(&topic)?));
        }
        let custom = [
            ("episode_id", event.episode_id.clone()),
            ("robot", self.robot.clone()),
            ("task", event.task.clone()),
            ("seed", event.seed.to_string()),
            ("mode", mode_name(event.mode)),
            ("operator", event.operator.clone()),
            ("start_stamp_ns", stamp_ns(event).to_string()),
        ];
        for (k, v) in custom {
            writer.set_custom_data(k, v)?;
        }
        self.open = Some(OpenBag {
            writer,
            episode_id: event.episode_id.clone(),
            ids,
            data_messages: 0,
        });
        Ok(dir)
    }

    fn close(
        &self,
        mut bag: OpenBag,
        custom: &[(&str, String)],
    ) -> Result<RecorderEvent, RecorderError> {
        for (k, v) in custom {
            bag.writer.set_custom_data(*k, v.clone())?;
        }
        let dir = bag.writer.dir().to_owned();
        let metadata = bag.writer.close()?;
        Ok(RecorderEvent::Closed {
            dir,
            metadata: Box::new(metadata),
        })
    }

    /// Lets the open bag flush a chunk whose first message is older than the flush interval;
    /// call it periodically (e.g. every 100 ms).
    pub fn tick(&mut self, now_ns: u64) -> Result<(), RecorderError> {
        if let Some(bag) = &mut self.open {
            bag.writer.tick(now_ns)?;
        }
        Ok(())
    }

    /// Closes the open bag, if any, with outcome [`OUTCOME_RECORDER_STOPPED`].
    pub fn shutdown(&mut self) -> Result<Option<RecorderEvent>, RecorderError> {
        match self.open.take() {
            Some(bag) => Ok(Some(
                self.close(bag, &[("outcome", OUTCOME_RECORDER_STOPPED.to_owned())])?,
            )),
            None => Ok(None),
        }
    }
}

/// Checks at start-up that bags can be written under `out_dir`: it exists or can be created,
/// is a directory, and a file can be created (and removed) in it. A recorder that cannot
/// write must fail when it starts, not at its first episode (issue 15).
pub fn check_out_dir(out_dir: &Path) -> Result<(), RecorderError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| RecorderError::Io { path, source }
    };
    fs::create_dir_all(out_dir).map_err(io(out_dir))?;
    let probe = out_dir.join(format!(".recorder-write-check-{}", std::process::id()));
    fs::write(&probe, b"").map_err(io(&probe))?;
    fs::remove_file(&probe).map_err(io(&probe))
}

/// Bag directories under `out_dir/<task>/<robot>/` that have a storage file but no
/// `metadata.yaml` (left by a killed recorder of `robot`), for `reindex`.
pub fn unfinished_bags(out_dir: &Path, robot: &str) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let Ok(tasks) = fs::read_dir(out_dir) else {
        return found;
    };
    for task in tasks.flatten() {
        let robot_dir = task.path().join(path_component(robot));
        let Ok(bags) = fs::read_dir(&robot_dir) else {
            continue;
        };
        for bag in bags.flatten() {
            let dir = bag.path();
            let has_mcap = fs::read_dir(&dir).is_ok_and(|entries| {
                entries
                    .flatten()
                    .any(|e| e.path().extension().is_some_and(|x| x == "mcap"))
            });
            if has_mcap && !dir.join(crate::writer::METADATA_FILE).exists() {
                found.push(dir);
            }
        }
    }
    found.sort();
    found
}

/// The `custom_data` keys written from an episode START, in order.
pub const START_KEYS: [&str; 7] = [
    "episode_id",
    "robot",
    "task",
    "seed",
    "mode",
    "operator",
    "start_stamp_ns",
];

/// Resolves [`recorded_topics`] under a namespace (`/robot_0`) without remapping, as the
/// recorder would with no remap rules.
pub fn resolve_in_namespace(namespace: &str, topics: &[RecordedTopic]) -> Vec<ResolvedTopic> {
    let ns = namespace.trim_end_matches('/');
    topics
        .iter()
        .map(|t| ResolvedTopic {
            name: format!("{ns}/{}", t.name),
            type_name: t.type_name.to_owned(),
            qos: t.qos.offered(),
            is_episode: t.name == EPISODE_TOPIC,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::BagReader;
    use crate::synthetic;

    fn event(kind: u8, id: &str, outcome: u8) -> Vec<u8> {
        let mut e = EpisodeEvent {
            event: kind,
            episode_id: id.into(),
            robot: "robot_0".into(),
            task: "square".into(),
            seed: 7,
            mode: 0,
            operator: "scripted".into(),
            outcome,
            message: "done: nut on peg".into(),
            ..EpisodeEvent::default()
        };
        e.header.stamp.sec = 12;
        e.header.stamp.nanosec = 5;
        cdr::encode(&e).unwrap()
    }

    #[test]
    fn out_dir_is_checked_writable_at_start_up() {
        let tmp = tempfile::tempdir().unwrap();
        let fresh = tmp.path().join("a/b");
        check_out_dir(&fresh).unwrap();
        assert!(fresh.is_dir());
        assert_eq!(
            fs::read_dir(&fresh).unwrap().count(),
            0,
            "the probe is removed"
        );
        let e = check_out_dir(Path::new("/proc/nosuch")).unwrap_err();
        assert!(e.to_string().contains("/proc/nosuch"), "{e}");
        let file = tmp.path().join("file");
        fs::write(&file, b"x").unwrap();
        assert!(check_out_dir(&file).is_err());
    }

    fn recorder(out: &Path) -> EpisodeRecorder {
        let topics = resolve_in_namespace("/robot_0", &recorded_topics(TopicSelection::default()));
        EpisodeRecorder::new(out, "robot_0", topics, EncoderOptions::default())
    }

    fn index(r: &EpisodeRecorder, name: &str) -> usize {
        r.topics().iter().position(|t| t.name == name).unwrap()
    }

    #[test]
    fn one_bag_per_episode_with_custom_data_and_only_messages_inside_episodes() {
        let tmp = tempfile::tempdir().unwrap();
        let mut r = recorder(tmp.path());
        let ep = index(&r, "/robot_0/episode");
        let js = index(&r, "/robot_0/joint_states");
        r.handle(js, 1, 1, &synthetic::joint_state(1, 0)).unwrap();
        assert_eq!(r.messages_outside_episodes(), 1);
        let ev = r.handle(ep, 10, 10, &event(0, "robot_0/0003", 0)).unwrap();
        let dir = tmp.path().join("square/robot_0/robot_0-0003");
        assert_eq!(
            ev,
            vec![RecorderEvent::Opened {
                dir: dir.clone(),
                episode_id: "robot_0/0003".into()
            }]
        );
        for k in 0..5u64 {
            r.handle(js, 20 + k, 20 + k, &synthetic::joint_state(20 + k, k))
                .unwrap();
        }
        let ev = r.handle(ep, 30, 30, &event(1, "robot_0/0003", 2)).unwrap();
        let RecorderEvent::Closed {
            dir: closed,
            metadata,
        } = &ev[0]
        else {
            panic!("{ev:?}")
        };
        assert_eq!(closed, &dir);
        assert_eq!(metadata.message_count, 7);
        let bag = BagReader::open(&dir).unwrap();
        let c = &bag.metadata().custom_data;
        assert_eq!(c["task"], "square");
        assert_eq!(c["seed"], "7");
        assert_eq!(c["mode"], "HUMAN");
        assert_eq!(c["operator"], "scripted");
        assert_eq!(c["outcome"], "HUMAN_FAILURE");
        assert_eq!(c["outcome_code"], "2");
        assert_eq!(c["outcome_message"], "done: nut on peg");
        assert_eq!(c["start_stamp_ns"], "12000000005");
        let counts = bag.count_messages().unwrap();
        assert_eq!(counts["/robot_0/joint_states"], 5);
        assert_eq!(counts["/robot_0/episode"], 2);
        assert!(bag.check().unwrap().is_empty());
        // Every recorded topic is listed, with its QoS.
        assert_eq!(
            bag.metadata().topics_with_message_count.len(),
            r.topics().len()
        );
        // After END nothing is recorded.
        r.handle(js, 40, 40, &synthetic::joint_state(40, 9))
            .unwrap();
        assert_eq!(r.messages_outside_episodes(), 2);
        assert!(r.recording().is_none());
    }

    #[test]
    fn same_episode_id_again_gets_a_new_directory_and_a_new_start_supersedes() {
        let tmp = tempfile::tempdir().unwrap();
        let mut r = recorder(tmp.path());
        let ep = index(&r, "/robot_0/episode");
        let js = index(&r, "/robot_0/joint_states");
        r.handle(ep, 1, 1, &event(0, "e1", 0)).unwrap();
        r.handle(js, 2, 2, &synthetic::joint_state(2, 0)).unwrap();
        let ev = r.handle(ep, 3, 3, &event(0, "e1", 0)).unwrap();
        assert!(matches!(&ev[0], RecorderEvent::Closed { metadata, .. }
            if metadata.custom_data["outcome"] == OUTCOME_SUPERSEDED));
        assert!(matches!(&ev[1], RecorderEvent::Opened { dir, .. }
            if dir.ends_with("square/robot_0/e1-1")));
        // A stray END (another id) is ignored and recording goes on.
        let ev = r.handle(ep, 4, 4, &event(1, "e9", 0)).unwrap();
        assert!(matches!(&ev[0], RecorderEvent::Ignored { .. }));
        assert_eq!(r.recording(), Some("e1"));
        r.handle(js, 5, 5, &synthetic::joint_state(5, 1)).unwrap();
        let stopped = r.shutdown().unwrap().unwrap();
        assert!(matches!(stopped, RecorderEvent::Closed { metadata, .. }
            if metadata.custom_data["outcome"] == OUTCOME_RECORDER_STOPPED));
    }

    #[test]
    fn an_episode_with_no_data_leaves_no_bag_and_garbage_is_ignored() {
        let tmp = tempfile::tempdir().unwrap();
        let mut r = recorder(tmp.path());
        let ep = index(&r, "/robot_0/episode");
        r.handle(ep, 1, 1, &event(0, "old", 0)).unwrap();
        let ev = r.handle(ep, 2, 2, &event(1, "old", 0)).unwrap();
        assert!(matches!(&ev[0], RecorderEvent::Discarded { .. }));
        assert!(!tmp.path().join("square/robot_0/old").exists());
        let ev = r.handle(ep, 3, 3, &[0, 1, 0, 0, 1]).unwrap();
        assert!(matches!(&ev[0], RecorderEvent::Ignored { .. }));
        assert!(r.handle(99, 3, 3, &[]).is_err());
    }

    #[test]
    fn unsafe_names_become_safe_path_components() {
        assert_eq!(path_component("robot_0/0003"), "robot_0-0003");
        assert_eq!(path_component(".."), "_");
        assert_eq!(path_component(""), "_");
        assert_eq!(path_component("a b/../c"), "a-b-..-c");
    }

    #[test]
    fn unfinished_bags_are_found_for_reindexing() {
        let tmp = tempfile::tempdir().unwrap();
        let mut r = recorder(tmp.path());
        let ep = index(&r, "/robot_0/episode");
        let js = index(&r, "/robot_0/joint_states");
        r.handle(ep, 1, 1, &event(0, "e1", 0)).unwrap();
        r.handle(js, 2, 2, &synthetic::joint_state(2, 0)).unwrap();
        // The writer is dropped without close, as if killed.
        let dir = r.current_dir().unwrap().to_owned();
        drop(r);
        assert_eq!(unfinished_bags(tmp.path(), "robot_0"), vec![dir]);
        assert!(unfinished_bags(tmp.path(), "robot_1").is_empty());
    }
}
