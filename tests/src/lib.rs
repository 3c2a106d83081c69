//! Integration tests and the launch-less harness of HITL-TAMP.
//!
//! This library holds what the DDS integration tests (`tests/tests/`) share:
//!
//! - [`netns::enter_private_namespace`]: gives the calling test thread (and every process it
//!   starts) a fresh network namespace with only loopback, so tests that run in parallel never
//!   see each other's DDS traffic, and nothing ever reaches a real network;
//! - [`process::NodeProcess`]: a node process with piped output, deadlines on every wait, and
//!   a kill on drop, started with the isolation flag so the node's own guard applies too;
//! - [`binaries`]: where the binaries under test are.
//!
//! The fixture binary `dds_fixture` (`src/bin/dds_fixture.rs`) provides the service and action
//! peers and a discovery probe.

pub mod netns {
    //! Per-test private network namespaces.

    use std::process::Command;

    use hitl_ros::isolation;
    use nix::sched::{unshare, CloneFlags};
    use thiserror::Error;

    /// Why the private namespace could not be made.
    #[derive(Debug, Error)]
    pub enum NetnsError {
        /// `unshare(CLONE_NEWNET)` failed.
        #[error("cannot create a private network namespace for this test ({0}); run the tests as root or under scripts/netns-run (which falls back to a user namespace)")]
        Unshare(nix::Error),
        /// Setting up loopback failed.
        #[error("setting up loopback in the test's namespace: `ip {args}` failed: {reason}")]
        Ip {
            /// The `ip` arguments.
            args: String,
            /// What went wrong.
            reason: String,
        },
        /// The namespace is not loopback-only after all.
        #[error(transparent)]
        NotIsolated(#[from] isolation::IsolationError),
    }

    fn ip(args: &[&str]) -> Result<(), NetnsError> {
        let err = |reason: String| NetnsError::Ip {
            args: args.join(" "),
            reason,
        };
        let out = Command::new("ip")
            .args(args)
            .output()
            .map_err(|e| err(e.to_string()))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(err(String::from_utf8_lossy(&out.stderr).trim().to_owned()))
        }
    }

    /// Moves the calling thread into a fresh network namespace with only loopback (up, with
    /// multicast and a 224.0.0.0/4 route), and checks it. Processes started from this thread
    /// afterwards live in it too. Call it first thing in a test, on the test's own thread.
    pub fn enter_private_namespace() -> Result<(), NetnsError> {
        unshare(CloneFlags::CLONE_NEWNET).map_err(NetnsError::Unshare)?;
        ip(&["link", "set", "lo", "up"])?;
        ip(&["link", "set", "lo", "multicast", "on"])?;
        ip(&["route", "add", "224.0.0.0/4", "dev", "lo"])?;
        isolation::check_loopback_only(&isolation::current_interfaces()?)?;
        Ok(())
    }
}

pub mod logs {
    //! The node logs of a harness run (`OUT/logs/*.log`).

    use std::path::Path;

    /// Panics, naming the log and showing it, if any node log under `out/logs` contains one of
    /// `needles`.
    pub fn assert_none_contains(out: &Path, needles: &[&str]) {
        let dir = out.join("logs");
        let entries = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("cannot read {}: {e}", dir.display()));
        for log in entries.flatten() {
            let text = std::fs::read_to_string(log.path()).unwrap_or_default();
            if let Some(n) = needles.iter().find(|n| text.contains(**n)) {
                panic!("{} contains {n:?}:\n{text}", log.path().display());
            }
        }
    }
}

pub mod binaries {
    //! Paths of the binaries under test.

    use std::path::{Path, PathBuf};

    /// The directory of `harness` (a test's `env!("CARGO_BIN_EXE_harness")`), after checking
    /// that each of `executables` was built beside it (the harness builds nothing).
    pub fn beside_harness(harness: &Path, executables: &[&str]) -> PathBuf {
        let dir = harness.parent().expect("target/<profile>").to_path_buf();
        for exe in executables {
            assert!(
                dir.join(exe).is_file(),
                "{} not found: build every node first (`cargo nextest run --workspace` does)",
                dir.join(exe).display()
            );
        }
        dir
    }

    /// `hitl_topic` (from the `hitl_ros` package): `$HITL_TOPIC_BIN`, else next to the test
    /// executable's directory (`target/<profile>/hitl_topic`, built by
    /// `cargo nextest run --workspace` or `cargo build -p hitl_ros`).
    pub fn hitl_topic() -> PathBuf {
        if let Some(path) = std::env::var_os("HITL_TOPIC_BIN") {
            return PathBuf::from(path);
        }
        let exe = std::env::current_exe().expect("the test executable's path");
        // target/<profile>/deps/<test> → target/<profile>/hitl_topic
        let dir = exe
            .parent()
            .and_then(|deps| deps.parent())
            .expect("target/<profile>");
        let path = dir.join("hitl_topic");
        assert!(
            path.is_file(),
            "{} not found: build it first (`cargo build -p hitl_ros`, or run the tests with \
             `cargo nextest run --workspace`), or set HITL_TOPIC_BIN",
            path.display()
        );
        path
    }
}

pub mod process {
    //! Node processes with bounded waits.

    use std::{
        io::{BufRead, BufReader, Read},
        path::Path,
        process::{Command, ExitStatus, Stdio},
        sync::{
            mpsc::{self, Receiver, RecvTimeoutError},
            Arc, Mutex,
        },
        thread,
        time::{Duration, Instant},
    };

