//! `hitl_topic`: echo or publish a topic as JSON lines, a small `ros2 topic` for the message
//! types of this project. It is a real ROS 2 node: `--ros-args` (namespace, remaps, parameters,
//! params files, log levels) and `ROS_DOMAIN_ID` are handled by hitl_ros.
//!
//! ```text
//! hitl_topic echo <topic> <type> [--count N]
//! hitl_topic pub <topic> <type> <json> [--rate-hz R] [--count N]
//! hitl_topic types
//! ```
//!
//! Exit status: 0 done, 1 error (usage, parameters, JSON, DDS), 3 timed out (`timeout_s`),
//! 130 interrupted (SIGINT/SIGTERM).

#[path = "json.rs"]
mod json;

use std::{
    io::Write as _,
    process::ExitCode,
    time::{Duration, Instant},
};

use anyhow::{bail, Context as _, Result};
use futures::{FutureExt as _, StreamExt as _};
use hitl_ros::{
    config::{NodeConfig, NodeSpec},
    isolation::Isolation,
    node::{create_node, RosNode},
    params::{ParamDecl, ParamValue, Params},
    qos,
};
use hitl_tamp_msgs::{msg as hitl, Validate};
use ros2_client::{Message, MessageTypeName};
use ros2_interfaces_jazzy_serde::{
    geometry_msgs::msg as geometry_msgs, sensor_msgs::msg as sensor_msgs, std_msgs::msg as std_msgs,
};
use serde::{de::DeserializeOwned, Serialize};
use smol::channel::Receiver;

const USAGE: &str = "hitl_topic echo <topic> <type> [--count N]
       hitl_topic pub <topic> <type> <json> [--rate-hz R] [--count N]
       hitl_topic types";

fn spec() -> NodeSpec {
    NodeSpec::new(
        "hitl_topic",
        "Echo a topic as JSON lines on stdout, or publish JSON messages on it. JSON fields \
         override the message's defaults ({\"twist\": {\"linear\": {\"x\": 0.1}}} is a whole \
         TwistStamped); unknown fields are errors; items of arrays of messages must be complete. Run `hitl_topic types` for the supported types.",
    )
    .usage(USAGE)
    .params(qos::qos_params())
    .params([
        ParamDecl::integer("count", 0)
            .range_i64(0, i64::MAX)
            .describe("echo: exit after this many messages; pub: publish this many. 0 = no limit. Also --count N."),
        ParamDecl::double("rate_hz", 1.0)
            .units("Hz")
            .range_f64(0.001, 100_000.0)
            .describe("pub: publishing rate. Also --rate-hz R."),
        ParamDecl::double("timeout_s", 0.0)
            .units("s")
            .range_f64(0.0, 86_400.0)
            .describe("echo: fail (exit 3) if `count` messages have not arrived in time; pub: the longest wait for `wait_subscribers`. 0 = no limit."),
        ParamDecl::integer("wait_subscribers", 0)
            .range_i64(0, 10_000)
            .describe("pub: wait until this many subscriptions have matched before the first message, so none misses it."),
        ParamDecl::double("linger_s", 1.0)
            .units("s")
            .range_f64(0.0, 3_600.0)
            .describe("pub: after the last message, keep serving for up to this long (reliable retransmissions, transient_local late joiners); leaves early once subscriptions matched and all of them left."),
        ParamDecl::bool("stamp_now", false)
            .describe("pub: set header.stamp to the current ROS time on every message (types with a header)."),
    ])
}

/// Outcome of a command.
enum Done {
    Ok,
    TimedOut(String),
    Interrupted,
}

type EchoFn = fn(&NodeConfig, &str, MessageTypeName, &Receiver<()>) -> Result<Done>;
type PubFn = fn(&NodeConfig, &str, MessageTypeName, &str, &Receiver<()>) -> Result<Done>;

