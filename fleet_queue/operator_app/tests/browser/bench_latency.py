#!/usr/bin/env python3
"""Latency of the phone page's commands (issue 14, "Latency benchmark"; not a timed test).

    scripts/netns-run python3 fleet_queue/operator_app/tests/browser/bench_latency.py [--path dds|osc]
        [--count N] [--rate-hz R]

A Pixel 7 page in Debian's chromium (as the browser test) sends N `move` messages at R Hz over
its WebSocket, each timestamped with the page's clock just before `ws.send`; each one's pad value
encodes its number (and alternates in sign, so the arm only trembles). A Cyclone DDS reader takes
the resulting TwistStamped and stamps its arrival; page and reader clocks are related by a
min-RTT calibration through `page.evaluate` (same machine).

- `--path dds` (default): `operator_app` alone, with this script latching a `FleetStatus` that
  grants robot_0: page send → `/operator/delta_twist_cmds` at the reader.
- `--path osc`: the harness (`--operator app --mode conventional --robots 1`: planner, sim,
  gate, queue, operator_app) inside this namespace; once the gate has the operator, the same
  stream, measured at `/operator/delta_twist_cmds` and at the gate's output
  `/robot_0/osc_controller/delta_twist_cmds` (page → queue → gate → OSC command).

The last stdout line is JSON: per measured topic, count sent, received, p50/p99/max in ms.
Needs the debug builds (`cargo build -p operator_app`, and for osc `-p tests -p tamp_planner
-p sim_robot -p teleop_gate -p fleet_queue`).
"""

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import test_phone_page as t  # noqa: E402 (types, the peer set-up and the node binary)
from test_cyclone_interop import interfaces  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from playwright.sync_api import sync_playwright  # noqa: E402

TOKEN = "b3nchm4rk"
PORT = 18444
CODES = 500  # distinct pad values; the stream wraps around every CODES messages


def code_of(x: float) -> int | None:
    """The message number (mod CODES) a twist's linear.x encodes, or None."""
    v = abs(x) / t.MAX_V
    k = round((v - 0.2) / 0.001)
    return k if 0 <= k < CODES and abs(v - (0.2 + k * 0.001)) < 1e-6 else None


class Arrivals:
    """time.time() at arrival of each TwistStamped on the given DDS topics."""

    def __init__(self, peer, topics):
        self.readers = {name: peer.reader(name, t.TwistStamped) for name in topics}
        self.log = {name: [] for name in topics}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stop.is_set():
            for name, r in self.readers.items():
                for m in r.take(N=100):
                    self.log[name].append((time.time(), m.twist.linear.x))
            time.sleep(0.0005)


def calibrate(page) -> float:
    """Offset (s) with time.time() ≈ page_ms / 1000 + offset, from the fastest of 30 probes."""
    best = None
    for _ in range(30):
        t0 = time.time()
        p = page.evaluate("performance.timeOrigin + performance.now()")
        t1 = time.time()
        if best is None or t1 - t0 < best[0]:
            best = (t1 - t0, (t0 + t1) / 2 - p / 1000)
    return best[1]


STREAM_JS = """([n, rateHz, codes]) => new Promise((resolve) => {
  const S = window.operatorState, sent = new Float64Array(n);
  const clock = () => performance.timeOrigin + performance.now();
  let k = 0;
  const timer = setInterval(() => {
    if (k >= n) {
      clearInterval(timer);
      S.ws.send(JSON.stringify({t: "stop", press: 1000000}));
      resolve(Array.from(sent));
      return;
    }
    const v = (0.2 + (k % codes) * 0.001) * (k % 2 ? -1 : 1);
    const ms = clock();
    S.ws.send(JSON.stringify({t: "move", seq: k, ms, press: 1000000, left: [0, v], right: [0, 0], tilt: null, fine: false}));
    sent[k] = ms; k += 1;
  }, 1000 / rateHz);
})"""


def latencies(sent_ms, offset, arrivals):
    """Per received message: arrival − send (ms), matching each arrival to the newest message of
    its code sent before it."""
    out = []
    by_code = {}
    for k, ms in enumerate(sent_ms):
        by_code.setdefault(k % CODES, []).append(ms / 1000 + offset)
    for at, x in arrivals:
        c = code_of(x)
        if c is None:
            continue
        cands = [s for s in by_code.get(c, []) if s <= at + 0.001]
        if cands:
            out.append((at - cands[-1]) * 1000)
    return out


