//! Publishers of prepared CDR bytes for the recorder's DDS test, the pytest and the load
//! benchmark (feature `node`): a short scripted episode ([`demo_episode`]) and the sustained
//! fleet load of issue 6 ([`fleet_load`]).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use hitl_ros::node::RosNode;
use hitl_ros::qos;
use hitl_tamp_msgs::msg::{
    EpisodeEvent, Literal, ObjectState, ObjectStateArray, Segment, TaskState,
};
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::geometry_msgs::msg::PoseStamped;
use ros2_client::dds::rustdds::{self, DataWriterStatus, StatusEvented};
use ros2_client::QosProfile;

use crate::cdr::{self, CdrError};
use crate::dds::{self, RawEndpointError, RawSample, RawWriter};
use crate::synthetic::{self, FleetMix, Kind, TICK_NS};
use crate::writer::now_ns;

/// Errors of the drivers.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// An endpoint could not be made.
    #[error(transparent)]
    Endpoint(#[from] RawEndpointError),
    /// A message did not encode.
    #[error(transparent)]
    Encode(#[from] CdrError),
    /// DDS refused a write.
    #[error("writing {topic}: {reason}")]
    Write {
        /// The topic.
        topic: String,
        /// Why.
        reason: String,
    },
    /// No subscriber matched a writer in time.
    #[error("no subscriber of {0} matched within the timeout (is the recorder running?)")]
    NotMatched(String),
}

/// Writers by fully qualified topic name.
pub struct Writers {
    _publisher: rustdds::Publisher,
    writers: BTreeMap<String, RawWriter>,
    /// Messages sent per topic.
    pub sent: BTreeMap<String, u64>,
    /// Payload bytes sent per topic.
    pub bytes: BTreeMap<String, u64>,
}

impl std::fmt::Debug for Writers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Writers")
            .field("topics", &self.writers.keys().collect::<Vec<_>>())
            .field("sent", &self.sent)
            .finish_non_exhaustive()
    }
}

impl Writers {
    /// Writers for `(name, type, qos)` triples (names resolved by `node`).
    pub fn new(node: &RosNode, topics: &[(String, &str, QosProfile)]) -> Result<Self, DriverError> {
        let publisher = dds::create_publisher(node)?;
        let mut writers = BTreeMap::new();
        for (name, type_name, qos) in topics {
            let (full, w) = dds::create_raw_writer(node, &publisher, name, type_name, qos)?;
            writers.insert(full, w);
        }
        Ok(Self {
            _publisher: publisher,
            writers,
            sent: BTreeMap::new(),
            bytes: BTreeMap::new(),
        })
    }