/// One supported message type.
struct TypeEntry {
    package: &'static str,
    name: &'static str,
    echo: EchoFn,
    publish: PubFn,
}

impl TypeEntry {
    fn full_name(&self) -> String {
        format!("{}/msg/{}", self.package, self.name)
    }
}

/// The bounds a message type declares (`string<=64`, `T[<=8]`), checked before publishing.
trait Bounded {
    fn check_bounds(&self) -> Result<()>;
}

macro_rules! unbounded {
    ($($ty:ty),* $(,)?) => {
        $(impl Bounded for $ty {
            fn check_bounds(&self) -> Result<()> {
                Ok(())
            }
        })*
    };
}

macro_rules! bounded {
    ($($ty:ty),* $(,)?) => {
        $(impl Bounded for $ty {
            fn check_bounds(&self) -> Result<()> {
                Validate::validate(self).map_err(|e| anyhow::anyhow!("the message breaks a bound of its type: {e}"))
            }
        })*
    };
}

unbounded![
    geometry_msgs::Twist,
    geometry_msgs::TwistStamped,
    geometry_msgs::Pose,
    geometry_msgs::PoseStamped,
    sensor_msgs::JointState,
    std_msgs::Float64MultiArray,
    std_msgs::String,
    std_msgs::Bool,
    std_msgs::Empty,
];

bounded![
    hitl::ObjectState,
    hitl::ObjectStateArray,
    hitl::Literal,
    hitl::TaskState,
    hitl::PlanAction,
    hitl::Segment,
    hitl::RobotStatus,
    hitl::FleetStatus,
];

macro_rules! types {
    ($($package:literal / $name:literal => $ty:ty),* $(,)?) => {
        &[$(TypeEntry { package: $package, name: $name, echo: echo::<$ty>, publish: publish::<$ty> }),*]
    };
}

/// The supported types. Adding one is one line here (and one in `bounded!`/`unbounded!`).
const TYPES: &[TypeEntry] = types![
    "geometry_msgs" / "Twist" => geometry_msgs::Twist,
    "geometry_msgs" / "TwistStamped" => geometry_msgs::TwistStamped,
    "geometry_msgs" / "Pose" => geometry_msgs::Pose,
    "geometry_msgs" / "PoseStamped" => geometry_msgs::PoseStamped,
    "sensor_msgs" / "JointState" => sensor_msgs::JointState,
    "std_msgs" / "Float64MultiArray" => std_msgs::Float64MultiArray,
    "std_msgs" / "String" => std_msgs::String,
    "std_msgs" / "Bool" => std_msgs::Bool,
    "std_msgs" / "Empty" => std_msgs::Empty,
    "hitl_tamp_msgs" / "ObjectState" => hitl::ObjectState,
    "hitl_tamp_msgs" / "ObjectStateArray" => hitl::ObjectStateArray,
    "hitl_tamp_msgs" / "Literal" => hitl::Literal,
    "hitl_tamp_msgs" / "TaskState" => hitl::TaskState,
    "hitl_tamp_msgs" / "PlanAction" => hitl::PlanAction,
    "hitl_tamp_msgs" / "Segment" => hitl::Segment,
    "hitl_tamp_msgs" / "RobotStatus" => hitl::RobotStatus,
    "hitl_tamp_msgs" / "FleetStatus" => hitl::FleetStatus,
];

/// Finds a type by `pkg/msg/Name` or `pkg/Name`.
fn find_type(name: &str) -> Result<&'static TypeEntry> {
    let (package, rest) = name.split_once('/').unwrap_or(("", name));
    let short = rest.strip_prefix("msg/").unwrap_or(rest);
    TYPES
        .iter()
        .find(|t| t.package == package && t.name == short)
        .with_context(|| {
            let known: Vec<String> = TYPES.iter().map(TypeEntry::full_name).collect();
            format!(
                "unknown message type `{name}`; supported are: {}",
                known.join(", ")
            )
        })
}

