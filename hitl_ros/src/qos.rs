//! QoS presets shared by every node, so that both ends of a topic ask for compatible QoS.
//!
//! ros2-client's default subscription QoS is best-effort (and a best-effort reader never gets
//! retransmissions), so every preset here is explicitly **reliable**; use the same preset on
//! both sides. A reliable writer also serves best-effort readers, but a best-effort writer never
//! matches a reliable reader, and a transient-local reader needs a transient-local writer.
//!
//! | preset | reliability | durability | history | for |
//! |---|---|---|---|---|
//! | [`sensor`] | reliable | volatile | keep last 10 | `joint_states`, `ee_pose`; the writers of clouds and images |
//! | [`camera_reader`] | best effort | volatile | keep last 2 | readers of clouds and images (perception, the phone page, the recorder) |
//! | [`command`] | reliable | volatile | keep last 10 | controller commands, twists, gripper |
//! | [`latched`] | reliable | transient local | keep last 1 | `task_state`, `/fleet/status`: late joiners get the last value |
//! | [`event`] | reliable | transient local | keep last 100 | `segment`: a recorder that starts late still gets recent events |
//! | [`service`] | reliable | volatile | keep last 10 | service requests and replies |
//! | [`action_server`] / [`action_client`] | as ROS 2: services + reliable feedback + transient-local status | | | actions |

use ros2_client::{
    action::{ActionClientQosPolicies, ActionServerQosPolicies},
    qos::{Durability, History, Reliability, WhenFull},
    QosProfile,
};
use thiserror::Error;

use crate::params::{ParamDecl, ParamError, Params};

/// How long a reliable `publish` waits for room in a full send window before it reports
/// `WouldBlock`.
pub const WHEN_FULL: WhenFull = WhenFull::Wait(std::time::Duration::from_millis(100));

fn reliable(durability: Durability, depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WHEN_FULL,
        })
        .durability(durability)
        .history(History::KeepLast { depth })
}

/// Sensor streams (joint states, poses, clouds, images): reliable, volatile, keep last 10.
pub fn sensor() -> QosProfile {
    reliable(Durability::Volatile, 10)
}

/// Readers of camera images and clouds: best effort, volatile, keep last 2 (ROS's sensor-data
/// profile, shallower). A best-effort reader of a reliable writer takes what arrives and never
/// acknowledges, so a reader that falls behind on 4.9 MB clouds loses frames instead of filling
/// the robot's send window (issue 15).
pub fn camera_reader() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::BestEffort)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 2 })
}

/// Commands (controller set-points, twists, gripper): reliable, volatile, keep last 10.
pub fn command() -> QosProfile {
    reliable(Durability::Volatile, 10)
}

/// Latched status (`task_state`, `/fleet/status`): reliable, transient local, keep last 1, so
/// a subscriber that starts later still receives the current value.
pub fn latched() -> QosProfile {
    reliable(Durability::TransientLocal, 1)
}

/// Discrete events that a late subscriber must still see (`segment`): reliable, transient
/// local, keep last 100.
pub fn event() -> QosProfile {
    reliable(Durability::TransientLocal, 100)
}

/// Service requests and replies (as `rmw_qos_profile_services_default`): reliable, volatile,
/// keep last 10.
pub fn service() -> QosProfile {
    reliable(Durability::Volatile, 10)
}

/// Action server QoS as in ROS 2: the three services use [`service`], feedback is reliable
/// volatile keep last 10, status is reliable transient local keep last 1.
pub fn action_server() -> ActionServerQosPolicies {
    ActionServerQosPolicies {
        goal_service: service(),
        result_service: service(),
        cancel_service: service(),
        feedback_publisher: reliable(Durability::Volatile, 10),
        status_publisher: reliable(Durability::TransientLocal, 1),
    }
}

/// Action client QoS matching [`action_server`].
pub fn action_client() -> ActionClientQosPolicies {
    ActionClientQosPolicies {
        goal_service: service(),
        result_service: service(),
        cancel_service: service(),
        feedback_subscription: reliable(Durability::Volatile, 10),
        status_subscription: reliable(Durability::TransientLocal, 1),
    }
}

/// A short description of a profile, e.g. `reliable, transient_local, keep last 1`.
pub fn describe(profile: &QosProfile) -> String {
    let reliability = match profile.reliability {
        Reliability::Reliable { .. } => "reliable",
        Reliability::BestEffort => "best_effort",
    };
    let durability = match profile.durability {
        Durability::Volatile => "volatile",
        Durability::TransientLocal => "transient_local",
    };
    let history = match profile.history {
        History::KeepLast { depth } => format!("keep last {depth}"),
        History::KeepAll => "keep all".to_owned(),
    };
    format!("{reliability}, {durability}, {history}")
}

