"""A scripted browser finishes a Square HITL episode through the phone page (issue 14, "What must
show"): `harness --operator app --robots 1` with a Pixel 7 page in Debian chromium as the only
operator.

The page needs hands and a brain. The brain is the project's scripted operator, run beside the
harness with its outputs remapped to `/shadow/*`, so nothing it publishes reaches the fleet queue;
it watches the same `/fleet/status` and robot and decides, every control step, the twist, the
gripper level and "done" a person would give. The hands are this test: it turns each shadow twist
into touches on the page (left pad x/y → linear x/y, right pad → z and yaw, as the page maps
them) and a DeviceOrientation tilt (roll/pitch rates), holds HOLD (pressing it again when the page
asks after a grant change), taps the gripper toggle when the level flips and long-presses Done.
Everything the robot does thus goes page → WebSocket → operator_app → fleet_queue → gate.

Asserts: the harness ends with one successful episode. Bounded: 300 s; about 60-90 s here.
"""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import test_phone_page as t  # noqa: E402 (binaries, types, Cyclone set-up, Phone)
from test_phone_page import isolated  # noqa: E402,F401 (autouse: only in the private namespace)
from playwright.sync_api import sync_playwright  # noqa: E402

DOMAIN_ID = 59
PORT = 18445
TOKEN = "ep1s0de"
LIMIT_S = 300.0
BETA0 = 40.0  # the phone's pitch when HOLD goes down (tilt is relative to it)


def binary(name: str) -> Path:
    p = t.operator_app().parent / name
    if not p.is_file():
        pytest.fail(f"{p} not found: build it first (cargo build --workspace)")
    return p


class Shadow:
    """The newest shadow twist / gripper and the count of shadow dones."""

    def __init__(self, peer):
        self.twist = peer.reader("rt/shadow/delta_twist_cmds", t.TwistStamped)
        self.gripper = peer.reader("rt/shadow/gripper", t.Float64MultiArray)
        self.done = peer.reader("rt/shadow/segment_done", t.Empty)
        self.last_twist = None
        self.twist_at = 0.0
        self.new = False
        self.grip = None
        self.dones = 0

    def poll(self):
        ms = self.twist.take(N=100)
        if ms:
            self.last_twist = t.twist_values(ms[-1])
            self.twist_at = time.perf_counter()
            self.new = True
        gs = self.gripper.take(N=100)
        if gs and gs[-1].data:
            self.grip = gs[-1].data[0]
        self.dones += len(self.done.take(N=100))


