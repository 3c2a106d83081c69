//! Context and node creation in one function, over ros2-client.
//!
//! [`create_node`] applies everything a [`NodeConfig`] holds: the isolation guard, the domain
//! id (`ROS_DOMAIN_ID`, which ros2-client itself ignores), node name and namespace, the checked
//! parameters (declared on the ROS node, with a validator that applies the same checks to
//! `ros2 param set`), `--disable-rosout-logs`; and it runs the node's spinner on a background
//! thread (needed for discovery events such as `wait_for_subscription`).
//!
//! Every `create_*` method takes names as the node writes them (`joint_states`, `~/status`,
//! `/plan_tamp`) and resolves them with the namespace and the remap rules, so a node never
//! builds DDS names itself.
//!
//! A node's `main`, start to finish:
//!
//! ```no_run
//! use hitl_ros::{config::NodeSpec, isolation::Isolation, node, params::ParamDecl, qos};
//! use ros2_interfaces_jazzy_serde::sensor_msgs::msg::JointState;
//! use ros2_client::MessageTypeName;
//!
//! fn main() -> anyhow::Result<()> {
//!     let spec = NodeSpec::new("sim_robot", "Simulated Panda.")
//!         .param(ParamDecl::double("rate_hz", 20.0).units("Hz").range_f64(1.0, 1000.0).describe("Control rate."));
//!     // `--help` prints the parameters and ends here; otherwise the logger is installed.
//!     let Some(config) = node::start(&spec)? else { return Ok(()) };
//!     let rate_hz = config.params().f64("rate_hz")?;
//!     let mut node = node::create_node(&config, Isolation::FromEnv)?;
//!     let joint_states = node.create_publisher::<JointState>(
//!         "joint_states", MessageTypeName::new("sensor_msgs", "JointState"), &qos::sensor())?;
//!     # let _ = (rate_hz, joint_states);
//!     Ok(())
//! }
//! ```

use std::{
    sync::{Arc, Mutex, PoisonError},
    thread::JoinHandle,
};

use ros2_client::{
    action::{ActionClient, ActionClientQosPolicies, ActionServer, ActionServerQosPolicies},
    ros2::CreateError,
    ActionTypeName, Client, Context, ContextOptions, Message, MessageTypeName, Name, Node,
    NodeCreateError, NodeName, NodeOptions, ParameterValue, Publisher, QosProfile, Server,
    ServiceMapping, ServiceTypeName, Subscription,
};
use serde::Serialize;
use thiserror::Error;

use crate::{
    config::{self, InitError, LogConfig, NodeConfig, NodeSpec, Startup},
    isolation::{self, Isolation, IsolationError},
    names::NameError,
    params::{self, Params},
};

