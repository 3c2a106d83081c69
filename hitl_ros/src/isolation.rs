//! The network isolation guard: test and demo code must never open a DDS participant on a real
//! network.
//!
//! DDS discovery multicasts on every interface a process can see. Tests, benchmarks and demos
//! therefore run inside a private network namespace with only loopback (`scripts/netns-run`),
//! and refuse to start anywhere else. Production nodes on a real robot run on real networks, so
//! the guard is opt-in per process:
//!
//! - [`Isolation::Required`]: always checked. Test fixtures and demo binaries use it.
//! - [`Isolation::FromEnv`]: checked when [`REQUIRE_ISOLATION_ENV`] is set (to anything but
//!   `0`/`false`/empty). Every node binary uses it, and the test helpers, the demo harness and
//!   `scripts/netns-run` set the variable, so a node started by a test can never leak onto a
//!   network even if it was started the wrong way.
//!
//! The check reads `/proc/thread-self/net/dev`, which lists the interfaces of the calling
//! thread's own network namespace (a namespace is per thread; sockets and threads made by this
//! thread inherit it). `/sys/class/net` is not used: under `unshare -n` without a new mount
//! namespace it still shows the host's interfaces.

use std::path::Path;

use thiserror::Error;

/// Set to `1` by `scripts/netns-run` in the namespace it creates (informational marker).
pub const NETNS_MARKER_ENV: &str = "HITL_NETNS";

/// When set (not `0`/`false`/empty), node binaries refuse to open DDS outside a loopback-only
/// network namespace.
pub const REQUIRE_ISOLATION_ENV: &str = "HITL_REQUIRE_ISOLATION";

/// The per-namespace interface list of the calling thread.
pub const PROC_NET_DEV: &str = "/proc/thread-self/net/dev";

/// When to enforce the loopback-only rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isolation {
    /// Always: test fixtures and demos.
    Required,
    /// Only when [`REQUIRE_ISOLATION_ENV`] is set: production node binaries.
    FromEnv,
}