def test_a_scripted_browser_finishes_a_square_episode(tmp_path):
    env = t.node_env(DOMAIN_ID)
    harness = subprocess.Popen(
        [str(binary("harness")), "--bin-dir", str(binary("harness").parent), "--task", "square",
         "--robots", "1", "--episodes", "1", "--mode", "hitl", "--operator", "app",
         "--time-limit-s", "240", "--out", str(tmp_path / "run"),
         *[x for kv in [f"port:={PORT}", f"token:={TOKEN}", "print_qr:=false", "state_dir:=none",
                        "pad_dead_zone:=0.0"]
           for x in ("--node-arg", "operator_app:-p", "--node-arg", f"operator_app:{kv}")]],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    shadow_proc = subprocess.Popen(
        [str(binary("scripted_operator")), "--ros-args", "-r", "__node:=shadow_operator",
         "-r", "/operator/delta_twist_cmds:=/shadow/delta_twist_cmds",
         "-r", "/operator/gripper:=/shadow/gripper", "-r", "/operator/segment_done:=/shadow/segment_done",
         "-p", "seed:=0"],
        env=env, stdout=subprocess.DEVNULL, stderr=open(tmp_path / "shadow_operator.log", "w"))
    out_lines = []
    reader = threading.Thread(target=lambda: out_lines.extend(harness.stdout), daemon=True)
    reader.start()
    peer = t.CyclonePeer(DOMAIN_ID)
    shadow = Shadow(peer)
    deadline = time.perf_counter() + LIMIT_S
    peak = None
    stats = None
    url = f"https://127.0.0.1:{PORT}/?token={TOKEN}"
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=t.CHROMIUM, args=t.CHROMIUM_ARGS)
            browser.pixel = p.devices["Pixel 7"]
            while True:  # operator_app starts with the harness's other nodes
                try:
                    phone = t.Phone(browser, url)
                    break
                except Exception:  # noqa: BLE001 (connection refused while it starts)
                    assert harness.poll() is None, "the harness exited during startup"
                    assert time.perf_counter() < deadline, "the page never came up"
                    time.sleep(0.5)
            page = phone.page
            phone.cdp.send("DeviceOrientation.setDeviceOrientationOverride",
                           {"alpha": 0, "beta": BETA0, "gamma": 0})
            phone.tap("#tilt")
            t.wait_until(lambda: page.evaluate("operatorState.tilt && operatorState.ori !== null"),
                         "tilt mode on", 10)
            cl, cr = phone.center("#padL"), phone.center("#padR")
            rl = page.locator("#padL").bounding_box()["width"] / 2
            rr = page.locator("#padR").bounding_box()["width"] / 2
            phone.down(1, cl)
            phone.down(2, cr)
            dones_done = 0
            grip_page = None
            peak = [0.0] * 6
            stats = {"presses": 0, "gripper_taps": 0, "dones": 0, "twists_relayed": 0}
            done_release_at = None
            last_check = 0.0
            held = False
            while harness.poll() is None:
                assert time.perf_counter() < deadline, "the episode did not end in time"
                shadow.poll()
                now = time.perf_counter()
                fresh = shadow.last_twist is not None and now - shadow.twist_at < 0.3
                if now - last_check > 0.1:
                    # The page's own state: HOLD (forced up at a grant change) and the gripper
                    # toggle (set to the robot's gripper at each grant).
                    held, grip_page = page.evaluate("[operatorState.held, operatorState.grip]")
                    last_check = now
                if fresh and not held:
                    # HOLD down (again after a grant change), at the reference tilt.
                    phone.cdp.send("DeviceOrientation.setDeviceOrientationOverride",
                                   {"alpha": 0, "beta": BETA0, "gamma": 0})
                    t.wait_until(lambda: page.evaluate(
                        f"operatorState.ori.beta === {BETA0} && operatorState.ori.gamma === 0"),
                        "the reference tilt reached the page", 5)
                    if 0 in phone.touches:
                        phone.up(0)
                    phone.down(0, phone.center("#hold"))
                    stats["presses"] += 1
                    held = True
                if done_release_at is not None and now >= done_release_at:
                    phone.up(8)  # the end of the long press on Done
                    done_release_at = None
                if not (fresh and shadow.new):
                    time.sleep(0.003)
                    continue
                shadow.new = False
                stats["twists_relayed"] += 1
                lx, ly, lz, ax, ay, az = shadow.last_twist
                peak = [max(a, abs(b)) for a, b in zip(peak, shadow.last_twist)]
                phone.move(1, (cl[0] - ly / t.MAX_V * rl, cl[1] - lx / t.MAX_V * rl))
                phone.move(2, (cr[0] - az / t.MAX_W * rr, cr[1] - lz / t.MAX_V * rr))
                phone.cdp.send("DeviceOrientation.setDeviceOrientationOverride",
                               {"alpha": 0, "beta": BETA0 - ay / t.MAX_W * 30.0, "gamma": ax / t.MAX_W * 30.0})
                if shadow.grip is not None and grip_page is not None and (shadow.grip > 0) != (grip_page > 0):
                    phone.down(9, phone.center("#gripper"))
                    phone.up(9)
                    grip_page = -grip_page
                    stats["gripper_taps"] += 1
                if shadow.dones > dones_done and done_release_at is None:
                    dones_done = shadow.dones
                    phone.down(8, phone.center("#done"))
                    done_release_at = now + 0.6  # a long press, released by the loop
                    stats["dones"] += 1
            browser.close()
    finally:
        for proc in (shadow_proc,):
            proc.send_signal(signal.SIGINT)
        if harness.poll() is None:
            os.killpg(harness.pid, signal.SIGINT)
        for proc in (harness, shadow_proc):
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
        reader.join(5)
        peer.close()
    summary = next((json.loads(line) for line in reversed(out_lines) if re.match(r"\s*\{", line)), None)
    assert summary is not None, f"no JSON line from the harness:\n{''.join(out_lines[-20:])}"
    assert summary["successes"] == 1, (summary, stats, f"peak shadow twist {peak}",
                                       f"logs: {tmp_path}")
