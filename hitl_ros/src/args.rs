//! The `--ros-args` command-line syntax of ROS 2 (as parsed by rcl), without any DDS.
//!
//! ```text
//! node [user args] --ros-args [ROS args] [-- [user args] [--ros-args [ROS args] ...]]
//! ```
//!
//! - ROS arguments follow `--ros-args` up to `--` or the end; `--` ends the section and is
//!   consumed; another `--ros-args` may start a new section later. Outside a section, `--` is an
//!   ordinary user argument.
//! - Inside a section: `-r`/`--remap [node:]from:=to` (with `__ns:=/ns` and `__node:=name`),
//!   `-p`/`--param [node:]name:=value`, `--params-file FILE`, `--log-level [logger:=]LEVEL`,
//!   `--enable-rosout-logs`/`--disable-rosout-logs`, `--enable-stdout-logs`/`--disable-stdout-logs`,
//!   `--enable-external-lib-logs`/`--disable-external-lib-logs`.
//! - `-e`/`--enclave` and `--log-config-file` are recognised and rejected (this implementation
//!   has no SROS2 security and no log-config files), so a launch file relying on them fails
//!   loudly instead of running unsecured or unconfigured.
//! - Anything else inside a section is an error, as in rclcpp (`UnknownROSArgsError`).

use std::{fmt, path::PathBuf};

use thiserror::Error;

use crate::names;

/// A remapping rule `[node:]from:=to`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemapRule {
    /// Only applies to the node of this name, if given (`sim_robot:cmd:=cmd2`).
    pub node: Option<String>,
    /// What the rule applies to.
    pub kind: RemapKind,
}

/// The three kinds of remapping rule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RemapKind {
    /// `__ns:=/robot_0`: the node's namespace (normalised, absolute).
    Namespace(String),
    /// `__node:=name` (also the old spelling `__name:=`): the node's name.
    NodeName(String),
    /// `from:=to`: a topic, service or action name.
    Name {
        /// The name as the node writes it, or its expansion (both match).
        from: String,
        /// The replacement (relative names expand against the node's namespace).
        to: String,
    },
}

impl RemapRule {
    /// Whether the rule applies to the node `node_name`.
    pub fn applies_to(&self, node_name: &str) -> bool {
        self.node.as_deref().is_none_or(|n| n == node_name)
    }
}

/// A log severity, as accepted by `--log-level`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum LogLevel {
    /// `debug`.
    Debug,
    /// `info`.
    Info,
    /// `warn`.
    Warn,
    /// `error`.
    Error,
    /// `fatal` (shown as error by the `log` crate).
    Fatal,
}

impl LogLevel {
    /// The matching `log` crate filter.
    pub fn to_level_filter(self) -> log::LevelFilter {
        match self {
            Self::Debug => log::LevelFilter::Debug,
            Self::Info => log::LevelFilter::Info,
            Self::Warn => log::LevelFilter::Warn,
            Self::Error | Self::Fatal => log::LevelFilter::Error,
        }
    }

    fn parse(text: &str) -> Option<Self> {
        match text.to_ascii_lowercase().as_str() {
            "debug" => Some(Self::Debug),
            "info" => Some(Self::Info),
            "warn" | "warning" => Some(Self::Warn),
            "error" => Some(Self::Error),
            "fatal" => Some(Self::Fatal),
            _ => None,
        }
    }
}

impl fmt::Display for LogLevel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Debug => "debug",
            Self::Info => "info",
            Self::Warn => "warn",
            Self::Error => "error",
            Self::Fatal => "fatal",
        })
    }
}

/// `--log-level [logger:=]LEVEL`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLevelRule {
    /// The logger (a node name or a Rust crate/module path); `None` for the default level.
    pub logger: Option<String>,
    /// The level.
    pub level: LogLevel,
}

/// A parameter source in command-line order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ParamSource {
    /// `-p [node:]name:=value`, the value still as YAML text.
    Inline {
        /// Only for the node of this name, if given.
        node: Option<String>,
        /// The parameter name.
        name: String,
        /// The value, YAML.
        value: String,
    },
    /// `--params-file FILE`.
    File(PathBuf),
}

/// The ROS arguments of a command line.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RosArgs {
    /// Remapping rules, in order.
    pub remaps: Vec<RemapRule>,
    /// Parameter assignments and files, in order (later ones win).
    pub params: Vec<ParamSource>,
    /// Log levels, in order.
    pub log_levels: Vec<LogLevelRule>,
    /// `--enable-rosout-logs` / `--disable-rosout-logs`.
    pub rosout_logs: Option<bool>,
    /// `--enable-stdout-logs` / `--disable-stdout-logs`.
    pub stdout_logs: Option<bool>,
    /// `--enable-external-lib-logs` / `--disable-external-lib-logs`.
    pub external_lib_logs: Option<bool>,
}