/// Why the guard refused.
#[derive(Debug, Error)]
pub enum IsolationError {
    /// Interfaces other than `lo` are visible.
    #[error("refusing to open a DDS participant: this process sees network interfaces other than loopback ({}); tests and demos must run in a private network namespace with only loopback: scripts/netns-run <command>", interfaces.join(", "))]
    NotIsolated {
        /// The non-loopback interfaces seen.
        interfaces: Vec<String>,
    },
    /// The interface list could not be read.
    #[error("cannot check network isolation: reading {path}: {source}")]
    Unreadable {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// The interface names in the text of a `/proc/net/dev` file.
pub fn parse_proc_net_dev(text: &str) -> Vec<String> {
    text.lines()
        .filter_map(|line| line.split_once(':'))
        .map(|(name, _)| name.trim().to_owned())
        .filter(|name| !name.is_empty() && !name.contains('|'))
        .collect()
}

/// The interfaces of the calling process's network namespace, read from `path` (normally
/// [`PROC_NET_DEV`]).
pub fn interfaces_from(path: &Path) -> Result<Vec<String>, IsolationError> {
    std::fs::read_to_string(path)
        .map(|text| parse_proc_net_dev(&text))
        .map_err(|source| IsolationError::Unreadable {
            path: path.display().to_string(),
            source,
        })
}

/// The interfaces of the calling process's network namespace.
pub fn current_interfaces() -> Result<Vec<String>, IsolationError> {
    interfaces_from(Path::new(PROC_NET_DEV))
}

/// Whether `name` is one of the links that `tests/harness --hosts` creates inside the private
/// namespace between its host namespaces (the bridge `hitlbr0`, veth ends `hitlb<k>` and
/// `hitlh<k>`; never a physical interface): the guard lets them pass as it lets `lo` pass.
pub fn is_private_hosts_link(name: &str) -> bool {
    name == "hitlbr0"
        || ["hitlb", "hitlh"].iter().any(|p| {
            name.strip_prefix(p)
                .is_some_and(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()))
        })
}

/// Ok if `interfaces` holds nothing but `lo` and the private hosts' links
/// ([`is_private_hosts_link`]).
pub fn check_loopback_only<S: AsRef<str>>(interfaces: &[S]) -> Result<(), IsolationError> {
    let others: Vec<String> = interfaces
        .iter()
        .map(|s| s.as_ref())
        .filter(|name| *name != "lo" && !is_private_hosts_link(name))
        .map(str::to_owned)
        .collect();
    if others.is_empty() {
        Ok(())
    } else {
        Err(IsolationError::NotIsolated { interfaces: others })
    }
}

/// Whether an environment value of [`REQUIRE_ISOLATION_ENV`] asks for isolation. Anything but
/// unset, empty, `0` or `false` does (fail safe: a typo still isolates).
pub fn flag_requires_isolation(value: Option<&str>) -> bool {
    match value.map(str::trim) {
        None | Some("" | "0") => false,
        Some(v) => !v.eq_ignore_ascii_case("false"),
    }
}

/// Whether this process's environment asks for isolation.
pub fn isolation_required_by_env() -> bool {
    flag_requires_isolation(std::env::var(REQUIRE_ISOLATION_ENV).ok().as_deref())
}

/// The guard with its inputs injected: `env_flag` is the value of [`REQUIRE_ISOLATION_ENV`],
/// `interfaces` lists the namespace's interfaces (called only when the check applies).
pub fn enforce_with(
    policy: Isolation,
    env_flag: Option<&str>,
    interfaces: impl FnOnce() -> Result<Vec<String>, IsolationError>,
) -> Result<(), IsolationError> {
    let required = match policy {
        Isolation::Required => true,
        Isolation::FromEnv => flag_requires_isolation(env_flag),
    };
    if required {
        check_loopback_only(&interfaces()?)
    } else {
        Ok(())
    }
}

/// The guard: checks this process's namespace if `policy` (and the environment) ask for it.
pub fn enforce(policy: Isolation) -> Result<(), IsolationError> {
    enforce_with(
        policy,
        std::env::var(REQUIRE_ISOLATION_ENV).ok().as_deref(),
        current_interfaces,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOST: &str = "Inter-|   Receive                                                |  Transmit
 face |bytes    packets errs drop fifo frame compressed multicast|bytes    packets errs drop fifo colls carrier compressed
    lo:    3193      29    0    0    0     0          0         0     3193      29    0    0    0     0       0          0
  eth0: 1234 5 0 0 0 0 0 0 1234 5 0 0 0 0 0 0
wlp2s0:1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16
";
    const NETNS: &str = "Inter-|   Receive                                                |  Transmit
 face |bytes    packets errs drop fifo frame compressed multicast|bytes    packets errs drop fifo colls carrier compressed
    lo:       0       0    0    0    0     0          0         0        0       0    0    0    0     0       0          0
";

    #[test]
    fn parses_interface_names() {
        assert_eq!(parse_proc_net_dev(HOST), ["lo", "eth0", "wlp2s0"]);
        assert_eq!(parse_proc_net_dev(NETNS), ["lo"]);
    }

    #[test]
    fn loopback_only_passes_anything_else_fails() {
        assert!(check_loopback_only(&parse_proc_net_dev(NETNS)).is_ok());
        assert!(check_loopback_only::<&str>(&[]).is_ok());
        // The links of `tests/harness --hosts` between its private host namespaces.
        assert!(check_loopback_only(&["lo", "hitlh3", "hitlbr0"]).is_ok());
        assert!(check_loopback_only(&["lo", "hitlh3", "eth0"]).is_err());
        for other in ["hitl_veth0", "hitlh", "hitlbr1", "hitlb2x", "hitl"] {
            assert!(check_loopback_only(&[other]).is_err(), "{other}");
        }
        let err = check_loopback_only(&parse_proc_net_dev(HOST)).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("eth0, wlp2s0") && msg.contains("scripts/netns-run"),
            "{msg}"
        );
    }

    #[test]
    fn policy_and_env_flag() {
        let host = || Ok(parse_proc_net_dev(HOST));
        let netns = || Ok(parse_proc_net_dev(NETNS));
        assert!(enforce_with(Isolation::Required, None, host).is_err());
        assert!(enforce_with(Isolation::Required, None, netns).is_ok());
        assert!(enforce_with(Isolation::FromEnv, None, host).is_ok());
        assert!(enforce_with(Isolation::FromEnv, Some("0"), host).is_ok());
        assert!(enforce_with(Isolation::FromEnv, Some("false"), host).is_ok());
        assert!(enforce_with(Isolation::FromEnv, Some("1"), host).is_err());
        assert!(enforce_with(Isolation::FromEnv, Some("yes please"), host).is_err());
        assert!(enforce_with(Isolation::FromEnv, Some("1"), netns).is_ok());
    }

    #[test]
    fn unreadable_list_is_an_error_when_the_check_applies() {
        let missing = Path::new("/nonexistent/net/dev");
        assert!(matches!(
            interfaces_from(missing),
            Err(IsolationError::Unreadable { .. })
        ));
        assert!(enforce_with(Isolation::Required, None, || interfaces_from(missing)).is_err());
        assert!(enforce_with(Isolation::FromEnv, None, || interfaces_from(missing)).is_ok());
    }

    #[test]
    fn reads_this_process_namespace() {
        // Whatever namespace the test runs in, the file is readable and lists loopback.
        let names = current_interfaces().unwrap();
        assert!(names.iter().any(|n| n == "lo"), "{names:?}");
    }
}
