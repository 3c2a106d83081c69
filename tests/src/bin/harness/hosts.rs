//! `--hosts`: the fleet across hosts, as a lab runs it (issue 18). Inside the private network
//! namespace the harness runs in (`scripts/netns-run`), it makes one network namespace per host
//! — `hitl-ws`, the workstation (planner, queue, operator, recorders and the harness itself),
//! and `hitl-r<i>` per robot (its simulator, gate, perception and policy runner) — each with a
//! veth pair (`hitlh<k>` inside, `hitlb<k>` outside) on one bridge (`hitlbr0`, multicast
//! snooping off so discovery floods), addresses 10.77.0.<k + 1>/24 and the multicast route on
//! the link. Nothing leaves the private namespace: the bridge has no other port. DDS discovery
//! then runs across hosts exactly as on a lab's switch. With `--netem SPEC`, each robot's link
//! gets `tc qdisc ... netem SPEC` at both ends (latency, jitter, loss both ways).
//!
//! The namespaces are named in a mount namespace of the harness's own (a tmpfs on
//! `/run/netns`), so nothing is left on the host; they end with the processes in them. Node
//! processes are started with `ip netns exec <host>` (which executes the node in place: the pid
//! is the node's). The harness moves itself into the workstation by executing itself again
//! there, with [`READY_ENV`] set.

use std::os::unix::process::CommandExt;
use std::process::Command;

use anyhow::{bail, Context, Result};

/// Set in the harness's environment once it runs in the workstation namespace.
pub const READY_ENV: &str = "HITL_HOSTS_READY";

/// The workstation's namespace.
pub const WORKSTATION: &str = "hitl-ws";

/// The name given to the namespace the harness started in, which holds the bridge: once the
/// harness has moved itself into the workstation, no process may be left in it, and a
/// namespace without processes or a name is destroyed with its bridge and links.
pub const SWITCH: &str = "hitl-switch";

/// The bridge joining the hosts.
pub const BRIDGE: &str = "hitlbr0";

/// The links' MTU: jumbo frames, as on a lab's camera network. With Ethernet's 1500 bytes a
/// recorder on the workstation makes each camera frame hundreds of DATA_FRAG datagrams, and
/// the simulator's one rustdds event loop, which sends them, starves its `joint_states`: every
/// gate reported its robot lost (measured with `--record`, 2 robots; tests/README.md).
pub const MTU: u32 = 9000;

/// Robot `i`'s namespace.
pub fn robot_host(i: u32) -> String {
    format!("hitl-r{i}")
}

/// The host a node runs on: a robot's own nodes on the robot, its recorder and every shared
/// node on the workstation.
pub fn host_of(role: &str, robot: Option<u32>) -> String {
    match robot {
        Some(i) if role != "recorder" => robot_host(i),
        _ => WORKSTATION.to_owned(),
    }
}

/// The outer (bridge) end of host `k`'s link: `k` 0 is the workstation, `i + 1` robot `i`.
pub fn bridge_port(k: u32) -> String {
    format!("hitlb{k}")
}

/// Whether this harness already runs inside the hosts' workstation.
pub fn inside() -> bool {
    std::env::var_os(READY_ENV).is_some()
}