/// A QoS that parameters ask for, or why not.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum QosError {
    /// An unknown reliability name.
    #[error("qos_reliability `{0}`: use reliable or best_effort")]
    Reliability(String),
    /// An unknown durability name.
    #[error("qos_durability `{0}`: use volatile or transient_local")]
    Durability(String),
    /// A depth below 1.
    #[error("qos_depth {0}: must be at least 1")]
    Depth(i64),
}

/// Builds a profile from names as used on the command line: `reliable`/`best_effort`,
/// `volatile`/`transient_local`, and a keep-last depth ≥ 1.
pub fn profile(reliability: &str, durability: &str, depth: i64) -> Result<QosProfile, QosError> {
    let reliability = match reliability {
        "reliable" => Reliability::Reliable {
            when_full: WHEN_FULL,
        },
        "best_effort" => Reliability::BestEffort,
        other => return Err(QosError::Reliability(other.to_owned())),
    };
    let durability = match durability {
        "volatile" => Durability::Volatile,
        "transient_local" => Durability::TransientLocal,
        other => return Err(QosError::Durability(other.to_owned())),
    };
    let depth = usize::try_from(depth)
        .ok()
        .filter(|d| *d >= 1)
        .ok_or(QosError::Depth(depth))?;
    Ok(QosProfile::publisher_default()
        .reliability(reliability)
        .durability(durability)
        .history(History::KeepLast { depth }))
}

/// Parameter declarations `qos_reliability`, `qos_durability` and `qos_depth` for a node that
/// lets users choose a topic's QoS (defaults: reliable, volatile, 10).
pub fn qos_params() -> Vec<ParamDecl> {
    vec![
        ParamDecl::string("qos_reliability", "reliable")
            .one_of(&["reliable", "best_effort"])
            .describe("QoS reliability; use the same on both sides (a best-effort writer never matches a reliable reader)."),
        ParamDecl::string("qos_durability", "volatile")
            .one_of(&["volatile", "transient_local"])
            .describe("QoS durability; transient_local keeps the last qos_depth samples for late subscribers."),
        ParamDecl::integer("qos_depth", 10)
            .range_i64(1, 10_000)
            .describe("QoS history depth (keep last N)."),
    ]
}

/// The profile chosen by the parameters of [`qos_params`].
pub fn profile_from_params(params: &Params) -> Result<QosProfile, QosFromParamsError> {
    Ok(profile(
        params.str("qos_reliability")?,
        params.str("qos_durability")?,
        params.i64("qos_depth")?,
    )?)
}

/// Why [`profile_from_params`] failed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum QosFromParamsError {
    /// The node did not declare [`qos_params`].
    #[error(transparent)]
    Param(#[from] ParamError),
    /// The values do not make a profile.
    #[error(transparent)]
    Qos(#[from] QosError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_reliable() {
        for p in [sensor(), command(), latched(), event(), service()] {
            assert!(
                matches!(p.reliability, Reliability::Reliable { .. }),
                "{p:?}"
            );
        }
        assert_eq!(latched().durability, Durability::TransientLocal);
        assert_eq!(sensor().durability, Durability::Volatile);
        let a = action_server();
        let c = action_client();
        assert_eq!(a.status_publisher, c.status_subscription);
        assert_eq!(a.feedback_publisher, c.feedback_subscription);
        assert_eq!(a.goal_service, c.goal_service);
    }

    #[test]
    fn descriptions() {
        assert_eq!(
            describe(&latched()),
            "reliable, transient_local, keep last 1"
        );
        assert_eq!(
            describe(&profile("best_effort", "volatile", 5).unwrap()),
            "best_effort, volatile, keep last 5"
        );
    }

    #[test]
    fn profiles_from_names() {
        let p = profile("best_effort", "transient_local", 3).unwrap();
        assert_eq!(p.reliability, Reliability::BestEffort);
        assert_eq!(p.durability, Durability::TransientLocal);
        assert_eq!(p.history, History::KeepLast { depth: 3 });
        assert_eq!(profile("reliable", "volatile", 10).unwrap(), command());
        assert!(matches!(
            profile("sure", "volatile", 1),
            Err(QosError::Reliability(_))
        ));
        assert!(matches!(
            profile("reliable", "forever", 1),
            Err(QosError::Durability(_))
        ));
        assert!(matches!(
            profile("reliable", "volatile", 0),
            Err(QosError::Depth(0))
        ));
    }

    #[test]
    fn profile_from_declared_params() {
        let params = Params::from_decls(qos_params()).unwrap();
        assert_eq!(profile_from_params(&params).unwrap(), command());
        let none = Params::from_decls(Vec::new()).unwrap();
        assert!(matches!(
            profile_from_params(&none),
            Err(QosFromParamsError::Param(_))
        ));
    }
}