    use hitl_ros::testing::ISOLATED_ENV;
    use nix::{
        sys::signal::{kill, Signal},
        unistd::Pid,
    };

    /// A finished process.
    #[derive(Debug)]
    pub struct Finished {
        /// Its exit status.
        pub status: ExitStatus,
        /// Its stdout lines not read before.
        pub stdout: Vec<String>,
        /// Its whole stderr.
        pub stderr: String,
    }

    /// A running node process. Dropping it kills the process.
    pub struct NodeProcess {
        name: String,
        pid: Pid,
        /// The exit status, from the thread that waits for the process.
        exited: Receiver<std::io::Result<ExitStatus>>,
        stdout: Receiver<String>,
        stderr_lines: Receiver<String>,
        stderr: Arc<Mutex<String>>,
    }

    fn pump<R: Read + Send + 'static>(
        from: R,
        to: mpsc::Sender<String>,
        copy: Option<Arc<Mutex<String>>>,
    ) {
        thread::spawn(move || {
            for line in BufReader::new(from).lines() {
                let Ok(line) = line else { break };
                if let Some(copy) = &copy {
                    let mut all = copy
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner);
                    all.push_str(&line);
                    all.push('\n');
                }
                if to.send(line).is_err() {
                    break;
                }
            }
        });
    }

    impl NodeProcess {
        /// Starts `program args...` with `envs` and the isolation flag
        /// ([`ISOLATED_ENV`]); stdin is closed, stdout and stderr are piped.
        pub fn spawn(name: &str, program: &Path, args: &[&str], envs: &[(&str, &str)]) -> Self {
            let mut command = Command::new(program);
            command
                .args(args)
                .envs(ISOLATED_ENV.iter().copied())
                .envs(envs.iter().copied())
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped());
            let mut child = command
                .spawn()
                .unwrap_or_else(|e| panic!("{name}: cannot start {}: {e}", program.display()));
            let (out_tx, stdout) = mpsc::channel();
            let (err_tx, stderr_lines) = mpsc::channel();
            let stderr = Arc::new(Mutex::new(String::new()));
            pump(child.stdout.take().expect("piped stdout"), out_tx, None);
            pump(
                child.stderr.take().expect("piped stderr"),
                err_tx,
                Some(Arc::clone(&stderr)),
            );
            let pid = Pid::from_raw(i32::try_from(child.id()).expect("a pid fits i32"));
            let (exit_tx, exited) = mpsc::channel();
            thread::spawn(move || {
                let _ = exit_tx.send(child.wait());
            });
            Self {
                name: name.to_owned(),
                pid,
                exited,
                stdout,
                stderr_lines,
                stderr,
            }
        }

        /// Its stderr so far.
        pub fn stderr(&self) -> String {
            self.stderr
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .clone()
        }

        /// The next stdout line, waiting at most `timeout`; `None` at end of output or timeout.
        pub fn next_line(&mut self, timeout: Duration) -> Option<String> {
            self.stdout.recv_timeout(timeout).ok()
        }

        /// Waits until a stderr line contains `needle`; panics (with the stderr) after
        /// `timeout` or if the process ends first.
        pub fn wait_for_stderr(&mut self, needle: &str, timeout: Duration) {
            let deadline = Instant::now() + timeout;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.stderr_lines.recv_timeout(left) {
                    Ok(line) if line.contains(needle) => return,
                    Ok(_) => {}
                    Err(RecvTimeoutError::Timeout) => panic!(
                        "{}: no stderr line with `{needle}` within {timeout:?}; stderr:\n{}",
                        self.name,
                        self.stderr()
                    ),
                    Err(RecvTimeoutError::Disconnected) => panic!(
                        "{}: ended before printing `{needle}`; stderr:\n{}",
                        self.name,
                        self.stderr()
                    ),
                }
            }
        }

        /// Its process id.
        pub fn pid(&self) -> Pid {
            self.pid
        }

        /// Sends SIGTERM (a clean shutdown request).
        pub fn terminate(&self) {
            // The process may have exited already; then there is nothing to stop.
            let _ = kill(self.pid, Signal::SIGTERM);
        }

        /// Waits for the process to exit, at most `timeout` (then kills it and panics with its
        /// stderr). The output readers are drained until end of file.
        pub fn finish(self, timeout: Duration) -> Finished {
            let status = match self.exited.recv_timeout(timeout) {
                Ok(Ok(status)) => status,
                Ok(Err(e)) => panic!("{}: waiting for it: {e}", self.name),
                Err(_) => {
                    let _ = kill(self.pid, Signal::SIGKILL);
                    panic!(
                        "{}: still running after {timeout:?}; killed. stderr:\n{}",
                        self.name,
                        self.stderr()
                    );
                }
            };
            // The pipes close at exit; collect what is left (bounded, in case a grandchild
            // holds a pipe open).
            let mut stdout = Vec::new();
            while let Ok(line) = self.stdout.recv_timeout(Duration::from_secs(5)) {
                stdout.push(line);
            }
            while self
                .stderr_lines
                .recv_timeout(Duration::from_secs(5))
                .is_ok()
            {}
            Finished {
                status,
                stdout,
                stderr: self.stderr(),
            }
        }
    }

    impl Drop for NodeProcess {
        fn drop(&mut self) {
            // Empty: the waiter thread has not reaped it, so the pid is still this process's
            // (a zombie at worst): kill it and let the waiter reap it. Otherwise it is gone.
            if let Err(mpsc::TryRecvError::Empty) = self.exited.try_recv() {
                let _ = kill(self.pid, Signal::SIGKILL);
            }
        }
    }
}