/// A command line split into ROS arguments and the node's own arguments.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ParsedArgs {
    /// The ROS arguments.
    pub ros: RosArgs,
    /// Everything else, in order, without the program name.
    pub user: Vec<String>,
}

/// What is wrong with the ROS arguments.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ArgsError {
    /// A flag that needs a value came last.
    #[error("`{flag}` needs a value after it (e.g. {example})")]
    MissingValue {
        /// The flag.
        flag: String,
        /// An example of correct use.
        example: &'static str,
    },
    /// A remap rule that is not `[node:]from:=to` with valid names.
    #[error("invalid remap rule `{rule}`: {reason}")]
    BadRemap {
        /// The rule as given.
        rule: String,
        /// What is wrong.
        reason: String,
    },
    /// A parameter rule that is not `[node:]name:=value`.
    #[error("invalid parameter rule `{rule}`: {reason}")]
    BadParam {
        /// The rule as given.
        rule: String,
        /// What is wrong.
        reason: String,
    },
    /// An unknown log level.
    #[error("invalid log level `{value}`: use debug, info, warn, error or fatal, optionally as logger:=level")]
    BadLogLevel {
        /// The value as given.
        value: String,
    },
    /// A ROS argument this implementation recognises but does not support.
    #[error("`{flag}` is not supported: {reason}")]
    Unsupported {
        /// The flag.
        flag: String,
        /// Why, and what to do instead.
        reason: &'static str,
    },
    /// Something inside a `--ros-args` section that is not a ROS argument.
    #[error("unknown ROS argument `{arg}` (after --ros-args); end the ROS arguments with `--` before the node's own arguments")]
    Unknown {
        /// The argument.
        arg: String,
    },
}

fn split_rule(rule: &str) -> Option<(Option<&str>, &str, &str)> {
    let (lhs, rhs) = rule.split_once(":=")?;
    match lhs.split_once(':') {
        Some((node, name)) => Some((Some(node), name, rhs)),
        None => Some((None, lhs, rhs)),
    }
}

fn check_rule_name(name: &str) -> Result<(), String> {
    // Validate the name's syntax by expanding it in a dummy context.
    names::expand(name, "node", "/")
        .map(|_| ())
        .map_err(|e| e.to_string())
}

fn parse_remap(rule: &str) -> Result<RemapRule, ArgsError> {
    let bad = |reason: String| ArgsError::BadRemap {
        rule: rule.to_owned(),
        reason,
    };
    let (node, from, to) =
        split_rule(rule).ok_or_else(|| bad("expected from:=to (or node:from:=to)".into()))?;
    if let Some(node) = node {
        names::validate_node_name(node).map_err(|e| bad(e.to_string()))?;
    }
    let kind = match from {
        "__ns" => {
            RemapKind::Namespace(names::normalize_namespace(to).map_err(|e| bad(e.to_string()))?)
        }
        "__node" | "__name" => {
            names::validate_node_name(to).map_err(|e| bad(e.to_string()))?;
            RemapKind::NodeName(to.to_owned())
        }
        _ => {
            check_rule_name(from).map_err(|e| bad(format!("left side: {e}")))?;
            check_rule_name(to).map_err(|e| bad(format!("right side: {e}")))?;
            RemapKind::Name {
                from: from.to_owned(),
                to: to.to_owned(),
            }
        }
    };
    Ok(RemapRule {
        node: node.map(str::to_owned),
        kind,
    })
}