/// Why a node could not be created.
#[derive(Debug, Error)]
pub enum NodeError {
    /// The isolation guard refused (see [`crate::isolation`]).
    #[error(transparent)]
    Isolation(#[from] IsolationError),
    /// A name that does not resolve to a valid ROS 2 name.
    #[error(transparent)]
    Name(#[from] NameError),
    /// A resolved name that ros2-client does not accept.
    #[error("name `{name}` is not accepted by ros2-client: {reason}")]
    BadName {
        /// The fully qualified name.
        name: String,
        /// ros2-client's reason.
        reason: String,
    },
    /// The DDS participant, a topic, reader or writer could not be created.
    #[error("creating {what}: {source}")]
    Dds {
        /// What was being created.
        what: String,
        /// The error from ros2-client/rustdds.
        source: CreateError,
    },
    /// The ROS node could not be created.
    #[error("creating node {node}: {reason}")]
    Node {
        /// The node's fully qualified name.
        node: String,
        /// Why.
        reason: String,
    },
}

fn dds(what: impl Into<String>) -> impl FnOnce(CreateError) -> NodeError {
    let what = what.into();
    move |source| NodeError::Dds { what, source }
}

/// A ros2-client parameter value for one of ours.
pub fn to_ros_value(value: &params::ParamValue) -> ParameterValue {
    use params::ParamValue as P;
    match value {
        P::Bool(b) => ParameterValue::Boolean(*b),
        P::Integer(i) => ParameterValue::Integer(*i),
        P::Double(d) => ParameterValue::Double(*d),
        P::String(s) => ParameterValue::String(s.clone()),
        P::ByteArray(v) => ParameterValue::ByteArray(v.clone()),
        P::BoolArray(v) => ParameterValue::BooleanArray(v.clone()),
        P::IntegerArray(v) => ParameterValue::IntegerArray(v.clone()),
        P::DoubleArray(v) => ParameterValue::DoubleArray(v.clone()),
        P::StringArray(v) => ParameterValue::StringArray(v.clone()),
    }
}

/// One of our parameter values for a ros2-client value (`None` for `NotSet`).
pub fn from_ros_value(value: &ParameterValue) -> Option<params::ParamValue> {
    use params::ParamValue as P;
    Some(match value {
        ParameterValue::NotSet => return None,
        ParameterValue::Boolean(b) => P::Bool(*b),
        ParameterValue::Integer(i) => P::Integer(*i),
        ParameterValue::Double(d) => P::Double(*d),
        ParameterValue::String(s) => P::String(s.clone()),
        ParameterValue::ByteArray(v) => P::ByteArray(v.clone()),
        ParameterValue::BooleanArray(v) => P::BoolArray(v.clone()),
        ParameterValue::IntegerArray(v) => P::IntegerArray(v.clone()),
        ParameterValue::DoubleArray(v) => P::DoubleArray(v.clone()),
        ParameterValue::StringArray(v) => P::StringArray(v.clone()),
    })
}

/// A running ROS node: its DDS context, the ros2-client node, its spinner thread, and the
/// configuration it was made from. Dropping it stops the spinner and leaves the graph cleanly.
pub struct RosNode {
    // Always `Some` until dropped: `Drop` takes it out to drop it before joining the spinner.
    node: Option<Node>,
    context: Context,
    spinner: Option<JoinHandle<()>>,
    config: NodeConfig,
    params: Arc<Mutex<Params>>,
    // Counted by the DDS watchdog while the participant lives; dropped first in `Drop`.
    watched: Option<crate::watchdog::Watched>,
    // Its entry among the `/rosout` publishers of log records.
    rosout_id: u64,
}

impl std::fmt::Debug for RosNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosNode")
            .field("name", &self.config.fully_qualified_name())
            .field("domain_id", &self.context.domain_id())
            .finish_non_exhaustive()
    }
}

