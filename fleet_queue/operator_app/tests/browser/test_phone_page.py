"""The operator's phone page in a real browser (issue 14, "How it is tested").

Debian's chromium, driven by Playwright for Python (pinned in requirements-test.txt; Playwright's
own browser download does not work here, so `executable_path` points at /usr/bin/chromium),
emulates a Pixel 7 (touch, mobile viewport) against one `operator_app` node. A Cyclone DDS peer
of the test's own latches a `FleetStatus` (robot_0 active, robot_1 waiting), publishes robot_0's
wrist camera (84x84 rgb8, 20 Hz: red left half, blue right half) and records `/operator/*` with
`time.perf_counter()` as samples arrive.

Touches are CDP `Input.dispatchTouchEvent` (multi-touch: the HOLD thumb and a pad thumb), tilt is
CDP `DeviceOrientation.setDeviceOrientationOverride`, link loss is CDP network emulation offline.
Checks, in order: the self-signed certificate is refused by a strict browser and the page is a
secure context; a bad token gets 401, a wrong Origin 403, a second page 409 (and the page offers
"Take over"); the status bar shows robot_0 and 1 waiting; a camera pixel matches the published
image; nothing moves without the deadman; deadman + pads give >= 50 TwistStamped/s with the right
axes, signs and scale; a tilt gives the right angular rate; release gives one zero within 150 ms
and then silence; gripper and long-press done arrive; the laptop keys do the same as the pads; offline gives a zero within 150 ms and no
late twist reaches DDS after the link returns; a grant change while held gives a zero and nothing
until the deadman is pressed again; closing the tab gives a zero. A screenshot is saved
($OPERATOR_APP_SCREENSHOT, else the test's tmp dir).

Runs only inside the suite's private network namespace (scripts/netns-run); every wait is
bounded. About 25 s.
"""

import http.client
import os
import re
import selectors
import signal
import ssl
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[4]
sys.path.insert(0, str(REPO / "tests" / "python"))

# The isolation fixture (autouse: refuses to run outside a loopback-only namespace), the shared
# Cyclone set-up and types.
from test_cyclone_interop import (  # noqa: E402,F401 (isolated is an autouse fixture)
    CyclonePeer,
    Header,
    Time,
    isolated,
    node_env,
    ros_qos,
    wait_for_match,
)
from test_sim_cyclone import Float64MultiArray, JointState  # noqa: E402,F401
from test_cyclone_interop import TwistStamped  # noqa: E402

from cyclonedds import idl  # noqa: E402
from cyclonedds.idl import annotations, types  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

from playwright.sync_api import Error as PlaywrightError  # noqa: E402
from playwright.sync_api import sync_playwright  # noqa: E402

DOMAIN_ID = 57
TOKEN = "t0k3n"
STEP_S = 15.0  # the longest any single wait may take
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
# As the machine notes say: without the background-networking flags chromium keeps trying to
# reach Google's hosts from this closed network.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
MAX_V = 0.25  # max_linear_speed_m_per_s default
MAX_W = 1.0  # max_angular_speed_rad_per_s default
RED = (230, 40, 40)
BLUE = (40, 40, 230)


