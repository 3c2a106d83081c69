//! A node's start-up configuration from its command line and environment, without any DDS:
//! node name and namespace after `__node`/`__ns` remaps, name remapping, checked parameters,
//! domain id, log settings, and the node's own arguments.
//!
//! ```
//! use hitl_ros::{config::{init_from, NodeSpec, Startup}, params::ParamDecl};
//!
//! let spec = NodeSpec::new("sim_robot", "Simulated Panda.")
//!     .param(ParamDecl::double("rate_hz", 20.0).units("Hz").range_f64(1.0, 1000.0));
//! let args = ["--ros-args", "-r", "__ns:=/robot_0", "-p", "rate_hz:=50.0"];
//! let Startup::Run(config) = init_from(&spec, args, None, |_| unreachable!()).unwrap() else {
//!     panic!("no --help given")
//! };
//! assert_eq!(config.fully_qualified_name(), "/robot_0/sim_robot");
//! assert_eq!(config.resolve_name("joint_states").unwrap(), "/robot_0/joint_states");
//! assert_eq!(config.params().f64("rate_hz").unwrap(), 50.0);
//! ```

use std::path::Path;

use thiserror::Error;

use crate::{
    args::{self, ArgsError, LogLevel, ParamSource, RemapKind, RemapRule},
    domain::{self, DomainIdError},
    names::{self, NameError},
    params::{self, ParamAssignment, ParamDecl, ParamError, Params},
};

/// What a node declares about itself: its default name, what it does, how it is called, and its
/// parameters. [`params::standard_params`] (`use_sim_time`) are added automatically.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSpec {
    name: String,
    namespace: String,
    description: String,
    usage: String,
    params: Vec<ParamDecl>,
}

impl NodeSpec {
    /// A node named `name` (in the root namespace unless remapped) described by `description`.
    pub fn new(name: &str, description: &str) -> Self {
        Self {
            name: name.to_owned(),
            namespace: "/".to_owned(),
            description: description.to_owned(),
            usage: String::new(),
            params: params::standard_params(),
        }
    }

    /// The usage line for `--help`, e.g. `hitl_topic echo <topic> <type>`.
    #[must_use]
    pub fn usage(mut self, usage: &str) -> Self {
        self.usage = usage.to_owned();
        self
    }

    /// The default namespace (normally `/`; a launch sets `__ns`).
    #[must_use]
    pub fn namespace(mut self, namespace: &str) -> Self {
        namespace.clone_into(&mut self.namespace);
        self
    }

    /// Declares a parameter.
    #[must_use]
    pub fn param(mut self, decl: ParamDecl) -> Self {
        self.params.push(decl);
        self
    }

    /// Declares several parameters.
    #[must_use]
    pub fn params(mut self, decls: impl IntoIterator<Item = ParamDecl>) -> Self {
        self.params.extend(decls);
        self
    }

    /// The default node name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The declared parameters (standard ones included).
    pub fn declared_params(&self) -> &[ParamDecl] {
        &self.params
    }

    /// The `--help` text: usage, description, ROS arguments, parameters with type, default,
    /// units and range, and the environment variables read.
    pub fn help_text(&self) -> String {
        let mut out = String::new();
        if !self.usage.is_empty() {
            out.push_str(&format!("Usage: {}\n", self.usage));
            out.push_str("       (ROS arguments follow --ros-args, up to -- or the end)\n\n");
        }
        out.push_str(&format!("{}\n\n", self.description));
        out.push_str(&format!(
            "Node name: {} (change with -r __node:=NAME, namespace with -r __ns:=/NS)\n\n",
            self.name
        ));
        out.push_str("Parameters (set with --ros-args -p NAME:=VALUE or --params-file FILE):\n");
        for decl in &self.params {
            out.push_str(&decl.help_line());
            out.push('\n');
        }
        out.push_str("\nROS arguments: -r/--remap [node:]FROM:=TO, -p/--param NAME:=VALUE, --params-file FILE,\n");
        out.push_str("  --log-level [LOGGER:=]LEVEL, --enable/--disable-rosout-logs, --enable/--disable-stdout-logs,\n");
        out.push_str("  --enable/--disable-external-lib-logs\n");
        out.push_str(&format!(
            "\nEnvironment: ROS_DOMAIN_ID (0..={}, default 0), RUST_LOG (log filter; --log-level wins)\n",
            domain::MAX_DOMAIN_ID
        ));
        out
    }
}

/// Log settings from the command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogConfig {
    /// `--log-level LEVEL`, if given (the last one wins).
    pub default_level: Option<LogLevel>,
    /// `--log-level LOGGER:=LEVEL` rules, in order.
    pub logger_levels: Vec<(String, LogLevel)>,
    /// Publish logs on `/rosout` (default true).
    pub rosout: bool,
    /// Print logs on stderr (default true).
    pub stdout: bool,
    /// Show logs of the DDS libraries (rustdds, ros2_client) (default true, at warn or above).
    pub external_libs: bool,
}