/// Opens a DDS context on the configured domain and creates the node, after the isolation
/// guard allows it (see [`crate::isolation`]: production nodes pass [`Isolation::FromEnv`],
/// test fixtures and demos [`Isolation::Required`]).
pub fn create_node(config: &NodeConfig, isolation: Isolation) -> Result<RosNode, NodeError> {
    isolation::enforce(isolation)?;
    let context =
        Context::with_options(ContextOptions::new().domain_id(config.domain_id())).map_err(dds(
            format!("the DDS participant on domain {}", config.domain_id()),
        ))?;

    let shared = Arc::new(Mutex::new(config.params().clone()));
    let mut options = NodeOptions::new()
        .enable_rosout(config.log().rosout)
        .start_parameter_services(true);
    for (name, value) in config.params().iter() {
        options = options.declare_parameter(name, to_ros_value(value));
    }
    let check = Arc::clone(&shared);
    options = options.parameter_validator(Box::new(move |name, value| {
        let Some(value) = from_ros_value(value) else {
            return Err(format!("parameter `{name}` cannot be unset"));
        };
        let params = check.lock().unwrap_or_else(PoisonError::into_inner);
        // ros2-client validates the declared values once at creation; those passed already.
        if params.get(name) == Some(&value) {
            return Ok(());
        }
        params
            .check_set(name, value)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }));
    let store = Arc::clone(&shared);
    options = options.parameter_set_action(Box::new(move |name, value| {
        let mut params = store.lock().unwrap_or_else(PoisonError::into_inner);
        match from_ros_value(value) {
            Some(v) if params.get(name) != Some(&v) => {
                params.set(name, v).map_err(|e| e.to_string())
            }
            _ => Ok(()),
        }
    }));

    let fqn = config.fully_qualified_name();
    let node_name =
        NodeName::new(config.namespace(), config.node_name()).map_err(|e| NodeError::Node {
            node: fqn.clone(),
            reason: e.to_string(),
        })?;
    let mut node = context
        .new_node(node_name, options)
        .map_err(|e| NodeError::Node {
            node: fqn.clone(),
            reason: match e {
                NodeCreateError::DDS(c) => c.to_string(),
                NodeCreateError::BadParameter(s) => s,
            },
        })?;
    let spinner = node
        .spinner()
        .map_err(dds(format!("the spinner of {fqn}")))?;
    let thread_name = format!("spin {}", config.node_name());
    let handle = std::thread::Builder::new()
        .name(thread_name)
        .spawn(move || {
            if let Err(e) = smol::block_on(spinner.spin()) {
                log::error!("node spinner stopped: {e}");
            }
        })
        .map_err(|e| dds(format!("the spinner thread of {fqn}"))(CreateError::Io(e)))?;
    let rosout_id = ROSOUT_IDS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    ROSOUT
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .push((rosout_id, node.logging_handle()));
    log::debug!("node {fqn} up on domain {}", config.domain_id());
    Ok(RosNode {
        rosout_id,
        node: Some(node),
        context,
        spinner: Some(handle),
        config: config.clone(),
        params: shared,
        watched: Some(crate::watchdog::Watched::new(&fqn)),
    })
}

impl RosNode {
    /// The configuration the node was created from (its parameters as at start-up).
    pub fn config(&self) -> &NodeConfig {
        &self.config
    }

    /// The current parameters (including changes made with `ros2 param set`).
    pub fn params(&self) -> Params {
        self.params
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// The ros2-client node, for what this wrapper does not cover.
    pub fn node(&self) -> &Node {
        self.node
            .as_ref()
            .expect("RosNode::node is only taken in Drop")
    }

    /// The node's clock now (`/clock` under `use_sim_time`, else the system clock) as a
    /// message stamp.
    pub fn stamp_now(&self) -> ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Time {
        crate::convert::time_from_nanos(self.node().time_now().to_nanos())
    }

    /// The ros2-client node, mutably.
    pub fn node_mut(&mut self) -> &mut Node {
        self.node
            .as_mut()
            .expect("RosNode::node is only taken in Drop")
    }

    /// The DDS context.
    pub fn context(&self) -> &Context {
        &self.context
    }

    /// The domain id in use.
    pub fn domain_id(&self) -> u16 {
        self.context.domain_id()
    }

    /// Resolves `name` (namespace, `~`, remaps) into the fully qualified name used on the graph.
    pub fn resolve(&self, name: &str) -> Result<String, NodeError> {
        Ok(self.config.resolve_name(name)?)
    }

    fn ros_name(&self, name: &str) -> Result<Name, NodeError> {
        let full = self.resolve(name)?;
        Name::parse(&full).map_err(|e| NodeError::BadName {
            name: full,
            reason: e.to_string(),
        })
    }

    /// The DDS topic for `name` (resolved and remapped) with its ROS name, for a publisher or a
    /// subscription.
    fn topic(
        &self,
        name: &str,
        type_name: MessageTypeName,
        qos: &QosProfile,
    ) -> Result<(Name, ros2_client::dds::rustdds::Topic), NodeError> {
        let ros_name = self.ros_name(name)?;
        let topic = self
            .node()
            .create_topic(&ros_name, type_name, qos)
            .map_err(dds(format!("topic {ros_name}")))?;
        Ok((ros_name, topic))
    }

    /// A publisher on topic `name` (resolved) of type `type_name`.
    pub fn create_publisher<M: Serialize>(
        &mut self,
        name: &str,
        type_name: MessageTypeName,
        qos: &QosProfile,
    ) -> Result<Publisher<M>, NodeError> {
        let (ros_name, topic) = self.topic(name, type_name, qos)?;
        self.node_mut()
            .create_publisher(&topic, Some(qos.clone()))
            .map_err(dds(format!("a publisher on {ros_name}")))
    }

    /// A subscription to topic `name` (resolved) of type `type_name`.
    pub fn create_subscription<M: 'static>(
        &mut self,
        name: &str,
        type_name: MessageTypeName,
        qos: &QosProfile,
    ) -> Result<Subscription<M>, NodeError> {
        let (ros_name, topic) = self.topic(name, type_name, qos)?;
        self.node_mut()
            .create_subscription(&topic, Some(qos.clone()))
            .map_err(dds(format!("a subscription to {ros_name}")))
    }