def summary(sent, lat):
    if not lat:
        return {"sent": sent, "received": 0}
    q = statistics.quantiles(lat, n=100)
    return {"sent": sent, "received": len(lat), "p50_ms": round(statistics.median(lat), 2),
            "p99_ms": round(q[98], 2), "max_ms": round(max(lat), 2)}


def open_phone(browser_type, pixel, url):
    b = browser_type.launch(executable_path=t.CHROMIUM, args=t.CHROMIUM_ARGS)
    ctx = b.new_context(**pixel, ignore_https_errors=True)
    page = ctx.new_page()
    page.goto(url)
    return b, page


def wait(pred, what, timeout_s):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if pred():
            return
        time.sleep(0.05)
    sys.exit(f"bench: {what}: not within {timeout_s} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--path", choices=["dds", "osc"], default="dds")
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--rate-hz", type=float, default=90.0)
    ap.add_argument("--robots", type=int, default=1, help="fleet size of --path osc")
    ap.add_argument("--screenshot", help="save the page (camera shown) to this PNG first")
    a = ap.parse_args()
    if [i for i in interfaces() if i != "lo"]:
        sys.exit("bench: run it under scripts/netns-run (it opens DDS)")
    domain = 58
    env = t.node_env(domain)
    peer = t.CyclonePeer(domain)
    procs = []
    if a.path == "dds":
        topic = Topic(peer.participant, "rt/fleet/status", t.FleetStatus, qos=t.ros_qos(latched=True))
        w = DataWriter(peer.participant, topic, qos=t.ros_qos(latched=True))
        peer.entities += [topic, w]
        w.write(t.fleet("robot_0", "robot_1"))
        procs.append(subprocess.Popen(
            [str(t.operator_app()), "--ros-args", "-p", "bind_address:=127.0.0.1", "-p", f"port:={PORT}",
             "-p", f"token:={TOKEN}", "-p", "state_dir:=none", "-p", "print_qr:=false", "-p", "camera:=none"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        topics = ["rt/operator/delta_twist_cmds"]
        active_timeout = 20
    else:
        harness = t.operator_app().parent / "harness"
        out = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_osc_{os.getpid()}"
        procs.append(subprocess.Popen(
            [str(harness), "--bin-dir", str(harness.parent), "--operator", "app", "--mode", "conventional",
             "--robots", str(a.robots), "--episodes", "1", "--time-limit-s", "600", "--out", str(out),
             "--node-arg", "operator_app:-p", "--node-arg", f"operator_app:port:={PORT}",
             "--node-arg", "operator_app:-p", "--node-arg", f"operator_app:token:={TOKEN}",
             "--node-arg", "operator_app:-p", "--node-arg", "operator_app:print_qr:=false",
             "--node-arg", "operator_app:-p", "--node-arg", "operator_app:state_dir:=none"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        topics = ["rt/operator/delta_twist_cmds", "rt/robot_0/osc_controller/delta_twist_cmds"]
        active_timeout = 300
    arrivals = Arrivals(peer, topics)
    url = f"https://127.0.0.1:{PORT}/?token={TOKEN}"
    try:
        with sync_playwright() as p:
            deadline = time.time() + 60
            while True:  # the node may still be starting
                try:
                    b, page = open_phone(p.chromium, p.devices["Pixel 7"], url)
                    break
                except Exception:  # noqa: BLE001 (connection refused while it starts)
                    if time.time() > deadline:
                        raise
                    time.sleep(0.5)
            wait(lambda: page.text_content("#robot") == "robot_0", "robot_0 granted", active_timeout)
            wait(lambda: page.evaluate("operatorState.ws && operatorState.ws.readyState === 1")
                 and "ms" in page.text_content("#rtt"), "link and clock", 10)
            if a.screenshot:
                wait(lambda: page.evaluate("window.framesDrawn || 0") >= 3 or a.path == "dds", "camera frames", 30)
                page.screenshot(path=a.screenshot)
            offset = calibrate(page)
            sent = page.evaluate(STREAM_JS, [a.count, a.rate_hz, CODES])
            time.sleep(0.5)  # let the last ones arrive
            b.close()
    finally:
        arrivals.stop.set()
        arrivals.thread.join(2)
        for pr in procs:
            if a.path == "osc":
                os.killpg(pr.pid, signal.SIGINT)
            else:
                pr.send_signal(signal.SIGINT)
        for pr in procs:
            try:
                pr.wait(30)
            except subprocess.TimeoutExpired:
                pr.kill()
        peer.close()
    result = {"path": a.path, "rate_hz": a.rate_hz}
    for name in topics:
        result[name.removeprefix("rt/")] = summary(len(sent), latencies(sent, offset, arrivals.log[name]))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