fn deadline(timeout_s: f64) -> smol::Timer {
    if timeout_s > 0.0 {
        smol::Timer::after(Duration::from_secs_f64(timeout_s))
    } else {
        smol::Timer::never()
    }
}

fn count_param(params: &Params) -> Result<Option<u64>> {
    let count = params.i64("count")?;
    Ok(u64::try_from(count).ok().filter(|c| *c > 0))
}

fn echo<M>(
    config: &NodeConfig,
    topic: &str,
    type_name: MessageTypeName,
    stop: &Receiver<()>,
) -> Result<Done>
where
    M: Message + Serialize + 'static,
{
    let params = config.params();
    let profile = qos::profile_from_params(params)?;
    let count = count_param(params)?;
    let timeout_s = params.f64("timeout_s")?;
    let resolved = config.resolve_name(topic)?;
    let mut node = create_node(config, Isolation::FromEnv)?;
    let dds_type = type_name.dds_msg_type();
    let subscription = node.create_subscription::<M>(topic, type_name, &profile)?;
    log::info!(
        "echo: subscribed to {resolved} ({dds_type}), QoS {}",
        qos::describe(&profile)
    );
    smol::block_on(async {
        let messages = subscription.async_stream();
        let mut messages = std::pin::pin!(messages);
        let mut timer = futures::FutureExt::fuse(deadline(timeout_s));
        let mut stop = std::pin::pin!(stop.recv().fuse());
        let mut received: u64 = 0;
        let mut out = std::io::stdout().lock();
        loop {
            futures::select! {
                item = messages.select_next_some() => {
                    let (message, _info) = item.context("receiving a message")?;
                    let line = serde_json::to_string(&message).context("encoding a message as JSON")?;
                    if writeln!(out, "{line}").and_then(|()| out.flush()).is_err() {
                        // stdout closed (e.g. `| head -1`): nothing more to do.
                        return Ok(Done::Ok);
                    }
                    received += 1;
                    if count.is_some_and(|c| received >= c) {
                        return Ok(Done::Ok);
                    }
                }
                _ = timer => {
                    // Without a count, timeout_s is simply how long to listen.
                    return Ok(match count {
                        None => Done::Ok,
                        Some(c) => Done::TimedOut(format!(
                            "received {received} of {c} messages on {resolved} within timeout_s = {timeout_s} s"
                        )),
                    });
                }
                _ = stop => return Ok(Done::Interrupted),
            }
        }
    })
}

fn ros_stamp(node: &RosNode) -> (i32, u32) {
    let t = node.stamp_now();
    (t.sec, t.nanosec)
}

