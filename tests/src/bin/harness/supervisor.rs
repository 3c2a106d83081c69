//! The node processes: started as `ros2 run` would (the executable with `--ros-args`), each in
//! its own process group and with a parent-death signal, output to one log file per node;
//! watched for exits; stopped as `ros2 launch` does (SIGINT, then SIGTERM, then SIGKILL).

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use hitl_ros::testing::ISOLATED_ENV;
use nix::sys::signal::{killpg, Signal};
use nix::unistd::Pid;

/// What to start.
#[derive(Debug, Clone)]
pub struct NodeCommand {
    /// The role (`sim_robot`, ...).
    pub role: &'static str,
    /// The robot it belongs to, for per-robot nodes.
    pub robot: Option<u32>,
    /// The executable.
    pub program: PathBuf,
    /// Its arguments (`--ros-args ...`).
    pub args: Vec<String>,
    /// The network namespace it runs in (`--hosts`: `ip netns exec HOST`), or the harness's.
    pub host: Option<String>,
}

impl NodeCommand {
    /// `robot_0/sim_robot` or `fleet_queue`.
    pub fn name(&self) -> String {
        match self.robot {
            Some(i) => format!("robot_{i}/{}", self.role),
            None => self.role.to_owned(),
        }
    }

    /// The command line, as a shell would show it.
    pub fn display(&self) -> String {
        self.host
            .iter()
            .map(|h| format!("ip netns exec {h}"))
            .chain(std::iter::once(self.program.display().to_string()))
            .chain(self.args.iter().cloned())
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A node process and its history.
pub struct Supervised {
    /// How it was started.
    pub command: NodeCommand,
    /// Its log file.
    pub log: PathBuf,
    child: Option<Child>,
    /// When the current process was started.
    pub started: Instant,
    /// How often it was restarted.
    pub restarts: u32,
}

impl Supervised {
    /// The pid of its current process, while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }
}

/// A node process that ended on its own.
#[derive(Debug, Clone)]
pub struct Exit {
    /// Index into [`Supervisor::nodes`].
    pub index: usize,
    /// The node's name.
    pub name: String,
    /// How it ended.
    pub status: ExitStatus,
    /// How long it had run.
    pub uptime: Duration,
    /// Its log file.
    pub log: PathBuf,
}

/// `exit status 3`, `killed by SIGKILL`.
pub fn describe_status(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code}"),
        (None, Some(sig)) => match Signal::try_from(sig) {
            Ok(s) => format!("killed by {s}"),
            Err(_) => format!("killed by signal {sig}"),
        },
        (None, None) => status.to_string(),
    }
}

/// The last `lines` lines of a log file (for crash reports).
pub fn log_tail(path: &Path, lines: usize) -> String {
    let Ok(mut f) = File::open(path) else {
        return String::new();
    };
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    let _ = f.seek(SeekFrom::Start(len.saturating_sub(16 * 1024)));
    let mut text = String::new();
    let _ = f.read_to_string(&mut text);
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Every node process of the run.
pub struct Supervisor {
    /// The nodes, in start order.
    pub nodes: Vec<Supervised>,
    log_dir: PathBuf,
    /// `setpriv`, which sets the parent-death signal before it executes the node.
    setpriv: Option<PathBuf>,
    /// Restarts waiting for their time: (node index, when).
    scheduled: Vec<(usize, Instant)>,
}

fn find_in_path(exe: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|dir| dir.join(exe))
            .find(|p| p.is_file())
    })
}

impl Supervisor {
    /// A supervisor writing logs under `log_dir`.
    pub fn new(log_dir: PathBuf) -> Self {
        let setpriv = find_in_path("setpriv");
        if setpriv.is_none() {
            eprintln!(
                "harness: warning: `setpriv` (util-linux) not found: the nodes will not die with \
                 the harness if it is killed with SIGKILL (they are still stopped on every other exit)"
            );
        }
        Self {
            nodes: Vec::new(),
            log_dir,
            setpriv,
            scheduled: Vec::new(),
        }
    }