fn parse_param(rule: &str) -> Result<ParamSource, ArgsError> {
    let bad = |reason: String| ArgsError::BadParam {
        rule: rule.to_owned(),
        reason,
    };
    let (node, name, value) =
        split_rule(rule).ok_or_else(|| bad("expected name:=value (or node:name:=value)".into()))?;
    if let Some(node) = node {
        names::validate_node_name(node).map_err(|e| bad(e.to_string()))?;
    }
    if name.is_empty()
        || name
            .split('.')
            .any(|t| t.is_empty() || !t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
    {
        return Err(bad(format!(
            "`{name}` is not a parameter name (`.`-separated tokens of letters, digits, `_`)"
        )));
    }
    Ok(ParamSource::Inline {
        node: node.map(str::to_owned),
        name: name.to_owned(),
        value: value.to_owned(),
    })
}

fn parse_log_level(value: &str) -> Result<LogLevelRule, ArgsError> {
    let bad = || ArgsError::BadLogLevel {
        value: value.to_owned(),
    };
    match value.split_once(":=") {
        Some((logger, level)) if !logger.is_empty() => Ok(LogLevelRule {
            logger: Some(logger.to_owned()),
            level: LogLevel::parse(level).ok_or_else(bad)?,
        }),
        Some(_) => Err(bad()),
        None => Ok(LogLevelRule {
            logger: None,
            level: LogLevel::parse(value).ok_or_else(bad)?,
        }),
    }
}

/// Splits a command line (without the program name) into ROS arguments and user arguments.
///
/// ```
/// let parsed = hitl_ros::args::parse_args([
///     "echo", "--ros-args", "-r", "__ns:=/robot_0", "-p", "count:=3", "--", "x",
/// ])
/// .unwrap();
/// assert_eq!(parsed.user, ["echo", "x"]);
/// assert_eq!(parsed.ros.remaps.len(), 1);
/// ```
pub fn parse_args<I, S>(args: I) -> Result<ParsedArgs, ArgsError>
where
    I: IntoIterator<Item = S>,
    S: Into<String>,
{
    let mut parsed = ParsedArgs::default();
    let mut in_ros = false;
    let mut it = args.into_iter().map(Into::into);
    while let Some(arg) = it.next() {
        if !in_ros {
            if arg == "--ros-args" {
                in_ros = true;
            } else {
                parsed.user.push(arg);
            }
            continue;
        }
        let mut value = |flag: &str, example: &'static str| {
            it.next().ok_or_else(|| ArgsError::MissingValue {
                flag: flag.to_owned(),
                example,
            })
        };
        match arg.as_str() {
            "--" => in_ros = false,
            "--ros-args" => {}
            "-r" | "--remap" => {
                let rule = value(&arg, "-r chatter:=/robot_0/chatter")?;
                parsed.ros.remaps.push(parse_remap(&rule)?);
            }
            "-p" | "--param" => {
                let rule = value(&arg, "-p rate_hz:=20.0")?;
                parsed.ros.params.push(parse_param(&rule)?);
            }
            "--params-file" => {
                let path = value(&arg, "--params-file config/params.yaml")?;
                parsed.ros.params.push(ParamSource::File(PathBuf::from(path)));
            }
            "--log-level" => {
                let level = value(&arg, "--log-level debug")?;
                parsed.ros.log_levels.push(parse_log_level(&level)?);
            }
            "--enable-rosout-logs" => parsed.ros.rosout_logs = Some(true),
            "--disable-rosout-logs" => parsed.ros.rosout_logs = Some(false),
            "--enable-stdout-logs" => parsed.ros.stdout_logs = Some(true),
            "--disable-stdout-logs" => parsed.ros.stdout_logs = Some(false),
            "--enable-external-lib-logs" => parsed.ros.external_lib_logs = Some(true),
            "--disable-external-lib-logs" => parsed.ros.external_lib_logs = Some(false),
            "-e" | "--enclave" => {
                return Err(ArgsError::Unsupported {
                    flag: arg,
                    reason: "SROS2 enclaves need DDS security, which these nodes are built without; run without an enclave (in a trusted, isolated network)",
                })
            }
            "--log-config-file" => {
                return Err(ArgsError::Unsupported {
                    flag: arg,
                    reason: "log configuration files are not supported; use --log-level [logger:=]level",
                })
            }
            _ => return Err(ArgsError::Unknown { arg }),
        }
    }
    Ok(parsed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<ParsedArgs, ArgsError> {
        parse_args(args.iter().copied())
    }

    #[test]
    fn no_ros_args() {
        let p = parse(&["echo", "/x", "--", "-r"]).unwrap();
        assert_eq!(p.user, ["echo", "/x", "--", "-r"]);
        assert_eq!(p.ros, RosArgs::default());
    }

    #[test]
    fn section_until_double_dash_then_user_args() {
        let p = parse(&[
            "a",
            "--ros-args",
            "-r",
            "__ns:=/robot_0/",
            "--",
            "b",
            "--",
            "c",
        ])
        .unwrap();
        assert_eq!(p.user, ["a", "b", "--", "c"]);
        assert_eq!(
            p.ros.remaps,
            [RemapRule {
                node: None,
                kind: RemapKind::Namespace("/robot_0".into())
            }]
        );
    }

    #[test]
    fn several_sections() {
        let p = parse(&[
            "--ros-args",
            "-p",
            "a:=1",
            "--",
            "x",
            "--ros-args",
            "--param",
            "b:=[1, 2]",
            "--ros-args",
            "--remap",
            "__node:=n2",
        ])
        .unwrap();
        assert_eq!(p.user, ["x"]);
        assert_eq!(
            p.ros.params,
            [
                ParamSource::Inline {
                    node: None,
                    name: "a".into(),
                    value: "1".into()
                },
                ParamSource::Inline {
                    node: None,
                    name: "b".into(),
                    value: "[1, 2]".into()
                },
            ]
        );
        assert_eq!(p.ros.remaps[0].kind, RemapKind::NodeName("n2".into()));
    }

    #[test]
    fn remaps_with_node_prefix_and_private_names() {
        let p = parse(&[
            "--ros-args",
            "-r",
            "sim:cmd:=/robot_0/cmd",
            "-r",
            "~/status:=status2",
            "-r",
            "__name:=old",
        ])
        .unwrap();
        assert_eq!(
            p.ros.remaps[0],
            RemapRule {
                node: Some("sim".into()),
                kind: RemapKind::Name {
                    from: "cmd".into(),
                    to: "/robot_0/cmd".into()
                }
            }
        );
        assert!(p.ros.remaps[0].applies_to("sim") && !p.ros.remaps[0].applies_to("gate"));
        assert!(p.ros.remaps[1].applies_to("anything"));
        assert_eq!(p.ros.remaps[2].kind, RemapKind::NodeName("old".into()));
    }

    #[test]
    fn param_values_keep_their_colons_and_equals() {
        let p = parse(&[
            "--ros-args",
            "-p",
            "url:=http://x:80/a=b",
            "-p",
            "gate:k:=v",
        ])
        .unwrap();
        assert_eq!(
            p.ros.params,
            [
                ParamSource::Inline {
                    node: None,
                    name: "url".into(),
                    value: "http://x:80/a=b".into()
                },
                ParamSource::Inline {
                    node: Some("gate".into()),
                    name: "k".into(),
                    value: "v".into()
                },
            ]
        );
    }

    #[test]
    fn params_files_keep_their_order_with_inline_params() {
        let p = parse(&[
            "--ros-args",
            "-p",
            "a:=1",
            "--params-file",
            "f.yaml",
            "-p",
            "a:=2",
        ])
        .unwrap();
        assert_eq!(p.ros.params[1], ParamSource::File("f.yaml".into()));
        assert_eq!(p.ros.params.len(), 3);
    }

    #[test]
    fn log_options() {
        let p = parse(&[
            "--ros-args",
            "--log-level",
            "DEBUG",
            "--log-level",
            "rustdds:=warn",
            "--disable-rosout-logs",
            "--enable-stdout-logs",
            "--disable-external-lib-logs",
        ])
        .unwrap();
        assert_eq!(
            p.ros.log_levels[0],
            LogLevelRule {
                logger: None,
                level: LogLevel::Debug
            }
        );
        assert_eq!(
            p.ros.log_levels[1],
            LogLevelRule {
                logger: Some("rustdds".into()),
                level: LogLevel::Warn
            }
        );
        assert_eq!(p.ros.rosout_logs, Some(false));
        assert_eq!(p.ros.stdout_logs, Some(true));
        assert_eq!(p.ros.external_lib_logs, Some(false));
        assert!(matches!(
            parse(&["--ros-args", "--log-level", "loud"]),
            Err(ArgsError::BadLogLevel { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "--log-level", ":=info"]),
            Err(ArgsError::BadLogLevel { .. })
        ));
    }

    #[test]
    fn errors() {
        assert!(matches!(
            parse(&["--ros-args", "-r"]),
            Err(ArgsError::MissingValue { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-p"]),
            Err(ArgsError::MissingValue { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "--params-file"]),
            Err(ArgsError::MissingValue { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-r", "a=b"]),
            Err(ArgsError::BadRemap { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-r", "__ns:=robot_0"]),
            Err(ArgsError::BadRemap { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-r", "__node:=a/b"]),
            Err(ArgsError::BadRemap { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-r", "a:=b-c"]),
            Err(ArgsError::BadRemap { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-r", "1n:a:=b"]),
            Err(ArgsError::BadRemap { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-p", "a=1"]),
            Err(ArgsError::BadParam { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-p", ":=1"]),
            Err(ArgsError::BadParam { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-p", "a..b:=1"]),
            Err(ArgsError::BadParam { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "--enclave", "/e"]),
            Err(ArgsError::Unsupported { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-e", "/e"]),
            Err(ArgsError::Unsupported { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "--log-config-file", "f"]),
            Err(ArgsError::Unsupported { .. })
        ));
        let e = parse(&["--ros-args", "-r", "a:=b", "extra"]).unwrap_err();
        assert_eq!(
            e,
            ArgsError::Unknown {
                arg: "extra".into()
            }
        );
        assert!(e.to_string().contains("--"), "{e}");
    }
}