    /// A client of service `name` (resolved), with the standard ROS 2 service mapping.
    pub fn create_client<Req, Resp>(
        &mut self,
        name: &str,
        type_name: &ServiceTypeName,
        qos: &QosProfile,
    ) -> Result<Client<Req, Resp>, NodeError>
    where
        Req: Message + Clone + 'static,
        Resp: Message + 'static,
    {
        let ros_name = self.ros_name(name)?;
        self.node_mut()
            .create_client(
                ServiceMapping::Enhanced,
                &ros_name,
                type_name,
                qos.clone(),
                qos.clone(),
            )
            .map_err(dds(format!("a client of {ros_name}")))
    }

    /// A server of service `name` (resolved), with the standard ROS 2 service mapping.
    pub fn create_server<Req, Resp>(
        &mut self,
        name: &str,
        type_name: &ServiceTypeName,
        qos: &QosProfile,
    ) -> Result<Server<Req, Resp>, NodeError>
    where
        Req: Message + Clone + 'static,
        Resp: Message + 'static,
    {
        let ros_name = self.ros_name(name)?;
        self.node_mut()
            .create_server(
                ServiceMapping::Enhanced,
                &ros_name,
                type_name,
                qos.clone(),
                qos.clone(),
            )
            .map_err(dds(format!("a server of {ros_name}")))
    }

    /// A client of action `name` (resolved); see [`crate::qos::action_client`].
    pub fn create_action_client<G, R, F>(
        &mut self,
        name: &str,
        type_name: &ActionTypeName,
        qos: ActionClientQosPolicies,
    ) -> Result<ActionClient<G, R, F>, NodeError>
    where
        G: Message + Clone + 'static,
        R: Message + Clone + 'static,
        F: Message + 'static,
    {
        let ros_name = self.ros_name(name)?;
        self.node_mut()
            .create_action_client(ServiceMapping::Enhanced, &ros_name, type_name, qos)
            .map_err(dds(format!("an action client of {ros_name}")))
    }

    /// A server of action `name` (resolved); see [`crate::qos::action_server`].
    pub fn create_action_server<G, R, F>(
        &mut self,
        name: &str,
        type_name: &ActionTypeName,
        qos: ActionServerQosPolicies,
    ) -> Result<ActionServer<G, R, F>, NodeError>
    where
        G: Message + Clone + 'static,
        R: Message + Clone + 'static,
        F: Message + 'static,
    {
        let ros_name = self.ros_name(name)?;
        self.node_mut()
            .create_action_server(ServiceMapping::Enhanced, &ros_name, type_name, qos)
            .map_err(dds(format!("an action server of {ros_name}")))
    }
}

impl Drop for RosNode {
    fn drop(&mut self) {
        // No longer counted: its participant's threads may end from here on.
        drop(self.watched.take());
        ROSOUT
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .retain(|(id, _)| *id != self.rosout_id);
        // Dropping the node tells its spinner to stop; then wait for the spinner thread, so
        // that the participant is closed (and peers told) before the context goes.
        drop(self.node.take());
        if let Some(handle) = self.spinner.take() {
            if handle.join().is_err() {
                log::error!(
                    "the spinner thread of {} panicked",
                    self.config.fully_qualified_name()
                );
            }
        }
    }
}