# sensor_msgs/msg/Image
@dataclass
@annotations.final
class Image(idl.IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: types.uint32
    width: types.uint32
    encoding: str
    is_bigendian: types.uint8
    step: types.uint32
    data: types.sequence[types.uint8]


# std_msgs/msg/Empty
@dataclass
@annotations.final
class Empty(idl.IdlStruct, typename="std_msgs::msg::dds_::Empty_"):
    structure_needs_at_least_one_member: types.uint8


# hitl_tamp_msgs/msg/RobotStatus, FleetStatus
@dataclass
@annotations.final
class RobotStatus(idl.IdlStruct, typename="hitl_tamp_msgs::msg::dds_::RobotStatus_"):
    robot: str
    phase: types.uint8
    needed_action: str
    waiting_s: types.float64
    demos_completed: types.uint32
    episodes_completed: types.uint32


@dataclass
@annotations.final
class FleetStatus(idl.IdlStruct, typename="hitl_tamp_msgs::msg::dds_::FleetStatus_"):
    header: Header
    active_robot: str
    queue: types.sequence[str]
    robots: types.sequence[RobotStatus]
    operator_busy_s: types.float64
    operator_idle_s: types.float64
    operator_busy_fraction: types.float64
    demos_completed: types.uint32
    dropped_robots: types.sequence[str]


HUMAN, WAITING = 4, 3


def fleet(active: str, waiting: str) -> FleetStatus:
    return FleetStatus(
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
        active_robot=active,
        queue=[waiting],
        robots=[
            RobotStatus(robot=active, phase=HUMAN, needed_action="attach", waiting_s=0.0,
                        demos_completed=0, episodes_completed=0),
            RobotStatus(robot=waiting, phase=WAITING, needed_action="attach", waiting_s=1.0,
                        demos_completed=0, episodes_completed=0),
        ],
        operator_busy_s=0.0, operator_idle_s=0.0, operator_busy_fraction=0.0,
        demos_completed=0, dropped_robots=[],
    )


def camera_image() -> Image:
    row = bytes(RED) * 42 + bytes(BLUE) * 42
    return Image(header=Header(stamp=Time(sec=0, nanosec=0), frame_id="wrist"), height=84,
                 width=84, encoding="rgb8", is_bigendian=0, step=84 * 3, data=list(row * 84))


def operator_app() -> Path:
    """The node binary: $OPERATOR_APP_BIN, else the Cargo target dir's debug build."""
    if "OPERATOR_APP_BIN" in os.environ:
        return Path(os.environ["OPERATOR_APP_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = target / "debug" / "operator_app"
    if not path.is_file():
        pytest.fail(f"{path} not found: build it first (cargo build -p operator_app) or set OPERATOR_APP_BIN")
    return path


def wait_until(pred, what: str, timeout_s: float = STEP_S, poll_s: float = 0.005):
    """Polls `pred` until it holds (bounded)."""
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(poll_s)
    pytest.fail(f"{what}: not within {timeout_s} s")


class Recorder:
    """Records /operator/* as samples arrive (a 1 ms take loop on its own thread)."""

    def __init__(self, peer: CyclonePeer):
        self.readers = {
            "twist": peer.reader("rt/operator/delta_twist_cmds", TwistStamped),
            "gripper": peer.reader("rt/operator/gripper", Float64MultiArray),
            "done": peer.reader("rt/operator/segment_done", Empty),
        }
        self.log = []  # (perf_counter, kind, message)
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stop.is_set():
            for kind, reader in self.readers.items():
                for m in reader.take(N=100):
                    with self.lock:
                        self.log.append((time.perf_counter(), kind, m))
            time.sleep(0.001)

    def since(self, t0: float, kind: str):
        with self.lock:
            return [(t, m) for (t, k, m) in self.log if k == kind and t >= t0]


def twist_values(m):
    lin, ang = m.twist.linear, m.twist.angular
    return (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)


def is_zero(m) -> bool:
    return all(v == 0.0 for v in twist_values(m))


@pytest.fixture(scope="module")
def peer():
    peer = CyclonePeer(DOMAIN_ID)
    status_topic = Topic(peer.participant, "rt/fleet/status", FleetStatus, qos=ros_qos(latched=True))
    status = DataWriter(peer.participant, status_topic, qos=ros_qos(latched=True))
    peer.entities += [status_topic, status]
    status.write(fleet("robot_0", "robot_1"))
    peer.status = status
    camera = peer.writer("rt/robot_0/camera/wrist/image_raw", Image)
    recorder = Recorder(peer)
    stop = threading.Event()

    def publish_camera():
        img = camera_image()
        while not stop.is_set():
            camera.write(img)
            stop.wait(0.05)

    cam = threading.Thread(target=publish_camera, daemon=True)
    cam.start()
    peer.recorder = recorder
    yield peer
    stop.set()
    recorder.stop.set()
    cam.join(2)
    recorder.thread.join(2)
    peer.close()


@pytest.fixture(scope="module")
def node(peer, tmp_path_factory):
    state = tmp_path_factory.mktemp("operator_app_state")
    proc = subprocess.Popen(
        [str(operator_app()), "--ros-args", "-p", "bind_address:=127.0.0.1", "-p", "port:=0",
         "-p", f"token:={TOKEN}", "-p", f"state_dir:={state}", "-p", "print_qr:=false"],
        env=node_env(DOMAIN_ID), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    url = None
    deadline = time.perf_counter() + STEP_S
    while url is None and time.perf_counter() < deadline:
        if sel.select(timeout=0.2):
            line = proc.stdout.readline()
            if not line:
                break
            m = re.search(r"open (https://\S+)", line)
            if m:
                url = m.group(1)
    sel.close()
    if url is None:
        proc.kill()
        pytest.fail(f"operator_app printed no URL; stderr:\n{proc.stderr.read()}")
    # Keep the pipes drained so the node never blocks on them.
    for stream in (proc.stdout, proc.stderr):
        threading.Thread(target=lambda s=stream: [None for _ in s], daemon=True).start()
    yield url
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("operator_app did not stop on SIGINT")


def host_port(url: str):
    m = re.match(r"https://([^:/]+):(\d+)/", url)
    return m.group(1), int(m.group(2))


def request(url: str, path: str, headers: dict | None = None) -> int:
    """One HTTPS request (certificate not checked: it is self-signed); the status code."""
    host, port = host_port(url)
    c = http.client.HTTPSConnection(host, port, timeout=5, context=ssl._create_unverified_context())
    try:
        c.request("GET", path, headers=headers or {})
        return c.getresponse().status
    finally:
        c.close()


def ws_headers(url: str, origin: str | None) -> dict:
    host, port = host_port(url)
    h = {"Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
         "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==", "Host": f"{host}:{port}"}
    if origin:
        h["Origin"] = origin
    return h


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        b.pixel = p.devices["Pixel 7"]
        yield b
        b.close()


class Phone:
    """A Pixel 7 page with a CDP session for touches, orientation and the network."""

    def __init__(self, browser, url: str):
        self.ctx = browser.new_context(**browser.pixel, ignore_https_errors=True)
        self.page = self.ctx.new_page()
        self.cdp = self.ctx.new_cdp_session(self.page)
        self.page.goto(url)
        self.touches = {}

    def center(self, sel: str, dx: float = 0.0, dy: float = 0.0):
        """A point of element `sel`: its center plus (dx, dy) times its half size."""
        b = self.page.locator(sel).bounding_box()
        return (b["x"] + b["width"] / 2 * (1 + dx), b["y"] + b["height"] / 2 * (1 + dy))

    # CDP's touch events name the points they change: touchStart presses the listed points that
    # are not down yet, touchMove moves the listed ones, touchEnd releases the listed ones (the
    # other fingers stay down).
    def _send(self, kind: str, finger: int, at):
        point = {"x": at[0], "y": at[1], "id": finger}
        self.cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": [point]})

    def down(self, finger: int, at):
        assert finger not in self.touches
        self.touches[finger] = at
        self._send("touchStart", finger, at)

    def move(self, finger: int, at):
        self.touches[finger] = at
        self._send("touchMove", finger, at)

    def up(self, finger: int):
        self._send("touchEnd", finger, self.touches.pop(finger))

    def tap(self, sel: str):
        self.down(9, self.center(sel))
        self.up(9)

    def close(self):
        self.ctx.close()


@pytest.fixture(scope="module")
def phone(browser, node):
    ph = Phone(browser, node)
    yield ph
    ph.close()


def test_strict_browser_refuses_the_self_signed_certificate(browser, node):
    ctx = browser.new_context(**browser.pixel)
    try:
        with pytest.raises(PlaywrightError, match="ERR_CERT_AUTHORITY_INVALID"):
            ctx.new_page().goto(node)
    finally:
        ctx.close()


def test_bad_token_and_wrong_origin_are_refused(node):
    host, port = host_port(node)
    assert request(node, "/?token=wrong") == 401
    assert request(node, "/") == 401
    assert request(node, f"/?token={TOKEN}") == 200
    assert request(node, f"/ws?token={TOKEN}", ws_headers(node, "https://evil.example")) == 403
    assert request(node, f"/ws?token={TOKEN}", ws_headers(node, None)) == 403
    assert request(node, "/video?token=wrong", ws_headers(node, f"https://{host}:{port}")) == 401


def test_status_bar_camera_and_secure_context(phone, peer):
    page = phone.page
    assert page.evaluate("window.isSecureContext")
    assert "token" not in page.url, "the token is taken out of the address bar"
    wait_until(lambda: page.text_content("#robot") == "robot_0", "robot_0 shown as active")
    assert "1 waiting" in page.text_content("#queue")
    assert page.text_content("#action") == "attach"
    wait_until(lambda: page.evaluate("window.framesDrawn || 0") >= 2, "camera frames drawn")
    px = page.evaluate("""([x, y]) => Array.from(document.getElementById('camera')
        .getContext('2d').getImageData(x, y, 1, 1).data.slice(0, 3))""", [20, 42])
    assert all(abs(a - b) <= 40 for a, b in zip(px, RED)), px
    px = page.evaluate("""([x, y]) => Array.from(document.getElementById('camera')
        .getContext('2d').getImageData(x, y, 1, 1).data.slice(0, 3))""", [63, 42])
    assert all(abs(a - b) <= 40 for a, b in zip(px, BLUE)), px
    wait_until(lambda: "ms" in page.text_content("#rtt"), "an RTT shown")


def test_a_second_page_is_refused_and_offered_take_over(browser, phone, node):
    host, port = host_port(node)
    origin = f"https://{host}:{port}"
    assert request(node, f"/ws?token={TOKEN}", ws_headers(node, origin)) == 409
    assert request(node, f"/lock?token={TOKEN}") == 409
    second = Phone(browser, node)
    try:
        wait_until(lambda: second.page.is_visible("#takeover"), "the second page offers take-over")
        assert "Another page" in second.page.text_content("#banner")
    finally:
        second.close()


def test_nothing_moves_without_the_deadman(phone, peer):
    rec = peer.recorder
    t0 = time.perf_counter()
    phone.down(1, phone.center("#padL"))
    phone.move(1, phone.center("#padL", dy=-2.0))
    time.sleep(0.4)  # the window in which nothing may arrive
    phone.up(1)
    assert rec.since(t0, "twist") == []


def test_deadman_pads_give_twists_and_release_one_zero(phone, peer):
    rec = peer.recorder
    phone.down(0, phone.center("#hold"))
    phone.down(1, phone.center("#padL"))
    t0 = time.perf_counter()
    phone.move(1, phone.center("#padL", dy=-2.0))  # past the top edge: full forward
    wait_until(lambda: any(twist_values(m)[0] == MAX_V for _, m in rec.since(t0, "twist")),
               "a full-speed +x twist")
    t1 = time.perf_counter()
    time.sleep(1.0)  # measure the rate over one second
    window = [m for t, m in rec.since(t1, "twist") if t < t1 + 1.0]
    print(f"twist rate while held: {len(window)}/s")
    assert len(window) >= 50, f"{len(window)} twists/s"
    assert all(twist_values(m) == (MAX_V, 0.0, 0.0, 0.0, 0.0, 0.0) for m in window), window[:3]
    assert all(m.header.frame_id == "panda_link0" for m in window)
    # Left pad right: the robot's right (-y).
    t2 = time.perf_counter()
    phone.move(1, phone.center("#padL", dx=2.0))
    wait_until(lambda: any(twist_values(m)[:2] == (0.0, -MAX_V) for _, m in rec.since(t2, "twist")),
               "a -y twist")
    phone.up(1)
    # Right pad: up = +z, right = yaw clockwise (-z).
    phone.down(1, phone.center("#padR"))
    t3 = time.perf_counter()
    phone.move(1, phone.center("#padR", dy=-2.0))
    wait_until(lambda: any(twist_values(m)[2] == MAX_V for _, m in rec.since(t3, "twist")), "a +z twist")
    t4 = time.perf_counter()
    phone.move(1, phone.center("#padR", dx=2.0))
    wait_until(lambda: any(twist_values(m)[5] == -MAX_W for _, m in rec.since(t4, "twist")), "a -yaw twist")
    # Release the deadman with the pad still deflected: one zero within 150 ms, then silence.
    t_up = time.perf_counter()
    phone.up(0)
    zero_t = wait_until(lambda: next((t for t, m in rec.since(t_up, "twist") if is_zero(m)), None),
                        "a zero twist after release", timeout_s=1.0)
    assert zero_t - t_up <= 0.150, f"zero {1000 * (zero_t - t_up):.0f} ms after release"
    time.sleep(0.3)  # the window in which nothing more may arrive
    after = [m for t, m in rec.since(t_up, "twist")]
    assert is_zero(after[-1]) and sum(1 for m in after if is_zero(m)) == 1, after
    phone.up(1)


def test_tilt_gives_angular_rates(phone, peer):
    rec = peer.recorder
    phone.cdp.send("DeviceOrientation.setDeviceOrientationOverride", {"alpha": 0, "beta": 40, "gamma": 0})
    phone.tap("#tilt")
    wait_until(lambda: phone.page.evaluate("operatorState.tilt && operatorState.ori !== null"), "tilt mode on")
    phone.down(0, phone.center("#hold"))
    t0 = time.perf_counter()
    # Top edge 15 degrees away from the operator (beta down): +pitch, half of full (30 degrees).
    phone.cdp.send("DeviceOrientation.setDeviceOrientationOverride", {"alpha": 0, "beta": 25, "gamma": 0})
    m = wait_until(lambda: next((m for _, m in rec.since(t0, "twist") if twist_values(m)[4] != 0.0), None),
                   "a pitch twist")
    assert abs(twist_values(m)[4] - 0.5 * MAX_W) < 1e-9, twist_values(m)
    t1 = time.perf_counter()
    # Right edge down 30 degrees: full +roll.
    phone.cdp.send("DeviceOrientation.setDeviceOrientationOverride", {"alpha": 0, "beta": 40, "gamma": 30})
    m = wait_until(lambda: next((m for _, m in rec.since(t1, "twist") if twist_values(m)[3] != 0.0), None),
                   "a roll twist")
    assert abs(twist_values(m)[3] - MAX_W) < 1e-9 and twist_values(m)[4] == 0.0, twist_values(m)
    t_up = time.perf_counter()
    phone.up(0)
    wait_until(lambda: any(is_zero(m) for _, m in rec.since(t_up, "twist")), "a zero after release", 1.0)
    phone.tap("#tilt")
    phone.cdp.send("DeviceOrientation.clearDeviceOrientationOverride")


def test_gripper_and_long_press_done(phone, peer):
    rec = peer.recorder
    t0 = time.perf_counter()
    phone.tap("#gripper")
    wait_until(lambda: any(list(m.data) == [1.0] for _, m in rec.since(t0, "gripper")), "gripper [+1]", 1.0)
    t1 = time.perf_counter()
    phone.tap("#gripper")
    wait_until(lambda: any(list(m.data) == [-1.0] for _, m in rec.since(t1, "gripper")), "gripper [-1]", 1.0)
    # A short tap on done does nothing; a 0.5 s press sends one Empty.
    t2 = time.perf_counter()
    phone.tap("#done")
    phone.down(9, phone.center("#done"))
    time.sleep(0.7)  # longer than the long press
    phone.up(9)
    wait_until(lambda: rec.since(t2, "done"), "segment_done", 1.0)
    time.sleep(0.2)  # the window in which a second one would show
    assert len(rec.since(t2, "done")) == 1


def test_laptop_keyboard(phone, peer):
    rec = peer.recorder
    kb = phone.page.keyboard
    t0 = time.perf_counter()
    kb.down("KeyW")  # a move key without the deadman (Space): nothing
    time.sleep(0.3)  # the window in which nothing may arrive
    assert rec.since(t0, "twist") == []
    kb.down("Space")
    wait_until(lambda: any(twist_values(m) == (MAX_V, 0.0, 0.0, 0.0, 0.0, 0.0) for _, m in rec.since(t0, "twist")),
               "W + Space: full speed +x")
    kb.up("KeyW")
    t1 = time.perf_counter()
    kb.down("KeyE")
    wait_until(lambda: any(twist_values(m)[5] == -MAX_W for _, m in rec.since(t1, "twist")), "E: yaw clockwise")
    t_up = time.perf_counter()
    kb.up("Space")
    zero_t = wait_until(lambda: next((t for t, m in rec.since(t_up, "twist") if is_zero(m)), None),
                        "a zero after Space is released", timeout_s=1.0)
    assert zero_t - t_up <= 0.150, f"zero {1000 * (zero_t - t_up):.0f} ms after release"
    kb.up("KeyE")


def test_link_loss_gives_a_zero_and_late_twists_are_dropped(phone, peer):
    rec = peer.recorder
    phone.down(0, phone.center("#hold"))
    phone.down(1, phone.center("#padL"))
    phone.move(1, phone.center("#padL", dy=-2.0))
    t0 = time.perf_counter()
    wait_until(lambda: len(rec.since(t0, "twist")) >= 5, "a twist stream")
    phone.cdp.send("Network.enable")
    t_off = time.perf_counter()
    phone.cdp.send("Network.emulateNetworkConditions",
                   {"offline": True, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1})
    zero_t = wait_until(lambda: next((t for t, m in rec.since(t_off, "twist") if is_zero(m)), None),
                        "a zero twist after the link dropped", timeout_s=1.0)
    assert zero_t - t_off <= 0.150, f"zero {1000 * (zero_t - t_off):.0f} ms after the link dropped"
    time.sleep(1.5)  # offline for 1.5 s, holding: the page queues about 75 twists
    phone.up(1)
    phone.up(0)  # released while offline: the stop is queued behind the twists
    t_on = time.perf_counter()
    phone.cdp.send("Network.emulateNetworkConditions",
                   {"offline": False, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1})
    wait_until(lambda: phone.page.evaluate("operatorState.ws && operatorState.ws.readyState === 1"), "link back")
    time.sleep(0.5)  # the window in which late twists would arrive
    late = [m for t, m in rec.since(zero_t + 1e-6, "twist") if not is_zero(m)]
    assert late == [], f"{len(late)} late twists reached DDS after {t_on - t_off:.1f} s offline"


def test_grant_change_needs_a_re_press(phone, peer):
    rec = peer.recorder
    page = phone.page
    phone.down(0, phone.center("#hold"))
    phone.down(1, phone.center("#padL"))
    phone.move(1, phone.center("#padL", dy=-2.0))
    t0 = time.perf_counter()
    wait_until(lambda: len(rec.since(t0, "twist")) >= 5, "a twist stream")
    t_grant = time.perf_counter()
    peer.status.write(fleet("robot_1", "robot_0"))
    wait_until(lambda: any(is_zero(m) for _, m in rec.since(t_grant, "twist")), "a zero at the grant change")
    wait_until(lambda: page.text_content("#robot") == "robot_1", "robot_1 shown")
    t1 = time.perf_counter()
    phone.move(1, phone.center("#padL", dx=-2.0))  # still holding both: nothing may move
    time.sleep(0.4)  # the window in which nothing may arrive
    assert [m for _, m in rec.since(t1, "twist") if not is_zero(m)] == []
    phone.up(0)
    t2 = time.perf_counter()
    phone.down(0, phone.center("#hold"))  # the re-press
    wait_until(lambda: any(twist_values(m)[1] == MAX_V for _, m in rec.since(t2, "twist")),
               "twists after the re-press (+y: pad left)")
    phone.up(1)
    phone.up(0)
    t3 = time.perf_counter()
    wait_until(lambda: any(is_zero(m) for _, m in rec.since(t3, "twist")), "a zero after release", 1.0)
    peer.status.write(fleet("robot_0", "robot_1"))
    wait_until(lambda: page.text_content("#robot") == "robot_0", "robot_0 shown again")


def test_screenshot_and_tab_close_stops(phone, peer, tmp_path_factory):
    rec = peer.recorder
    page = phone.page
    phone.down(0, phone.center("#hold"))
    phone.down(1, phone.center("#padL"))
    phone.move(1, phone.center("#padL", dx=0.5, dy=-0.6))
    t0 = time.perf_counter()
    wait_until(lambda: len(rec.since(t0, "twist")) >= 5, "a twist stream")
    shot = Path(os.environ.get("OPERATOR_APP_SCREENSHOT", tmp_path_factory.mktemp("shots") / "phone.png"))
    page.screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000
    print(f"screenshot: {shot}")
    t_close = time.perf_counter()
    page.close()
    zero_t = wait_until(lambda: next((t for t, m in rec.since(t_close, "twist") if is_zero(m)), None),
                        "a zero twist after the tab closed", timeout_s=1.0)
    assert zero_t - t_close <= 0.250, f"zero {1000 * (zero_t - t_close):.0f} ms after close"