    /// Waits until every writer has a matched subscriber, at most `timeout`.
    pub fn wait_matched(&self, timeout: Duration) -> Result<(), DriverError> {
        let deadline = Instant::now() + timeout;
        for (name, w) in &self.writers {
            let mut matched = false;
            while !matched {
                while let Some(status) = w.try_recv_status() {
                    if let DataWriterStatus::PublicationMatched { current, .. } = status {
                        matched = current.count() > 0;
                    }
                }
                if matched {
                    break;
                }
                if Instant::now() > deadline {
                    return Err(DriverError::NotMatched(name.clone()));
                }
                // The status channel has no blocking receive here; re-check every 10 ms.
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        Ok(())
    }

    /// Sends `data` once on `topic` without counting it, for [`Self::warm_up`].
    fn send_uncounted(&self, topic: &str, data: Vec<u8>) -> Result<(), DriverError> {
        let w = self.writers.get(topic).ok_or_else(|| DriverError::Write {
            topic: topic.to_owned(),
            reason: "no writer for this topic".into(),
        })?;
        w.write(RawSample(data), Some(rustdds::Timestamp::now()))
            .map_err(|e| DriverError::Write {
                topic: topic.to_owned(),
                reason: e.to_string(),
            })
    }

    /// Makes sure the subscribers have matched these writers on their side too: a writer sees
    /// its match first, and a volatile reader drops what arrives before it has matched the
    /// writer. One uncounted sample per topic (`samples`), acknowledged by every subscriber,
    /// proves the match; the recorder records these outside any episode.
    pub fn warm_up(
        &self,
        samples: &[(String, Vec<u8>)],
        timeout: Duration,
    ) -> Result<(), DriverError> {
        for (topic, data) in samples {
            self.send_uncounted(topic, data.clone())?;
        }
        if self.wait_acknowledged(timeout) {
            Ok(())
        } else {
            Err(DriverError::NotMatched("(not acknowledged)".into()))
        }
    }

    /// Publishes one serialized message on `topic`, stamped with the source time as
    /// ros2-client's `publish` stamps it (the recorder orders samples around episode events by
    /// it; unstamped, a sample still waiting when START is handled went into the episode).
    pub fn publish(&mut self, topic: &str, data: Vec<u8>) -> Result<(), DriverError> {
        let w = self.writers.get(topic).ok_or_else(|| DriverError::Write {
            topic: topic.to_owned(),
            reason: "no writer for this topic".into(),
        })?;
        let len = data.len() as u64;
        w.write(RawSample(data), Some(rustdds::Timestamp::now()))
            .map_err(|e| DriverError::Write {
                topic: topic.to_owned(),
                reason: e.to_string(),
            })?;
        *self.sent.entry(topic.to_owned()).or_default() += 1;
        *self.bytes.entry(topic.to_owned()).or_default() += len;
        Ok(())
    }

    /// Waits until every subscriber acknowledged everything written, at most `timeout` per
    /// writer; returns whether all did.
    pub fn wait_acknowledged(&self, timeout: Duration) -> bool {
        let mut all = true;
        for w in self.writers.values() {
            all &= w.wait_for_acknowledgments(timeout).unwrap_or(false);
        }
        all
    }
}

fn stamp(ns: u64) -> hitl_tamp_msgs::ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Time {
    hitl_tamp_msgs::ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Time {
        sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
        nanosec: u32::try_from(ns % 1_000_000_000).unwrap_or(0),
    }
}

/// An `episode` event of the demo.
pub fn episode_event(kind: u8, episode_id: &str, robot: &str, outcome: u8) -> EpisodeEvent {
    let mut e = EpisodeEvent {
        event: kind,
        episode_id: episode_id.into(),
        robot: robot.into(),
        task: "square".into(),
        seed: 42,
        mode: 0,
        operator: "scripted".into(),
        outcome,
        message: if kind == EpisodeEvent::END {
            "Attached(square_nut, square_peg) holds".into()
        } else {
            String::new()
        },
        ..EpisodeEvent::default()
    };
    e.header.stamp = stamp(now_ns());
    e
}

/// What [`demo_episode`] sent.
#[derive(Debug)]
pub struct DemoReport {
    /// The episode id.
    pub episode_id: String,
    /// Every message sent, by fully qualified topic, in order (the episode events included).
    pub messages: BTreeMap<String, Vec<Vec<u8>>>,
    /// The writers, kept alive with the report: a reader may not yet have taken what a writer
    /// wrote when the writer leaves, so keep the report until the recorder is done.
    pub writers: Writers,
}

/// The demo's topics in namespace `ns` with their types and the QoS their publishers use.
pub fn demo_topics(ns: &str) -> Vec<(String, &'static str, QosProfile)> {
    let ns = ns.trim_end_matches('/');
    let t = |n: &str, ty, q| (format!("{ns}/{n}"), ty, q);
    vec![
        t("episode", "hitl_tamp_msgs/msg/EpisodeEvent", qos::event()),
        t("segment", "hitl_tamp_msgs/msg/Segment", qos::event()),
        t("joint_states", "sensor_msgs/msg/JointState", qos::sensor()),
        t("ee_pose", "geometry_msgs/msg/PoseStamped", qos::sensor()),
        t(
            "objects/ground_truth",
            "hitl_tamp_msgs/msg/ObjectStateArray",
            qos::sensor(),
        ),
        t("task_state", "hitl_tamp_msgs/msg/TaskState", qos::latched()),
        t(
            "gripper_controller/commands",
            "std_msgs/msg/Float64MultiArray",
            qos::command(),
        ),
        t(
            "camera/front/image_raw",
            "sensor_msgs/msg/Image",
            qos::sensor(),
        ),
        t(
            "camera/front/points",
            "sensor_msgs/msg/PointCloud2",
            qos::sensor(),
        ),
    ]
}

/// Publishes a short episode in namespace `ns`: START, a HUMAN segment's START and END around
/// `n` joint states, poses, object arrays, task states, gripper commands and images and one
/// small point cloud, then END (outcome SUCCESS) when `finish`. Waits for the recorder to
/// match and acknowledge before END, so every message belongs to the episode.
pub fn demo_episode(
    node: &RosNode,
    ns: &str,
    episode_id: &str,
    n: u64,
    finish: bool,
    timeout: Duration,
) -> Result<DemoReport, DriverError> {
    let topics = demo_topics(ns);
    let name = |i: usize| topics[i].0.clone();
    let robot = ns.trim_matches('/').to_owned();
    let mut w = Writers::new(node, &topics)?;
    w.wait_matched(timeout)?;
    let warm: Vec<(String, Vec<u8>)> = vec![
        (name(1), cdr::encode(&Segment::default())?),
        (name(2), synthetic::joint_state(now_ns(), 0)),
        (name(3), cdr::encode(&PoseStamped::default())?),
        (name(4), cdr::encode(&ObjectStateArray::default())?),
        (name(5), cdr::encode(&TaskState::default())?),
        (
            name(6),
            synthetic::CdrWriter::new().len(0).u32(0).f64s(&[]).finish(),
        ),
        (name(7), synthetic::image(now_ns(), 0, 84, 84)),
        (name(8), synthetic::point_cloud(now_ns(), 0, 8, 8)),
    ];
    w.warm_up(&warm, timeout)?;
    let mut messages: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    let mut send = |w: &mut Writers, topic: String, data: Vec<u8>| {
        messages
            .entry(topic.clone())
            .or_default()
            .push(data.clone());
        w.publish(&topic, data)
    };
    send(
        &mut w,
        name(0),
        cdr::encode(&episode_event(EpisodeEvent::START, episode_id, &robot, 0))?,
    )?;
    // Let the START be acknowledged first, so the data below falls inside the episode.
    w.wait_acknowledged(timeout);
    let segment = |event| Segment {
        episode_id: episode_id.into(),
        segment_index: 0,
        kind: Segment::HUMAN,
        event,
        action: "attach".into(),
        action_args: vec!["square_nut".into(), "square_peg".into()],
        success: event == Segment::END,
        ..Segment::default()
    };
    send(&mut w, name(1), cdr::encode(&segment(Segment::START))?)?;
    // The segment's START too, so the data below is logged after it.
    w.wait_acknowledged(timeout);
    for k in 0..n {
        let t = now_ns();
        send(&mut w, name(2), synthetic::joint_state(t, k))?;
        let mut pose = PoseStamped::default();
        pose.header.stamp = stamp(t);
        pose.pose.position.x = 0.4 + 0.001 * k as f64;
        pose.pose.orientation.w = 1.0;
        send(&mut w, name(3), cdr::encode(&pose)?)?;
        let mut objects = ObjectStateArray::default();
        objects.header.stamp = stamp(t);
        objects.objects.push(ObjectState {
            name: "square_nut".into(),
            kind: "square_nut".into(),
            ..ObjectState::default()
        });
        send(&mut w, name(4), cdr::encode(&objects)?)?;
        let state = TaskState {
            task: "square".into(),
            seed: 42,
            step: k,
            holding: if k + 1 == n {
                vec![Literal {
                    predicate: "Attached".into(),
                    args: vec!["square_nut".into(), "square_peg".into()],
                    negated: false,
                }]
            } else {
                Vec::new()
            },
            success: k + 1 == n,
            ..TaskState::default()
        };
        send(&mut w, name(5), cdr::encode(&state)?)?;
        let grip = synthetic::CdrWriter::new()
            .len(0)
            .u32(0)
            .f64s(&[if k < n / 2 { 1.0 } else { -1.0 }])
            .finish();
        send(&mut w, name(6), grip)?;
        send(&mut w, name(7), synthetic::image(t, k, 84, 84))?;
        // Steps 10 ms apart, as a robot publishes them (its streams interleave in time).
        std::thread::sleep(Duration::from_millis(10));
    }
    send(&mut w, name(8), synthetic::point_cloud(now_ns(), 0, 64, 48))?;
    send(&mut w, name(1), cdr::encode(&segment(Segment::END))?)?;
    w.wait_acknowledged(timeout);
    if !finish {
        return Ok(DemoReport {
            episode_id: episode_id.to_owned(),
            messages,
            writers: w,
        });
    }
    send(
        &mut w,
        name(0),
        cdr::encode(&episode_event(EpisodeEvent::END, episode_id, &robot, 0))?,
    )?;
    w.wait_acknowledged(timeout);
    Ok(DemoReport {
        episode_id: episode_id.to_owned(),
        messages,
        writers: w,
    })
}

/// What [`fleet_load`] sent.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadReport {
    /// Messages sent per topic (episode events excluded).
    pub sent: BTreeMap<String, u64>,
    /// Payload bytes sent per topic (episode events excluded).
    pub bytes: BTreeMap<String, u64>,
    /// Wall time of the load phase, s.
    pub elapsed_s: f64,
    /// 10 ms ticks whose messages went out more than one tick late.
    pub late_ticks: u64,
    /// Whether every writer had its messages acknowledged at the end.
    pub acknowledged: bool,
}

/// Publishes the fleet mix of `robots` robots (`/robot_<i>/...`: joint states at 100 Hz, two
/// images at 20 Hz, a cloud at 1 Hz) for `seconds`, in real time, framed by an episode START
/// and END per robot.
pub fn fleet_load(
    node: &RosNode,
    mix: FleetMix,
    seconds: f64,
    timeout: Duration,
) -> Result<LoadReport, DriverError> {
    let mut topics: Vec<(String, &str, QosProfile)> = mix
        .topics()
        .into_iter()
        .map(|(n, k)| (n, k.type_name(), qos::sensor()))
        .collect();
    for r in 0..mix.robots {
        topics.push((
            format!("/robot_{r}/episode"),
            "hitl_tamp_msgs/msg/EpisodeEvent",
            qos::event(),
        ));
    }
    let mut w = Writers::new(node, &topics)?;
    w.wait_matched(timeout)?;
    let payloads: Vec<(String, Kind, Vec<u8>)> = mix
        .topics()
        .into_iter()
        .map(|(n, k)| {
            let data = mix.message(k, now_ns(), 0);
            (n, k, data)
        })
        .collect();
    let warm: Vec<(String, Vec<u8>)> = payloads
        .iter()
        .map(|(n, _, d)| (n.clone(), d.clone()))
        .collect();
    w.warm_up(&warm, timeout)?;
    for r in 0..mix.robots {
        let e = episode_event(
            EpisodeEvent::START,
            &format!("load-{r}"),
            &format!("robot_{r}"),
            0,
        );
        w.publish(&format!("/robot_{r}/episode"), cdr::encode(&e)?)?;
    }
    w.wait_acknowledged(timeout);
    let ticks = (seconds * 1e9 / TICK_NS as f64).round() as u64;
    let t0 = Instant::now();
    let mut late_ticks = 0;
    for tick in 0..ticks {
        let due = t0 + Duration::from_nanos(tick * TICK_NS);
        let now = Instant::now();
        if due > now {
            // Pacing at the mix's real rate.
            std::thread::sleep(due - now);
        } else if now - due > Duration::from_nanos(TICK_NS) {
            late_ticks += 1;
        }
        for (name, kind, data) in &payloads {
            if tick % kind.period_ticks() == 0 {
                w.publish(name, data.clone())?;
            }
        }
    }
    let elapsed_s = t0.elapsed().as_secs_f64();
    let acknowledged = w.wait_acknowledged(timeout);
    let data_topic = |(k, _): &(&String, &u64)| !k.ends_with("/episode");
    let sent = w
        .sent
        .iter()
        .filter(data_topic)
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    let bytes = w
        .bytes
        .iter()
        .filter(data_topic)
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    for r in 0..mix.robots {
        let e = episode_event(
            EpisodeEvent::END,
            &format!("load-{r}"),
            &format!("robot_{r}"),
            0,
        );
        w.publish(&format!("/robot_{r}/episode"), cdr::encode(&e)?)?;
    }
    w.wait_acknowledged(timeout);
    Ok(LoadReport {
        sent,
        bytes,
        elapsed_s,
        late_ticks,
        acknowledged,
    })
}