/// Runs a ros2-client discovery wait (`wait_for_service`, `wait_for_subscription`,
/// `wait_for_publisher`, ...) made by `make`, starting it afresh every `recheck` until one
/// completes.
///
/// ros2-client wakes these waits with graph events sent over bounded channels that drop events
/// when full; under load a dropped event can leave a wait pending forever although the match
/// has happened. A fresh wait checks the current match state first, so re-creating it on a
/// short period makes the wait complete within `recheck` of the match. Bound the whole wait
/// with a deadline of your own.
pub async fn recheck_until<F, Fut>(mut make: F, recheck: std::time::Duration)
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    loop {
        let wait = std::pin::pin!(make());
        let tick = smol::Timer::after(recheck);
        if let futures::future::Either::Left(((), _)) = futures::future::select(wait, tick).await {
            return;
        }
    }
}

/// How often the fixtures and tools re-check a discovery wait (see [`recheck_until`]).
pub const DISCOVERY_RECHECK: std::time::Duration = std::time::Duration::from_millis(100);

/// The crates whose logs `--disable-external-lib-logs` silences (and that log at warn and above
/// unless a `--log-level` rule names them).
pub const EXTERNAL_LOG_TARGETS: [&str; 3] = ["rustdds", "ros2_client", "mio"];

/// The usual start of a node's `main`: reads the command line ([`config::init`]); on `--help`
/// prints the help and returns `None` (the node then exits successfully); otherwise installs the
/// logger ([`init_logging`]) and returns the configuration.
pub fn start(spec: &NodeSpec) -> Result<Option<NodeConfig>, InitError> {
    match config::init(spec)? {
        Startup::Help(text) => {
            print!("{text}");
            Ok(None)
        }
        Startup::Run(config) => {
            init_logging(config.log());
            Ok(Some(config))
        }
    }
}

/// Installs the process's logger (env_logger on stderr) as the command line asks: the default
/// level from `--log-level` (else `RUST_LOG`, else info), `--log-level target:=level` rules,
/// DDS libraries at warn unless named, nothing with `--disable-stdout-logs`. Call once, first
/// thing in `main`; later calls do nothing.
pub fn init_logging(log: &LogConfig) {
    let mut builder = env_logger::Builder::new();
    builder.filter_level(log::LevelFilter::Info);
    for target in EXTERNAL_LOG_TARGETS {
        builder.filter_module(target, log::LevelFilter::Warn);
    }
    // ros2-client warns on every start when ROS_DISTRO is unset, which is normal here.
    builder.filter_module("ros2_client::distributions", log::LevelFilter::Error);
    // rustdds warns about every datagram above a size threshold, which large messages always are.
    builder.filter_module("rustdds::network::udp_sender", log::LevelFilter::Error);
    if let Ok(filters) = std::env::var("RUST_LOG") {
        builder.parse_filters(&filters);
    }
    if let Some(level) = log.default_level {
        builder.filter_level(level.to_level_filter());
    }
    if !log.external_libs {
        for target in EXTERNAL_LOG_TARGETS {
            builder.filter_module(target, log::LevelFilter::Off);
        }
    }
    for (target, level) in &log.logger_levels {
        builder.filter_module(target, level.to_level_filter());
    }
    // ros2-client's service wrapper warns on every request from a client that sends no
    // related_sample_identity (rustdds clients, ours included) and then uses the sample's
    // own identity, which is the right fallback.
    builder.filter_module("ros2_client::service::wrappers", log::LevelFilter::Error);
    builder
        .target(env_logger::Target::Stderr)
        .format_timestamp_millis();
    let inner = builder.build();
    let max = inner.filter();
    // A second call (tests, or a binary that calls it twice) keeps the first logger.
    let logger = QuietLogger {
        inner,
        stdout: log.stdout,
    };
    if log::set_boxed_logger(Box::new(logger)).is_ok() {
        log::set_max_level(max);
    }
}

