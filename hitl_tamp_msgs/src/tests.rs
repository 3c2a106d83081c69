//! Unit tests of the generated code: defaults, constants, names, bounds, and the CDR encoding
//! of every grammar construct (fixture types from `tests/grammar_fixture/`).

use byteorder::LittleEndian;
use serde::{Deserialize, Serialize};

use crate::grammar_fixture::{action as fx_action, msg as fx, srv as fx_srv};
use crate::runtime::{byte_seq, fixed_array, BoundKind};
use crate::{action, msg, srv, std_ext, RosAction, RosService, RosTypeName, Validate, WString};

fn cdr<T: Serialize>(value: &T) -> Vec<u8> {
    cdr_encoding::to_vec::<T, LittleEndian>(value).expect("serialize")
}

fn uncdr<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> T {
    let (value, consumed) =
        cdr_encoding::from_bytes::<T, LittleEndian>(bytes).expect("deserialize");
    assert_eq!(consumed, bytes.len(), "all bytes consumed");
    value
}

#[test]
fn defaults_follow_the_idl() {
    let e = fx::Everything::default();
    assert!(e.flag);
    assert_eq!((e.b, e.c, e.i8, e.u64), (7, 65, -8, u64::MAX));
    assert_eq!((e.f32, e.f64), (0.25, -1500.0));
    assert_eq!(e.s, "quoted \"text\"");
    assert_eq!(e.short_s, "abc");
    assert_eq!(e.ws, WString::from("wide"));
    assert_eq!(e.short_ws, WString::default());
    assert_eq!(e.fixed_ints, [1, 2, 3]);
    assert_eq!(e.big_fixed, [0.0; 40]);
    assert_eq!(e.fixed_strings, ["a".to_owned(), "b".to_owned()]);
    assert_eq!(e.fixed_bytes, [0; 4]);
    assert_eq!(e.bytes, vec![1, 2]);
    assert!(e.bounded_bytes.is_empty());
    assert_eq!(e.bounded_ints, vec![5]);
    assert_eq!(e.inner.label, "in");
    assert_eq!(e.inner_pair[1].label, "in");
    assert_eq!(e.r#type, 3);
    assert!(!e.self_);
    assert_eq!(fx_action::CountGoal::default().target, 10);

    let o = msg::ObjectState::default();
    assert_eq!((o.confidence, o.fitness, o.inlier_rmse_m), (1.0, 1.0, 0.0));
    assert_eq!(o.status, msg::ObjectState::VISIBLE);
    assert_eq!(
        o.pose.orientation.w, 1.0,
        "nested standard defaults are theirs"
    );
    assert_eq!(srv::PlanTampRequest::default().time_budget_s, 2.0);
    let g = action::RunEpisodeGoal::default();
    assert_eq!(
        (g.mode, g.time_limit_s, g.record),
        (action::RunEpisodeGoal::HUMAN, 600.0, true)
    );
}

#[test]
fn constants_are_associated_consts() {
    assert_eq!(fx::Everything::NEG, -7);
    assert_eq!(fx::Everything::GREETING, "hello # not a comment");
    assert_eq!(fx::Everything::HALF, 0.5);
    const { assert!(fx::Everything::YES) };
    assert_eq!(fx::Everything::WIDE, "wïde");
    assert_eq!(fx::Everything::BIG, u64::MAX);
    assert_eq!(msg::ObjectState::UNMATCHED, 3);
    assert_eq!(srv::PlanTampResponse::INVALID_REQUEST, 3);
    assert_eq!(srv::ResetSceneRequest::L2, 2);
    assert_eq!(action::RunEpisodeResult::INVALID_GOAL, 7);
    assert_eq!(action::RunEpisodeFeedback::POLICY, 4);
    assert_eq!(msg::PlanAction::GRIPPER_CLOSE, 2);
    assert_eq!(
        std_ext::controller_manager_msgs::srv::SwitchControllerRequest::FORCE_AUTO,
        4
    );
    assert_eq!(std_ext::sensor_msgs::msg::PointField::FLOAT64, 8);
}

#[test]
fn ros_type_names() {
    assert_eq!(
        msg::ObjectState::ros_type_name(),
        "hitl_tamp_msgs/msg/ObjectState"
    );
    assert_eq!(
        msg::ObjectStateArray::dds_type_name(),
        "hitl_tamp_msgs::msg::dds_::ObjectStateArray_"
    );
    assert_eq!(
        srv::PlanTampRequest::ros_type_name(),
        "hitl_tamp_msgs/srv/PlanTamp_Request"
    );
    assert_eq!(
        srv::PlanTampResponse::dds_type_name(),
        "hitl_tamp_msgs::srv::dds_::PlanTamp_Response_"
    );
    assert_eq!(
        <srv::PlanTamp as RosService>::ros_type_name(),
        "hitl_tamp_msgs/srv/PlanTamp"
    );
    assert_eq!(<srv::EnqueueRobot as RosService>::NAME, "EnqueueRobot");
    assert_eq!(
        <action::RunEpisode as RosAction>::ros_type_name(),
        "hitl_tamp_msgs/action/RunEpisode"
    );
    assert_eq!(
        action::RunEpisodeGoal::ros_type_name(),
        "hitl_tamp_msgs/action/RunEpisode_Goal"
    );
    assert_eq!(
        action::RunEpisodeSendGoalRequest::ros_type_name(),
        "hitl_tamp_msgs/action/RunEpisode_SendGoal_Request"
    );
    assert_eq!(
        action::RunEpisodeFeedbackMessage::ros_type_name(),
        "hitl_tamp_msgs/action/RunEpisode_FeedbackMessage"
    );
    assert_eq!(
        std_ext::controller_manager_msgs::srv::SwitchControllerResponse::ros_type_name(),
        "controller_manager_msgs/srv/SwitchController_Response"
    );
    assert_eq!(
        std_ext::sensor_msgs::msg::PointCloud2::ros_type_name(),
        "sensor_msgs/msg/PointCloud2"
    );
}

#[cfg(feature = "ros2-client")]
#[test]
fn ros2_client_names() {
    use crate::RosMessage;
    let t = msg::ObjectStateArray::message_type_name();
    assert_eq!(
        (t.package_name(), t.type_name()),
        ("hitl_tamp_msgs", "ObjectStateArray")
    );
    assert_eq!(t.dds_msg_type(), msg::ObjectStateArray::dds_type_name());
    let s = srv::PlanTamp::service_type_name();
    assert_eq!(
        (s.package_name(), s.type_name()),
        ("hitl_tamp_msgs", "PlanTamp")
    );
    let a = action::RunEpisode::action_type_name();
    assert_eq!(
        (a.package_name(), a.type_name()),
        ("hitl_tamp_msgs", "RunEpisode")
    );
    let sw = std_ext::controller_manager_msgs::srv::SwitchController::service_type_name();
    assert_eq!(sw.package_name(), "controller_manager_msgs");

    fn is_message<T: ros2_client::Message>() {}
    is_message::<msg::FleetStatus>();
    is_message::<action::RunEpisodeGoal>();
    is_message::<std_ext::sensor_msgs::msg::Image>();
}

#[test]
fn validate_reports_the_path_of_the_first_violation() {
    let mut e = fx::Everything::default();
    assert_eq!(e.validate(), Ok(()));

    e.short_s = "123456789".into();
    let err = e.validate().unwrap_err();
    assert_eq!(
        (err.path.as_str(), err.kind, err.bound, err.actual),
        ("short_s", BoundKind::StringBytes, 8, 9)
    );
    e.short_s.clear();

    e.bounded_ints = vec![1, 2, 3, 4];
    let err = e.validate().unwrap_err();
    assert_eq!(
        (err.path.as_str(), err.kind),
        ("bounded_ints", BoundKind::SequenceLength)
    );
    e.bounded_ints.clear();

    e.bounded_strings = vec!["ok".into(), "long".into()];
    assert_eq!(e.validate().unwrap_err().path, "bounded_strings[1]");
    e.bounded_strings.clear();

    e.inners = vec![
        fx::Inner::default(),
        fx::Inner {
            label: "toolong".into(),
            value: 1,
        },
    ];
    let err = e.validate().unwrap_err();
    assert_eq!(err.path, "inners[1].label");
    assert_eq!(
        err.to_string(),
        "inners[1].label: string length in bytes is 7, more than the bound 4"
    );
    e.inners.clear();

    e.inner_pair[0].label = "12345".into();
    assert_eq!(e.validate().unwrap_err().path, "inner_pair[0].label");
    e.inner_pair[0].label.clear();

    e.short_ws = WString::from("wïde!"); // 5 UTF-16 units
    let err = e.validate().unwrap_err();
    assert_eq!(
        (err.path.as_str(), err.kind, err.actual),
        ("short_ws", BoundKind::WStringUnits, 5)
    );
    e.short_ws = WString::from("𝄞𝄞"); // 4 units (two surrogate pairs)
    assert_eq!(e.validate(), Ok(()));

    let mut plan = srv::PlanTampResponse::default();
    plan.plan.push(msg::PlanAction::default());
    plan.plan[0].effects.push(msg::Literal {
        predicate: "Attached".into(),
        args: vec!["a".into(); 9],
        negated: false,
    });
    assert_eq!(plan.validate().unwrap_err().path, "plan[0].effects[0].args");
}

#[test]
fn fixed_arrays_have_no_length_prefix() {
    #[derive(Serialize, Deserialize, Debug, PartialEq)]
    struct A {
        #[serde(with = "fixed_array")]
        a: [u16; 3],
        #[serde(with = "fixed_array")]
        s: [String; 2],
    }
    let v = A {
        a: [1, 2, 3],
        s: ["x".into(), String::new()],
    };
    let bytes = cdr(&v);
    assert_eq!(
        bytes,
        [1, 0, 2, 0, 3, 0, 0, 0, 2, 0, 0, 0, b'x', 0, 0, 0, 1, 0, 0, 0, 0]
    );
    assert_eq!(uncdr::<A>(&bytes), v);
    // JSON: exactly N elements.
    assert!(serde_json::from_str::<A>(r#"{"a":[1,2],"s":["",""]}"#).is_err());
    assert!(serde_json::from_str::<A>(r#"{"a":[1,2,3,4],"s":["",""]}"#).is_err());
    assert_eq!(
        serde_json::from_str::<A>(r#"{"a":[1,2,3],"s":["x",""]}"#).unwrap(),
        v
    );
}

#[test]
fn byte_sequences_encode_like_plain_u8_sequences() {
    #[derive(Serialize, Deserialize, Debug, PartialEq)]
    struct Fast {
        lead: u8,
        #[serde(with = "byte_seq")]
        data: Vec<u8>,
        tail: u32,
    }
    #[derive(Serialize, Deserialize, Debug, PartialEq)]
    struct Plain {
        lead: u8,
        data: Vec<u8>,
        tail: u32,
    }
    for len in [0usize, 1, 3, 4, 5, 1000] {
        let data: Vec<u8> = (0..len).map(|i| (i * 7) as u8).collect();
        let fast = Fast {
            lead: 9,
            data: data.clone(),
            tail: 0xdead_beef,
        };
        let plain = Plain {
            lead: 9,
            data,
            tail: 0xdead_beef,
        };
        let bytes = cdr(&fast);
        assert_eq!(bytes, cdr(&plain), "len {len}");
        assert_eq!(uncdr::<Fast>(&bytes), fast);
    }
    // JSON carries bytes as numbers both ways.
    let json = serde_json::to_string(&Fast {
        lead: 1,
        data: vec![1, 255],
        tail: 2,
    })
    .unwrap();
    assert_eq!(json, r#"{"lead":1,"data":[1,255],"tail":2}"#);
    assert_eq!(
        serde_json::from_str::<Fast>(&json).unwrap().data,
        vec![1, 255]
    );
}

#[test]
fn wstring_is_utf16_units() {
    let w = WString::from("aé𝄞");
    let bytes = cdr(&w);
    // u32 count of UTF-16 units (4), then the units.
    assert_eq!(
        bytes,
        [4, 0, 0, 0, b'a', 0, 0xe9, 0, 0x34, 0xd8, 0x1e, 0xdd]
    );
    assert_eq!(uncdr::<WString>(&bytes), w);
    // An unpaired surrogate is rejected, not replaced.
    let bad = [1u8, 0, 0, 0, 0x34, 0xd8];
    assert!(cdr_encoding::from_bytes::<WString, LittleEndian>(&bad).is_err());
}

#[test]
fn empty_parts_serialize_to_one_byte() {
    let r = fx_srv::NothingRequest::default();
    assert_eq!(cdr(&r), [0]);
    assert_eq!(cdr(&fx_srv::NothingResponse::default()), [0]);
}

#[test]
fn every_construct_round_trips_through_cdr_and_json() {
    let mut e = fx::Everything::default();
    e.big_fixed[39] = 39.5;
    e.fixed_bytes = [1, 2, 3, 4];
    e.bounded_bytes = vec![9, 8, 7];
    e.bounded_strings = vec!["abc".into()];
    e.inners = vec![fx::Inner {
        label: "x".into(),
        value: -4,
    }];
    e.point.z = 2.5;
    e.short_ws = WString::from("é");
    let bytes = cdr(&e);
    assert_eq!(uncdr::<fx::Everything>(&bytes), e);
    let json = serde_json::to_string(&e).unwrap();
    assert!(
        json.contains(r#""type":3"#) && json.contains(r#""self":false"#),
        "{json}"
    );
    assert_eq!(serde_json::from_str::<fx::Everything>(&json).unwrap(), e);

    // The action wrappers nest the parts.
    let send = fx_action::CountSendGoalRequest {
        goal_id: Default::default(),
        goal: fx_action::CountGoal { target: 3 },
    };
    let bytes = cdr(&send);
    assert_eq!(bytes.len(), 16 + 4);
    assert_eq!(&bytes[16..], 3i32.to_le_bytes());
}

#[test]
fn point_cloud_data_decodes_in_bulk_and_matches_the_standard_type() {
    use ros2_interfaces_jazzy_serde::sensor_msgs::msg as jazzy;
    let ours = std_ext::sensor_msgs::msg::PointCloud2 {
        height: 1,
        width: 3,
        fields: vec![std_ext::sensor_msgs::msg::PointField {
            name: "x".into(),
            offset: 0,
            datatype: std_ext::sensor_msgs::msg::PointField::FLOAT32,
            count: 1,
        }],
        point_step: 4,
        row_step: 12,
        data: (0..12).collect(),
        is_dense: true,
        ..Default::default()
    };
    let theirs = jazzy::PointCloud2 {
        header: ours.header.clone(),
        height: 1,
        width: 3,
        fields: vec![jazzy::PointField {
            name: "x".into(),
            offset: 0,
            datatype: 7,
            count: 1,
        }],
        is_bigendian: false,
        point_step: 4,
        row_step: 12,
        data: (0..12).collect(),
        is_dense: true,
    };
    assert_eq!(cdr(&ours), cdr(&theirs));
    assert_eq!(
        uncdr::<std_ext::sensor_msgs::msg::PointCloud2>(&cdr(&theirs)),
        ours
    );
}
