//! The DDS watchdog: a node whose DDS participant has died exits instead of living on deaf.
//!
//! rustdds runs each participant on two threads, its event loop (`RustDDS Participant <id>
//! event loop`) and its discovery (`RustDDS discovery thread`). When either ends (a fatal poll
//! error, a panic), the process keeps running but never again receives or sends anything, and
//! a supervisor that restarts dead processes (the harness's `--respawn`, systemd, `ros2 launch`'s
//! `respawn`) never notices. So every process that creates a node runs one watchdog thread that
//! compares, every [`PERIOD`], the number of such threads (Linux: the names in
//! `/proc/self/task/*/comm`, truncated by the kernel to 15 bytes) with the number of live nodes;
//! fewer threads than nodes means a participant died, and the process exits with
//! [`EXIT_DDS_DIED`] after saying so. Issue 18; `vendor/rustdds/PATCH.md` removes the commonest
//! cause (EINTR after a signal or SIGSTOP/SIGCONT).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;
use std::time::Duration;

/// The exit status of a process whose DDS participant died (`EX_TEMPFAIL` of sysexits.h:
/// temporary, restart it).
pub const EXIT_DDS_DIED: i32 = 75;

/// How often the watchdog looks.
pub const PERIOD: Duration = Duration::from_millis(250);

/// The kernel's 15-byte prefixes of rustdds' thread names.
const EVENT_LOOP_PREFIX: &str = "RustDDS Partici";
const DISCOVERY_PREFIX: &str = "RustDDS discove";

static LIVE_NODES: AtomicUsize = AtomicUsize::new(0);
static STARTED: OnceLock<()> = OnceLock::new();

/// rustdds' threads among `names` (thread names as `/proc/<pid>/task/*/comm` gives them):
/// (event loops, discovery threads).
pub fn count_dds_threads<'a>(names: impl IntoIterator<Item = &'a str>) -> (usize, usize) {
    names.into_iter().fold((0, 0), |(e, d), n| {
        let n = n.trim_end();
        (
            e + usize::from(n.starts_with(EVENT_LOOP_PREFIX)),
            d + usize::from(n.starts_with(DISCOVERY_PREFIX)),
        )
    })
}

/// The names of this process's threads, or `None` where `/proc/self/task` cannot be read
/// (not Linux).
pub fn thread_names() -> Option<Vec<String>> {
    let dir = std::fs::read_dir("/proc/self/task").ok()?;
    Some(
        dir.flatten()
            .filter_map(|t| std::fs::read_to_string(t.path().join("comm")).ok())
            .collect(),
    )
}

/// What is wrong when `counts` (from [`count_dds_threads`]) are fewer than `live` nodes.
pub fn missing(counts: (usize, usize), live: usize) -> Option<String> {
    let (event_loops, discovery) = counts;
    (event_loops < live || discovery < live).then(|| {
        format!(
            "{live} node(s) but {event_loops} DDS event loop thread(s) and {discovery} discovery \
             thread(s): a DDS participant died"
        )
    })
}

/// A live node, as the watchdog counts them. Created after the node's participant (its
/// threads exist), dropped before it (its threads may end).
#[derive(Debug)]
pub(crate) struct Watched {
    _private: (),
}

impl Watched {
    /// Counts one more live node and starts the watchdog thread on the first.
    pub(crate) fn new(node: &str) -> Watched {
        LIVE_NODES.fetch_add(1, Ordering::SeqCst);
        STARTED.get_or_init(|| {
            let first = node.to_owned();
            let started = std::thread::Builder::new()
                .name("dds watchdog".into())
                .spawn(move || run(&first));
            if let Err(e) = started {
                log::warn!("the DDS watchdog did not start ({e}); a dead participant will not end this process");
            }
        });
        Watched { _private: () }
    }
}

impl Drop for Watched {
    fn drop(&mut self) {
        LIVE_NODES.fetch_sub(1, Ordering::SeqCst);
    }
}

fn run(node: &str) {
    loop {
        std::thread::sleep(PERIOD);
        let Some(names) = thread_names() else {
            log::warn!("the DDS watchdog cannot list this process's threads; it is off");
            return;
        };
        // Read the nodes before the threads: a node created in between has its threads already.
        let live = LIVE_NODES.load(Ordering::SeqCst);
        let counts = count_dds_threads(names.iter().map(String::as_str));
        // A node dropped in between counted as live with its threads gone: look again.
        if let Some(what) = missing(counts, live) {
            std::thread::sleep(PERIOD);
            let live = LIVE_NODES.load(Ordering::SeqCst);
            let names = thread_names().unwrap_or_default();
            if missing(count_dds_threads(names.iter().map(String::as_str)), live).is_some() {
                log::error!("{node}: {what}; exiting with status {EXIT_DDS_DIED} so that supervision restarts the node");
                eprintln!("[ERROR] {node}: {what}; exiting with status {EXIT_DDS_DIED} so that supervision restarts the node");
                std::process::exit(EXIT_DDS_DIED);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_rustdds_threads_by_their_truncated_names() {
        let names = [
            "RustDDS Partici\n",
            "RustDDS discove\n",
            "spin gate\n",
            "RustDDS Partici\n",
            "main\n",
        ];
        assert_eq!(count_dds_threads(names), (2, 1));
        assert_eq!(missing((2, 2), 2), None);
        assert_eq!(missing((3, 3), 2), None);
        let m = missing((2, 1), 2).unwrap();
        assert!(m.contains("1 discovery thread"), "{m}");
        assert!(missing((0, 1), 1).is_some());
    }

    /// `/proc/self/task` shows a thread by the name rustdds gives its event loop, and no
    /// longer once it has ended.
    #[test]
    fn sees_a_thread_named_as_rustdds_names_its_event_loop_come_and_go() {
        let before = count_dds_threads(thread_names().unwrap().iter().map(String::as_str)).0;
        let (stop_tx, stop_rx) = std::sync::mpsc::channel::<()>();
        let (up_tx, up_rx) = std::sync::mpsc::channel::<()>();
        let t = std::thread::Builder::new()
            .name("RustDDS Participant 7 event loop".into())
            .spawn(move || {
                up_tx.send(()).unwrap();
                let _ = stop_rx.recv();
            })
            .unwrap();
        up_rx.recv().unwrap();
        let during = count_dds_threads(thread_names().unwrap().iter().map(String::as_str)).0;
        assert_eq!(during, before + 1);
        stop_tx.send(()).unwrap();
        t.join().unwrap();
        let after = count_dds_threads(thread_names().unwrap().iter().map(String::as_str)).0;
        assert_eq!(after, before);
    }
}