    fn spawn(&self, command: &NodeCommand, log: &Path) -> io::Result<Child> {
        let out = File::options().create(true).append(true).open(log)?;
        let err = out.try_clone()?;
        // The parent-death signal is set in the child between fork and exec; the standard
        // library's pre_exec hook would need unsafe code (forbidden here), so `setpriv` sets
        // it and then executes the node (same process, same pid, same process group).
        // `ip netns exec` executes its command in place too (`--hosts`).
        let mut chain: Vec<std::ffi::OsString> = Vec::new();
        if let Some(host) = &command.host {
            chain.extend(["ip", "netns", "exec", host.as_str()].map(Into::into));
        }
        if let Some(setpriv) = &self.setpriv {
            chain.push(setpriv.clone().into());
            chain.extend(["--pdeathsig", "KILL", "--"].map(Into::into));
        }
        chain.push(command.program.clone().into());
        let mut cmd = Command::new(&chain[0]);
        cmd.args(&chain[1..]);
        cmd.args(&command.args)
            .envs(ISOLATED_ENV.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            // Its own process group: a terminal's Ctrl-C reaches only the harness, which
            // stops the nodes in order, and a signal to the group reaches any child it has.
            .process_group(0);
        cmd.spawn()
    }

    /// Starts a node.
    pub fn start(&mut self, command: NodeCommand) -> io::Result<usize> {
        let log = self
            .log_dir
            .join(format!("{}.log", command.name().replace('/', "_")));
        let child = self.spawn(&command, &log)?;
        eprintln!(
            "harness: started {} (pid {}): {}",
            command.name(),
            child.id(),
            command.display()
        );
        self.nodes.push(Supervised {
            command,
            log,
            child: Some(child),
            started: Instant::now(),
            restarts: 0,
        });
        Ok(self.nodes.len() - 1)
    }

    /// Starts node `index` again after it exited.
    pub fn restart(&mut self, index: usize) -> io::Result<()> {
        let (command, log) = {
            let n = &self.nodes[index];
            (n.command.clone(), n.log.clone())
        };
        let child = self.spawn(&command, &log)?;
        eprintln!("harness: restarted {} (pid {})", command.name(), child.id());
        let n = &mut self.nodes[index];
        n.child = Some(child);
        n.started = Instant::now();
        n.restarts += 1;
        Ok(())
    }

    /// Restarts node `index` at `at` (see [`Supervisor::restart_due`]).
    pub fn schedule_restart(&mut self, index: usize, at: Instant) {
        self.scheduled.push((index, at));
    }

    /// Restarts the scheduled nodes whose time has come; returns the failures.
    pub fn restart_due(&mut self) -> Vec<(String, io::Error)> {
        let now = Instant::now();
        let (due, later): (Vec<_>, Vec<_>) =
            self.scheduled.drain(..).partition(|(_, at)| *at <= now);
        self.scheduled = later;
        due.into_iter()
            .filter_map(|(index, _)| {
                self.restart(index)
                    .err()
                    .map(|e| (self.nodes[index].command.name(), e))
            })
            .collect()
    }

    /// The nodes that exited since the last call.
    pub fn poll(&mut self) -> Vec<Exit> {
        let mut exits = Vec::new();
        for (index, n) in self.nodes.iter_mut().enumerate() {
            let Some(child) = n.child.as_mut() else {
                continue;
            };
            if let Ok(Some(status)) = child.try_wait() {
                n.child = None;
                exits.push(Exit {
                    index,
                    name: n.command.name(),
                    status,
                    uptime: n.started.elapsed(),
                    log: n.log.clone(),
                });
            }
        }
        exits
    }

    /// Stops every node: SIGINT to each process group (in reverse start order), SIGTERM after
    /// `grace`, SIGKILL after as long again. Returns how each ended, by name.
    pub fn shutdown(&mut self, grace: Duration) -> Vec<(String, ExitStatus)> {
        let mut ended = Vec::new();
        let steps = [
            (Signal::SIGINT, grace),
            (Signal::SIGTERM, grace),
            (Signal::SIGKILL, Duration::from_secs(5)),
        ];
        for (signal, wait) in steps {
            for n in self.nodes.iter().rev() {
                if let Some(child) = &n.child {
                    if let Ok(pid) = i32::try_from(child.id()) {
                        // Already gone (and reaped below) is fine.
                        let _ = killpg(Pid::from_raw(pid), signal);
                    }
                }
            }
            let deadline = Instant::now() + wait;
            loop {
                for n in &mut self.nodes {
                    if let Some(child) = n.child.as_mut() {
                        if let Ok(Some(status)) = child.try_wait() {
                            if signal != Signal::SIGINT {
                                eprintln!(
                                    "harness: {} needed {signal} to stop ({})",
                                    n.command.name(),
                                    describe_status(status)
                                );
                            }
                            ended.push((n.command.name(), status));
                            n.child = None;
                        }
                    }
                }
                if self.nodes.iter().all(|n| n.child.is_none()) || Instant::now() >= deadline {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            if self.nodes.iter().all(|n| n.child.is_none()) {
                break;
            }
        }
        ended
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        // Any exit path (an error, a panic unwinding): nothing outlives the harness.
        for n in &mut self.nodes {
            if let Some(child) = n.child.as_mut() {
                if let Ok(pid) = i32::try_from(child.id()) {
                    let _ = killpg(Pid::from_raw(pid), Signal::SIGKILL);
                }
                let _ = child.wait();
            }
        }
    }
}