/// The node whose `/rosout` publisher gets this process's log records (the first live one;
/// issue 17): records go to `/rosout` as rcl's do, unless `--disable-rosout-logs`.
static ROSOUT: Mutex<Vec<(u64, ros2_client::rosout::NodeLoggingHandle)>> = Mutex::new(Vec::new());
static ROSOUT_IDS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Log targets never forwarded to `/rosout`: the DDS stack's own records (publishing them
/// would log again from inside the publisher).
fn forwarded_to_rosout(target: &str) -> bool {
    !EXTERNAL_LOG_TARGETS.iter().any(|t| {
        target
            .strip_prefix(t)
            .is_some_and(|rest| rest.is_empty() || rest.starts_with("::"))
    })
}

/// `record` on `/rosout`, through the first registered node (skipped while another record is
/// being published, so that nothing recurses).
fn to_rosout(record: &log::Record<'_>) {
    use ros2_client::ros2::LogLevel;
    use ros2_client::rosout::RosoutRaw;
    if !forwarded_to_rosout(record.target()) {
        return;
    }
    let Ok(nodes) = ROSOUT.try_lock() else {
        return;
    };
    let Some((_, handle)) = nodes.first() else {
        return;
    };
    let level = match record.level() {
        log::Level::Error => LogLevel::Error,
        log::Level::Warn => LogLevel::Warn,
        log::Level::Info => LogLevel::Info,
        log::Level::Debug | log::Level::Trace => LogLevel::Debug,
    };
    handle.rosout_raw(
        ros2_client::builtin_interfaces::Time::now(),
        level,
        handle.base_name(),
        &record.args().to_string(),
        record.file().unwrap_or(""),
        record.module_path().unwrap_or(""),
        record.line().unwrap_or(0),
    );
}

/// env_logger without ros2-client's benign "not known to node" errors: its
/// `get_subscription_count` / `get_publisher_count` log an ERROR on every call until a remote
/// reader or writer has matched (they then return 0, the right answer), which a node that
/// skips work nobody subscribes to (the simulator's cameras) calls every control step.
struct QuietLogger {
    inner: env_logger::Logger,
    /// `--enable-stdout-logs` (the default): also on stderr.
    stdout: bool,
}

/// Whether `record` is one of ros2-client's benign count errors (see [`QuietLogger`]).
fn is_benign_count_error(record: &log::Record<'_>) -> bool {
    if record.level() != log::Level::Error || record.target() != "ros2_client::node" {
        return false;
    }
    let text = record.args().to_string();
    (text.starts_with("get_subscription_count:") || text.starts_with("get_publisher_count:"))
        && text.ends_with("not known to node.")
}

impl log::Log for QuietLogger {
    fn enabled(&self, metadata: &log::Metadata<'_>) -> bool {
        self.inner.enabled(metadata)
    }

    fn log(&self, record: &log::Record<'_>) {
        if self.inner.matches(record) && !is_benign_count_error(record) {
            if self.stdout {
                self.inner.log(record);
            }
            to_rosout(record);
        }
    }

    fn flush(&self) {
        self.inner.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::is_benign_count_error;

    fn record_matches(level: log::Level, target: &str, text: &str) -> bool {
        is_benign_count_error(
            &log::Record::builder()
                .level(level)
                .target(target)
                .args(format_args!("{text}"))
                .build(),
        )
    }

    #[test]
    fn only_ros2_clients_count_errors_are_dropped() {
        let text = "get_subscription_count: Publisher GUID {0112fa69} not known to node.";
        assert!(record_matches(log::Level::Error, "ros2_client::node", text));
        let text = "get_publisher_count: Subscriber GUID {01} not known to node.";
        assert!(record_matches(log::Level::Error, "ros2_client::node", text));
        // Anything else from the same target, or the same text elsewhere, is kept.
        assert!(!record_matches(
            log::Level::Error,
            "ros2_client::node",
            "wait_for_reader requires a running Spinner"
        ));
        assert!(!record_matches(log::Level::Error, "sim_robot::node", text));
        assert!(!record_matches(log::Level::Warn, "ros2_client::node", text));
    }
}