fn publish<M>(
    config: &NodeConfig,
    topic: &str,
    type_name: MessageTypeName,
    text: &str,
    stop: &Receiver<()>,
) -> Result<Done>
where
    M: Message + Serialize + DeserializeOwned + Default + Bounded,
{
    let full_type = format!("{}/msg/{}", type_name.package_name(), type_name.type_name());
    let mut value = json::message_value::<M>(text, &full_type)?;
    json::decode::<M>(&value, &full_type)?.check_bounds()?;
    let params = config.params();
    let profile = qos::profile_from_params(params)?;
    let count = count_param(params)?;
    let rate_hz = params.f64("rate_hz")?;
    let timeout_s = params.f64("timeout_s")?;
    let linger_s = params.f64("linger_s")?;
    let stamp_now = params.bool("stamp_now")?;
    let wait_subscribers = usize::try_from(params.i64("wait_subscribers")?).unwrap_or(0);
    let resolved = config.resolve_name(topic)?;
    let mut node = create_node(config, Isolation::FromEnv)?;
    let dds_type = type_name.dds_msg_type();
    let publisher = node.create_publisher::<M>(topic, type_name, &profile)?;
    log::info!(
        "pub: publishing on {resolved} ({dds_type}), QoS {}",
        qos::describe(&profile)
    );
    let events = node
        .node()
        .status_receiver()
        .context("the node has no spinner")?;
    // ros2-client logs an error when asked for the count before the first match, so ask only
    // once a match is known (the wait future is ready at once then).
    let matched = || {
        let any = publisher
            .wait_for_subscription(node.node())
            .now_or_never()
            .is_some();
        if any {
            publisher.get_subscription_count(node.node())
        } else {
            0
        }
    };

    smol::block_on(async {
        let mut stop = std::pin::pin!(stop.recv().fuse());
        // Graph events wake the waits below; the tick is a fallback for events the bounded
        // event channel may drop under load.
        let mut wake = futures::StreamExt::fuse(smol::Timer::interval(Duration::from_millis(100)));

        if wait_subscribers > 0 {
            let mut timer = futures::FutureExt::fuse(deadline(timeout_s));
            while matched() < wait_subscribers {
                futures::select! {
                    _ = events.recv().fuse() => {}
                    _ = wake.next() => {}
                    _ = timer => return Ok(Done::TimedOut(format!(
                        "{} of {wait_subscribers} subscriptions matched on {resolved} within timeout_s = {timeout_s} s",
                        matched()
                    ))),
                    _ = stop => return Ok(Done::Interrupted),
                }
            }
            log::info!("pub: {} subscription(s) matched", matched());
        }

        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let mut ticks = futures::StreamExt::fuse(smol::Timer::interval_at(Instant::now(), period));
        let mut sent: u64 = 0;
        while count.is_none_or(|c| sent < c) {
            futures::select! {
                _ = ticks.next() => {}
                _ = stop => return Ok(Done::Interrupted),
            }
            if stamp_now {
                let (sec, nanosec) = ros_stamp(&node);
                json::set_stamp(&mut value, sec, nanosec);
            }
            let message = json::decode::<M>(&value, &full_type)?;
            publisher
                .async_publish(message)
                .await
                .map_err(|e| anyhow::anyhow!("publishing on {resolved}: {e}"))?;
            sent += 1;
        }
        log::info!("pub: published {sent} message(s) on {resolved}");

        // Linger: keep serving (retransmissions, transient-local late joiners) for up to
        // linger_s; leave early once subscriptions have matched and all of them have left.
        if linger_s > 0.0 {
            let mut timer = futures::FutureExt::fuse(deadline(linger_s));
            let mut seen_match = matched() > 0;
            loop {
                let now = matched();
                seen_match |= now > 0;
                if seen_match && now == 0 {
                    break;
                }
                futures::select! {
                    _ = events.recv().fuse() => {}
                    _ = wake.next() => {}
                    _ = timer => break,
                    _ = stop => return Ok(Done::Interrupted),
                }
            }
        }
        Ok(Done::Ok)
    })
}

/// Applies `--count N` / `--rate-hz R` (same checks as `-p count:=N` / `-p rate_hz:=R`) and
/// returns the positional arguments.
fn take_flags(config: &mut NodeConfig) -> Result<Vec<String>> {
    let mut positional = Vec::new();
    let mut args = config.user_args().to_vec().into_iter();
    while let Some(arg) = args.next() {
        let param = match arg.as_str() {
            "--count" => "count",
            "--rate-hz" => "rate_hz",
            "--timeout-s" => "timeout_s",
            other if other.starts_with("--") && other.len() > 2 => {
                bail!(
                    "unknown option `{other}`\nUsage: {USAGE}\nRun with --help for the parameters."
                )
            }
            _ => {
                positional.push(arg);
                continue;
            }
        };
        let Some(text) = args.next() else {
            bail!("`{arg}` needs a value")
        };
        let value = ParamValue::parse_yaml(&text)
            .map_err(|reason| anyhow::anyhow!("`{arg} {text}`: {reason}"))?;
        config.params_mut().set(param, value)?;
    }
    Ok(positional)
}