fn run(program: &str, args: &[&str]) -> Result<()> {
    let out = Command::new(program)
        .args(args)
        .output()
        .with_context(|| format!("cannot run {program} (iproute2, util-linux)"))?;
    if !out.status.success() {
        bail!(
            "`{program} {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

/// Builds the hosts for `robots` robots, `netem` on each robot's link.
pub fn build(robots: u32, netem: Option<&str>) -> Result<()> {
    let interfaces = hitl_ros::isolation::current_interfaces()?;
    if interfaces.iter().any(|n| n != "lo") {
        bail!(
            "--hosts builds its hosts inside a private network namespace with only loopback; \
             this one has {} (run it as tests/harness does, under scripts/netns-run)",
            interfaces.join(", ")
        );
    }
    // A mount namespace of our own, so that the namespace names (bind mounts under
    // /run/netns) stay ours. Single-threaded here: nothing has been started yet.
    nix::sched::unshare(nix::sched::CloneFlags::CLONE_NEWNS)
        .context("--hosts needs root (unshare of the mount namespace)")?;
    run("mount", &["--make-rprivate", "/"])?;
    std::fs::create_dir_all("/run/netns").context("cannot create /run/netns")?;
    run("mount", &["-t", "tmpfs", "hitl-netns", "/run/netns"])?;
    run(
        "ip",
        &["netns", "attach", SWITCH, &std::process::id().to_string()],
    )?;
    run("ip", &["link", "add", BRIDGE, "type", "bridge"])?;
    run(
        "ip",
        &[
            "link",
            "set",
            BRIDGE,
            "type",
            "bridge",
            "mcast_snooping",
            "0",
        ],
    )?;
    run("ip", &["link", "set", BRIDGE, "up"])?;
    let hosts: Vec<String> = std::iter::once(WORKSTATION.to_owned())
        .chain((0..robots).map(robot_host))
        .collect();
    let mut shown = Vec::new();
    for (k, host) in (0u32..).zip(&hosts) {
        let inner = format!("hitlh{k}");
        let outer = bridge_port(k);
        let addr = format!("10.77.0.{}/24", k + 1);
        run("ip", &["netns", "add", host])?;
        run(
            "ip",
            &[
                "link", "add", &outer, "type", "veth", "peer", "name", &inner,
            ],
        )?;
        run("ip", &["link", "set", &outer, "mtu", &MTU.to_string()])?;
        run("ip", &["link", "set", &inner, "mtu", &MTU.to_string()])?;
        run("ip", &["link", "set", &inner, "netns", host])?;
        run("ip", &["link", "set", &outer, "master", BRIDGE, "up"])?;
        run("ip", &["-n", host, "link", "set", "lo", "up"])?;
        run("ip", &["-n", host, "addr", "add", &addr, "dev", &inner])?;
        run(
            "ip",
            &["-n", host, "link", "set", &inner, "up", "multicast", "on"],
        )?;
        run(
            "ip",
            &["-n", host, "route", "add", "224.0.0.0/4", "dev", &inner],
        )?;
        if let (Some(spec), true) = (netem, k > 0) {
            let words: Vec<&str> = spec.split_whitespace().collect();
            for (ns, dev) in [(None, &outer), (Some(host.as_str()), &inner)] {
                let mut args: Vec<&str> = Vec::new();
                if let Some(ns) = ns {
                    args.extend(["-n", ns]);
                }
                args.extend(["qdisc", "add", "dev", dev.as_str(), "root", "netem"]);
                args.extend(&words);
                run("tc", &args).context("--netem")?;
            }
        }
        shown.push(format!("{host} {}", &addr[..addr.len() - 3]));
    }
    // A participant joins its multicast groups once, at start-up, on the links that are up
    // then: start no node before every link has its carrier (a veth's comes a moment later).
    let t0 = std::time::Instant::now();
    for (k, host) in (0u32..).zip(&hosts) {
        let inner = format!("hitlh{k}");
        loop {
            let out = Command::new("ip")
                .args(["-n", host, "-o", "link", "show", "dev", &inner])
                .output()
                .context("ip link show")?;
            if String::from_utf8_lossy(&out.stdout).contains("LOWER_UP") {
                break;
            }
            if t0.elapsed() > std::time::Duration::from_secs(10) {
                bail!("the link {inner} of {host} did not come up within 10 s");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
    eprintln!(
        "harness: hosts on bridge {BRIDGE}: {}{}",
        shown.join(", "),
        netem
            .map(|s| format!("; netem `{s}` on each robot's link, both ways"))
            .unwrap_or_default()
    );
    Ok(())
}

/// Executes this harness again in the workstation namespace (returns only on failure).
pub fn reexec_in_workstation() -> anyhow::Error {
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => return anyhow::Error::new(e).context("the harness's own executable"),
    };
    let e = Command::new("ip")
        .args(["netns", "exec", WORKSTATION])
        .arg(exe)
        .args(std::env::args_os().skip(1))
        .env(READY_ENV, "1")
        .exec();
    anyhow::Error::new(e).context("cannot execute the harness in the workstation namespace")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_nodes_run_on_the_robot_and_the_rest_on_the_workstation() {
        assert_eq!(host_of("sim_robot", Some(3)), "hitl-r3");
        assert_eq!(host_of("teleop_gate", Some(0)), "hitl-r0");
        assert_eq!(host_of("policy_runner", Some(1)), "hitl-r1");
        assert_eq!(host_of("recorder", Some(1)), WORKSTATION);
        assert_eq!(host_of("fleet_queue", None), WORKSTATION);
        assert_eq!(bridge_port(2), "hitlb2");
        // Every interface name passes the isolation guard's private-hosts rule.
        hitl_ros::isolation::check_loopback_only(&[BRIDGE, &bridge_port(64), "hitlh64"]).unwrap();
    }
}