/// Why a node could not start.
#[derive(Debug, Error)]
pub enum InitError {
    /// Malformed `--ros-args`.
    #[error(transparent)]
    Args(#[from] ArgsError),
    /// An invalid node name or namespace (e.g. in the spec).
    #[error(transparent)]
    Name(#[from] NameError),
    /// A parameter problem (unknown, malformed, out of range, unreadable params file).
    #[error(transparent)]
    Param(#[from] ParamError),
    /// A bad `ROS_DOMAIN_ID`.
    #[error(transparent)]
    Domain(#[from] DomainIdError),
}

/// The outcome of [`init`]: print help, or run with a configuration.
#[derive(Debug, Clone, PartialEq)]
pub enum Startup {
    /// `--help`/`-h` was given: print this text and exit 0.
    Help(String),
    /// Run the node with this configuration.
    Run(NodeConfig),
}

/// A node's resolved start-up configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeConfig {
    node_name: String,
    namespace: String,
    remaps: Vec<RemapRule>,
    params: Params,
    domain_id: u16,
    user_args: Vec<String>,
    log: LogConfig,
}

impl NodeConfig {
    /// The node's base name (after `__node` remapping).
    pub fn node_name(&self) -> &str {
        &self.node_name
    }

    /// The node's namespace (after `__ns` remapping).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// `namespace/node_name`.
    pub fn fully_qualified_name(&self) -> String {
        names::node_fully_qualified_name(&self.node_name, &self.namespace)
    }

    /// The checked parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Mutable parameters (for sets while the node runs; see [`Params::set`]).
    pub fn params_mut(&mut self) -> &mut Params {
        &mut self.params
    }

    /// The DDS domain id from `ROS_DOMAIN_ID`.
    pub fn domain_id(&self) -> u16 {
        self.domain_id
    }

    /// The node's own (non-ROS) arguments, without the program name.
    pub fn user_args(&self) -> &[String] {
        &self.user_args
    }

    /// The log settings.
    pub fn log(&self) -> &LogConfig {
        &self.log
    }

    /// The name remapping rules that apply to this node, in order.
    pub fn remaps(&self) -> &[RemapRule] {
        &self.remaps
    }

    /// Resolves a topic, service or action name as the node writes it into the fully
    /// qualified name actually used: expansion (namespace, `~`, substitutions), then the first
    /// remap rule whose expanded left side equals the expanded name (as in rcl).
    pub fn resolve_name(&self, name: &str) -> Result<String, NameError> {
        let expanded = names::expand(name, &self.node_name, &self.namespace)?;
        for rule in &self.remaps {
            if let RemapKind::Name { from, to } = &rule.kind {
                if names::expand(from, &self.node_name, &self.namespace)? == expanded {
                    return names::expand(to, &self.node_name, &self.namespace);
                }
            }
        }
        Ok(expanded)
    }
}

/// [`init_from`] with this process's arguments and environment.
pub fn init(spec: &NodeSpec) -> Result<Startup, InitError> {
    let domain_env = std::env::var(domain::ROS_DOMAIN_ID_ENV).ok();
    init_from(spec, std::env::args().skip(1), domain_env.as_deref(), |p| {
        std::fs::read_to_string(p)
    })
}

/// Builds a node's configuration from its arguments (without the program name), the value of
/// `ROS_DOMAIN_ID` and a way to read params files. Pure apart from `read_file`.
pub fn init_from<I, S>(
    spec: &NodeSpec,
    args: I,
    ros_domain_id: Option<&str>,
    read_file: impl Fn(&Path) -> std::io::Result<String>,
) -> Result<Startup, InitError>
where
    I: IntoIterator<Item = S>,
    S: Into<String>,
{
    names::validate_node_name(&spec.name)?;
    names::validate_namespace(&spec.namespace)?;
    let parsed = args::parse_args(args)?;
    if parsed.user.iter().any(|a| a == "--help" || a == "-h") {
        // Still check the declarations, so a broken node fails its own --help test.
        Params::from_decls(spec.params.clone())?;
        return Ok(Startup::Help(spec.help_text()));
    }
    let original_name = spec.name.as_str();
    let applicable: Vec<&RemapRule> = parsed
        .ros
        .remaps
        .iter()
        .filter(|r| r.applies_to(original_name))
        .collect();
    let node_name = applicable
        .iter()
        .find_map(|r| match &r.kind {
            RemapKind::NodeName(n) => Some(n.clone()),
            _ => None,
        })
        .unwrap_or_else(|| spec.name.clone());
    let namespace = applicable
        .iter()
        .find_map(|r| match &r.kind {
            RemapKind::Namespace(ns) => Some(ns.clone()),
            _ => None,
        })
        .unwrap_or_else(|| spec.namespace.clone());
    let remaps: Vec<RemapRule> = applicable
        .into_iter()
        .filter(|r| matches!(r.kind, RemapKind::Name { .. }))
        .cloned()
        .collect();
    let fqn = names::node_fully_qualified_name(&node_name, &namespace);

    let mut assignments = Vec::new();
    for source in &parsed.ros.params {
        match source {
            ParamSource::Inline { node, name, value } => {
                if node.as_deref().is_none_or(|n| n == node_name) {
                    assignments.push(ParamAssignment::Inline {
                        name: name.clone(),
                        value: value.clone(),
                    });
                }
            }
            ParamSource::File(path) => {
                let text = read_file(path).map_err(|e| ParamError::File {
                    path: path.clone(),
                    reason: format!("cannot read it: {e}"),
                })?;
                let sections = params::parse_params_file(&text, path)?;
                assignments.push(ParamAssignment::File {
                    path: path.clone(),
                    sections,
                });
            }
        }
    }
    let params = Params::resolve(spec.params.clone(), &assignments, &fqn)?;
    let domain_id = domain::parse_domain_id(ros_domain_id)?;

    let ros = &parsed.ros;
    let log = LogConfig {
        default_level: ros
            .log_levels
            .iter()
            .rev()
            .find(|r| r.logger.is_none())
            .map(|r| r.level),
        logger_levels: ros
            .log_levels
            .iter()
            .filter_map(|r| r.logger.clone().map(|l| (l, r.level)))
            .collect(),
        rosout: ros.rosout_logs.unwrap_or(true),
        stdout: ros.stdout_logs.unwrap_or(true),
        external_libs: ros.external_lib_logs.unwrap_or(true),
    };
    Ok(Startup::Run(NodeConfig {
        node_name,
        namespace,
        remaps,
        params,
        domain_id,
        user_args: parsed.user,
        log,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ParamType;

    fn spec() -> NodeSpec {
        NodeSpec::new("sim", "A test node.")
            .usage("sim [options]")
            .param(
                ParamDecl::double("rate_hz", 20.0)
                    .units("Hz")
                    .range_f64(1.0, 100.0)
                    .describe("Loop rate."),
            )
            .param(ParamDecl::string("frame", "base"))
    }

    fn run(args: &[&str]) -> Result<NodeConfig, InitError> {
        run_with(args, None, |_| {
            Err(std::io::Error::from(std::io::ErrorKind::NotFound))
        })
    }

    fn run_with(
        args: &[&str],
        domain: Option<&str>,
        read: impl Fn(&Path) -> std::io::Result<String>,
    ) -> Result<NodeConfig, InitError> {
        match init_from(&spec(), args.iter().copied(), domain, read)? {
            Startup::Run(c) => Ok(c),
            Startup::Help(h) => panic!("unexpected help: {h}"),
        }
    }

    #[test]
    fn defaults() {
        let c = run(&["x"]).unwrap();
        assert_eq!(c.fully_qualified_name(), "/sim");
        assert_eq!(c.domain_id(), 0);
        assert_eq!(c.user_args(), ["x"]);
        assert_eq!(c.params().f64("rate_hz").unwrap(), 20.0);
        assert!(!c.params().bool("use_sim_time").unwrap());
        assert!(c.log().rosout && c.log().stdout && c.log().external_libs);
        assert_eq!(c.log().default_level, None);
    }

    #[test]
    fn namespace_node_name_and_remaps() {
        let c = run(&[
            "--ros-args",
            "-r",
            "__ns:=/robot_0",
            "-r",
            "__node:=sim2",
            "-r",
            "cmd:=/global/cmd",
            "-r",
            "/robot_0/status:=state",
            "-r",
            "~/dbg:=/debug",
            "-r",
            "other:x:=y",
        ])
        .unwrap();
        assert_eq!(c.node_name(), "sim2");
        assert_eq!(c.namespace(), "/robot_0");
        assert_eq!(c.fully_qualified_name(), "/robot_0/sim2");
        assert_eq!(
            c.resolve_name("joint_states").unwrap(),
            "/robot_0/joint_states"
        );
        assert_eq!(c.resolve_name("cmd").unwrap(), "/global/cmd");
        // Rules match on the expanded name, so the absolute spelling matches too.
        assert_eq!(c.resolve_name("/robot_0/cmd").unwrap(), "/global/cmd");
        assert_eq!(c.resolve_name("status").unwrap(), "/robot_0/state");
        assert_eq!(c.resolve_name("~/dbg").unwrap(), "/debug");
        assert_eq!(c.resolve_name("/plan_tamp").unwrap(), "/plan_tamp");
        // A rule for another node does not apply.
        assert_eq!(c.resolve_name("x").unwrap(), "/robot_0/x");
        assert_eq!(c.remaps().len(), 3);
    }

    #[test]
    fn first_matching_rule_wins() {
        let c = run(&[
            "--ros-args",
            "-r",
            "a:=b",
            "-r",
            "a:=c",
            "-r",
            "__ns:=/one",
            "-r",
            "__ns:=/two",
        ])
        .unwrap();
        assert_eq!(c.resolve_name("a").unwrap(), "/one/b");
    }

    #[test]
    fn node_specific_rules() {
        let c = run(&[
            "--ros-args",
            "-r",
            "sim:__ns:=/r",
            "-r",
            "gate:__ns:=/g",
            "-p",
            "sim:frame:=tool",
            "-p",
            "gate:frame:=x",
        ])
        .unwrap();
        assert_eq!(c.namespace(), "/r");
        assert_eq!(c.params().str("frame").unwrap(), "tool");
    }

    #[test]
    fn params_file_and_inline_in_order() {
        let file = "/**/sim:\n  ros__parameters:\n    rate_hz: 40.0\n    frame: tool\n";
        let read = |p: &Path| {
            assert_eq!(p, Path::new("cfg.yaml"));
            Ok(file.to_owned())
        };
        let c = run_with(
            &[
                "--ros-args",
                "-r",
                "__ns:=/r",
                "--params-file",
                "cfg.yaml",
                "-p",
                "rate_hz:=50",
            ],
            None,
            read,
        )
        .unwrap();
        assert_eq!(c.params().f64("rate_hz").unwrap(), 50.0);
        assert_eq!(c.params().str("frame").unwrap(), "tool");
    }

    #[test]
    fn errors_are_structured() {
        assert!(matches!(
            run(&["--ros-args", "-p", "nope:=1"]),
            Err(InitError::Param(ParamError::Unknown { .. }))
        ));
        assert!(matches!(
            run(&["--ros-args", "-p", "rate_hz:=1000.0"]),
            Err(InitError::Param(ParamError::OutOfRange { .. }))
        ));
        assert!(matches!(
            run(&["--ros-args", "--params-file", "missing.yaml"]),
            Err(InitError::Param(ParamError::File { .. }))
        ));
        assert!(matches!(
            run(&["--ros-args", "--bogus"]),
            Err(InitError::Args(ArgsError::Unknown { .. }))
        ));
        let e = run_with(&[], Some("500"), |_| unreachable!()).unwrap_err();
        assert!(matches!(
            e,
            InitError::Domain(DomainIdError::OutOfRange { .. })
        ));
    }

    #[test]
    fn domain_id() {
        assert_eq!(
            run_with(&[], Some("17"), |_| unreachable!())
                .unwrap()
                .domain_id(),
            17
        );
    }

    #[test]
    fn help_lists_parameters() {
        let Startup::Help(text) = init_from(&spec(), ["--help"], None, |_| unreachable!()).unwrap()
        else {
            panic!("expected help")
        };
        assert!(text.contains("Usage: sim [options]"), "{text}");
        assert!(
            text.contains("rate_hz (double), default 20.0, units Hz, valid [1.0, 100.0]"),
            "{text}"
        );
        assert!(
            text.contains("use_sim_time (bool), default false"),
            "{text}"
        );
        assert!(text.contains("ROS_DOMAIN_ID"), "{text}");
        // -h works too, also after ROS arguments.
        assert!(matches!(
            init_from(
                &spec(),
                ["--ros-args", "-p", "rate_hz:=2.0", "--", "-h"],
                None,
                |_| unreachable!()
            ),
            Ok(Startup::Help(_))
        ));
    }

    #[test]
    fn broken_specs_are_reported() {
        let bad = NodeSpec::new("1bad", "x");
        assert!(matches!(
            init_from(&bad, Vec::<String>::new(), None, |_| unreachable!()),
            Err(InitError::Name(_))
        ));
        let bad =
            NodeSpec::new("ok", "x").param(ParamDecl::required("use_sim_time", ParamType::Bool));
        assert!(matches!(
            init_from(&bad, ["--help"], None, |_| unreachable!()),
            Err(InitError::Param(ParamError::BadDeclaration { .. }))
        ));
    }

    #[test]
    fn log_settings() {
        let c = run(&[
            "--ros-args",
            "--log-level",
            "warn",
            "--log-level",
            "debug",
            "--log-level",
            "rustdds:=error",
            "--disable-rosout-logs",
        ])
        .unwrap();
        assert_eq!(c.log().default_level, Some(LogLevel::Debug));
        assert_eq!(
            c.log().logger_levels,
            [("rustdds".to_owned(), LogLevel::Error)]
        );
        assert!(!c.log().rosout);
    }
}