fn run() -> Result<Done> {
    let spec = spec();
    let Some(mut config) = hitl_ros::node::start(&spec)? else {
        return Ok(Done::Ok);
    };
    let positional = take_flags(&mut config)?;
    let command = positional.first().map(String::as_str);
    if command == Some("types") {
        for t in TYPES {
            println!("{}", t.full_name());
        }
        return Ok(Done::Ok);
    }
    let (entry, topic, json) = match (command, positional.len()) {
        (Some("echo"), 3) => (find_type(&positional[2])?, &positional[1], None),
        (Some("pub"), 4) => (
            find_type(&positional[2])?,
            &positional[1],
            Some(&positional[3]),
        ),
        _ => bail!("Usage: {USAGE}\nRun with --help for the parameters."),
    };
    // Check the topic name before opening DDS.
    config.resolve_name(topic)?;
    let type_name = MessageTypeName::new(entry.package, entry.name);

    let (stop_tx, stop_rx) = smol::channel::bounded::<()>(1);
    ctrlc::set_handler(move || {
        let _ = stop_tx.try_send(());
    })
    .context("installing the SIGINT/SIGTERM handler")?;

    match json {
        None => (entry.echo)(&config, topic, type_name, &stop_rx),
        Some(text) => (entry.publish)(&config, topic, type_name, text, &stop_rx),
    }
}

/// The node's entry point (called by `main.rs`).
pub fn main() -> ExitCode {
    match run() {
        Ok(Done::Ok) => ExitCode::SUCCESS,
        Ok(Done::TimedOut(what)) => {
            eprintln!("hitl_topic: timed out: {what}");
            ExitCode::from(3)
        }
        Ok(Done::Interrupted) => ExitCode::from(130),
        Err(e) => {
            eprintln!("hitl_topic: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_ros::config::{self, Startup};

    #[test]
    fn type_lookup() {
        assert_eq!(
            find_type("geometry_msgs/msg/TwistStamped").unwrap().name,
            "TwistStamped"
        );
        assert_eq!(
            find_type("sensor_msgs/JointState").unwrap().name,
            "JointState"
        );
        let e = find_type("geometry_msgs/msg/Twist2")
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("unknown message type") && e.contains("std_msgs/msg/Float64MultiArray"),
            "{e}"
        );
        assert!(find_type("TwistStamped").is_err());
    }

    #[test]
    fn spec_is_valid() {
        let Startup::Help(text) =
            config::init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("expected help")
        };
        assert!(
            text.contains("qos_reliability (string), default 'reliable'"),
            "{text}"
        );
        assert!(
            text.contains("rate_hz (double), default 1.0, units Hz"),
            "{text}"
        );
    }

    fn configure(args: &[&str]) -> Result<(NodeConfig, Vec<String>)> {
        let Startup::Run(mut c) =
            config::init_from(&spec(), args.iter().copied(), None, |_| unreachable!())?
        else {
            bail!("help")
        };
        let pos = take_flags(&mut c)?;
        Ok((c, pos))
    }

    #[test]
    fn flags_set_parameters_with_the_same_checks() {
        let (c, pos) = configure(&[
            "pub",
            "/t",
            "std_msgs/msg/Bool",
            "{}",
            "--count",
            "3",
            "--rate-hz",
            "50",
        ])
        .unwrap();
        assert_eq!(pos, ["pub", "/t", "std_msgs/msg/Bool", "{}"]);
        assert_eq!(c.params().i64("count").unwrap(), 3);
        assert_eq!(c.params().f64("rate_hz").unwrap(), 50.0);
        assert!(configure(&["pub", "--count", "-1"]).is_err());
        assert!(configure(&["pub", "--rate-hz", "0"]).is_err());
        assert!(configure(&["pub", "--rate-hz"]).is_err());
        assert!(configure(&["pub", "--bogus", "1"]).is_err());
    }
}
