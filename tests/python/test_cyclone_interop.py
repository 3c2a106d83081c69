"""Interop with an independent DDS implementation: Eclipse Cyclone DDS (PyPI cyclonedds, which
carries its C library) acts as a ROS 2 peer of the Rust nodes.

What a ROS 2 system with rmw_cyclonedds relies on, and what this pins:
- the ROS 2 topic mapping: ROS topic `/a/b` is DDS topic `rt/a/b`, message `pkg/msg/Name` is
  DDS type `pkg::msg::dds_::Name_`;
- the data: XCDR1 (plain CDR, little endian), the types as ROS 2 declares them (declared here by
  hand from the .msg files with cyclonedds.idl, independently of the Rust generator);
- QoS: reliable on both sides, so nothing is lost once matched.

Cyclone → Rust: Cyclone publishes geometry_msgs/TwistStamped, `hitl_topic echo` prints exactly the
values. Rust → Cyclone: `hitl_topic pub` publishes hitl_tamp_msgs ObjectStateArray and TaskState,
Cyclone decodes them field by field.

Runs inside the suite's private network namespace (scripts/netns-run); it refuses to run
anywhere else. Every wait is bounded (subprocess timeouts, DDS wait timeouts).
"""


import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
STEP_S = 30

# Loopback only, multicast allowed on it; well-known ports (ParticipantIndex auto) and localhost
# as a unicast peer, so discovery with rustdds is immediate both ways even where loopback
# multicast does not work (rustdds also announces itself to the well-known localhost ports).
CYCLONE_CONFIG = """<CycloneDDS><Domain id="any">
  <General>
    <Interfaces><NetworkInterface name="lo" multicast="true"/></Interfaces>
    <AllowMulticast>true</AllowMulticast>
  </General>
  <Discovery>
    <ParticipantIndex>auto</ParticipantIndex>
    <Peers><Peer address="127.0.0.1"/></Peers>
  </Discovery>
</Domain></CycloneDDS>"""


def interfaces() -> list[str]:
    text = Path("/proc/thread-self/net/dev").read_text()
    return [line.split(":", 1)[0].strip() for line in text.splitlines()[2:] if ":" in line]


@pytest.fixture(autouse=True, scope="module")
def isolated():
    """Refuse to open DDS outside a loopback-only network namespace."""
    others = [i for i in interfaces() if i != "lo"]
    if others:
        pytest.fail(
            "these tests open DDS participants and must run in a private network namespace "
            f"with only loopback (seen: {', '.join(others)}): "
            "scripts/netns-run python3 -m pytest tests/python"
        )


def hitl_topic() -> Path:
    """The hitl_topic binary: $HITL_TOPIC_BIN, else the Cargo target dir's debug build."""
    if "HITL_TOPIC_BIN" in os.environ:
        return Path(os.environ["HITL_TOPIC_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = target / "debug" / "hitl_topic"
    if not path.is_file():
        pytest.fail(f"{path} not found: build it first (cargo build -p hitl_ros) or set HITL_TOPIC_BIN")
    return path


def node_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update({"ROS_DOMAIN_ID": str(domain_id), "HITL_REQUIRE_ISOLATION": "1"})
    return env


# Cyclone imports after the isolation check has been defined; types below mirror the .msg files.
from cyclonedds import idl  # noqa: E402
from cyclonedds.core import DDSStatus, Policy, Qos, WaitSet  # noqa: E402
from cyclonedds.domain import Domain, DomainParticipant  # noqa: E402
from cyclonedds.idl import annotations, types  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


@dataclass
@annotations.final
class Time(idl.IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: types.int32
    nanosec: types.uint32


@dataclass
@annotations.final
class Header(idl.IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
@annotations.final
class Vector3(idl.IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: types.float64
    y: types.float64
    z: types.float64


@dataclass
@annotations.final
class Twist(idl.IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
@annotations.final
class TwistStamped(idl.IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header
    twist: Twist


@dataclass
@annotations.final
class Point(idl.IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: types.float64
    y: types.float64
    z: types.float64


@dataclass
@annotations.final
class Quaternion(idl.IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: types.float64
    y: types.float64
    z: types.float64
    w: types.float64


@dataclass
@annotations.final
class Pose(idl.IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


# hitl_tamp_msgs/msg/ObjectState.msg
@dataclass
@annotations.final
class ObjectState(idl.IdlStruct, typename="hitl_tamp_msgs::msg::dds_::ObjectState_"):
    name: types.bounded_str[64]
    kind: types.bounded_str[64]
    pose: Pose
    status: types.uint8
    confidence: types.float32
    fitness: types.float32
    inlier_rmse_m: types.float32
    mean_rgb: types.array[types.float32, 3]


# hitl_tamp_msgs/msg/ObjectStateArray.msg
@dataclass
@annotations.final
class ObjectStateArray(idl.IdlStruct, typename="hitl_tamp_msgs::msg::dds_::ObjectStateArray_"):
    header: Header
    objects: types.sequence[ObjectState]


# hitl_tamp_msgs/msg/Literal.msg
@dataclass
@annotations.final
class Literal(idl.IdlStruct, typename="hitl_tamp_msgs::msg::dds_::Literal_"):
    predicate: types.bounded_str[64]
    args: types.sequence[types.bounded_str[64], 8]
    negated: bool


# hitl_tamp_msgs/msg/TaskState.msg
@dataclass
@annotations.final
class TaskState(idl.IdlStruct, typename="hitl_tamp_msgs::msg::dds_::TaskState_"):
    header: Header
    task: types.bounded_str[64]
    seed: types.uint32
    holding: types.sequence[Literal]
    success: bool
    step: types.uint64


def ros_qos(latched: bool = False) -> Qos:
    """XCDR1 and reliable, as the hitl_ros presets: volatile keep last 10 (`sensor`, `command`),
    or transient local keep last 1 (`latched`)."""
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.Durability.TransientLocal if latched else Policy.Durability.Volatile,
        Policy.History.KeepLast(1 if latched else 10),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


class CyclonePeer:
    """A Cyclone participant on `domain_id`, restricted to loopback."""

    def __init__(self, domain_id: int):
        self.domain = Domain(domain_id, CYCLONE_CONFIG)
        self.participant = DomainParticipant(domain_id)
        self.entities = []

    def writer(self, dds_topic: str, data_type):
        topic = Topic(self.participant, dds_topic, data_type, qos=ros_qos())
        writer = DataWriter(self.participant, topic, qos=ros_qos())
        self.entities += [topic, writer]
        return writer

    def reader(self, dds_topic: str, data_type, latched: bool = False):
        topic = Topic(self.participant, dds_topic, data_type, qos=ros_qos(latched))
        reader = DataReader(self.participant, topic, qos=ros_qos(latched))
        self.entities += [topic, reader]
        return reader

    def close(self):
        """Delete the entities now, so the Rust peer sees us leave."""
        for entity in reversed(self.entities + [self.participant]):
            entity.__del__()
        self.entities = []


def wait_for_match(writer: DataWriter, timeout_s: float):
    """Block until the writer has matched a reader (a DDS status, not a sleep)."""
    waitset = WaitSet(writer.get_participant())
    writer.set_status_mask(DDSStatus.PublicationMatched)
    waitset.attach(writer)
    try:
        if not writer.get_matched_subscriptions():
            assert waitset.wait(duration(seconds=timeout_s)) > 0, "no Rust subscription matched"
        assert writer.get_matched_subscriptions(), "no Rust subscription matched"
    finally:
        waitset.detach(writer)


def test_cyclone_publishes_twist_stamped_and_the_rust_node_receives_exact_values():
    domain_id = 31
    count = 3
    echo = subprocess.Popen(
        [str(hitl_topic()), "echo", "/interop/cmd", "geometry_msgs/msg/TwistStamped", "--count", str(count),
         "--ros-args", "-p", "qos_reliability:=reliable", "-p", f"timeout_s:={STEP_S}"],
        env=node_env(domain_id), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    peer = CyclonePeer(domain_id)
    try:
        writer = peer.writer("rt/interop/cmd", TwistStamped)
        wait_for_match(writer, STEP_S)
        sent = []
        for i in range(count):
            sample = TwistStamped(
                header=Header(stamp=Time(sec=1700000000 + i, nanosec=250_000_000 * i), frame_id="panda_link0"),
                twist=Twist(linear=Vector3(x=0.1 * (i + 1), y=-0.0625, z=1e-9),
                            angular=Vector3(x=0.0, y=3.141592653589793, z=-2.5 * i)),
            )
            writer.write(sample)
            sent.append(sample)
        assert writer.wait_for_acks(duration(seconds=STEP_S)), "the Rust reader did not acknowledge"
        out, err = echo.communicate(timeout=STEP_S)
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.communicate()
        peer.close()
    assert echo.returncode == 0, err
    received = [json.loads(line) for line in out.splitlines()]
    assert len(received) == count, (received, err)
    for got, want in zip(received, sent):
        assert got["header"]["frame_id"] == want.header.frame_id
        assert got["header"]["stamp"] == {"sec": want.header.stamp.sec, "nanosec": want.header.stamp.nanosec}
        for part in ("linear", "angular"):
            for axis in "xyz":
                # Exact: the doubles travel bit for bit (serde_json prints round-trip decimals).
                assert got["twist"][part][axis] == getattr(getattr(want.twist, part), axis), (part, axis)


def publish_from_rust(domain_id: int, ros_topic: str, ros_type: str, message: dict, ros_args: tuple,
                      extra: tuple = ()) -> subprocess.Popen:
    return subprocess.Popen(
        [str(hitl_topic()), "pub", ros_topic, ros_type, json.dumps(message), *extra,
         "--ros-args", "-p", "qos_reliability:=reliable", "-p", "wait_subscribers:=1",
         "-p", f"timeout_s:={STEP_S}", *ros_args],
        env=node_env(domain_id), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def receive_from_rust(domain_id: int, dds_topic: str, data_type, latched: bool, publisher_args: tuple):
    """Start a Cyclone reader, then the Rust publisher; return the first sample and the
    publisher's exit status and stderr.

    A volatile reader only gets samples written after it has matched the writer *on its side*
    (Cyclone skips what a writer wrote before; the Rust writer only knows its own side of the
    match), so a volatile stream is published repeatedly and the publisher stopped once a sample
    is in; a latched topic is published once and reaches the late-matching reader from the
    writer's transient-local history, after which the publisher leaves by itself.
    """
    peer = CyclonePeer(domain_id)
    reader = peer.reader(dds_topic, data_type, latched)
    publisher = publish_from_rust(domain_id, *publisher_args)
    try:
        sample = reader.take_one(timeout=duration(seconds=STEP_S))
        if not latched:
            publisher.terminate()
        # Leave: a latched publisher's linger ends when its last subscription is gone.
        peer.close()
        _, err = publisher.communicate(timeout=STEP_S)
    finally:
        if publisher.poll() is None:
            publisher.kill()
            publisher.communicate()
        peer.close()
    return sample, publisher.returncode, err


def test_rust_publishes_object_state_array_and_cyclone_decodes_every_field():
    message = {
        "header": {"stamp": {"sec": 12, "nanosec": 345}, "frame_id": "panda_link0"},
        "objects": [
            {"name": "nut", "kind": "square_nut",
             "pose": {"position": {"x": -0.1125, "y": 0.16, "z": 0.83},
                      "orientation": {"x": 0.0, "y": 0.0, "z": 0.3826834323650898, "w": 0.9238795325112867}},
             "status": 0, "confidence": 0.75, "fitness": 0.5, "inlier_rmse_m": 0.001953125,
             "mean_rgb": [0.25, 0.5, 1.0]},
            {"name": "cluster_3", "kind": "", "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
             "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
             "status": 3, "confidence": 0.0, "fitness": 0.0, "inlier_rmse_m": 0.0, "mean_rgb": [0.0, 0.125, 0.0]},
        ],
    }
    # A stream (volatile, the `sensor` preset): published at 50 Hz until Cyclone has one.
    got, code, err = receive_from_rust(
        41, "rt/robot_0/objects/estimated", ObjectStateArray, False,
        ("/robot_0/objects/estimated", "hitl_tamp_msgs/msg/ObjectStateArray", message, (),
         ("--count", "1000", "--rate-hz", "50")))
    assert code == 130, f"the publisher ends on SIGTERM (exit 130), got {code}: {err}"
    assert got.header.stamp.sec == 12 and got.header.stamp.nanosec == 345
    assert got.header.frame_id == "panda_link0"
    assert len(got.objects) == 2
    for obj, want in zip(got.objects, message["objects"]):
        assert obj.name == want["name"] and obj.kind == want["kind"]
        for axis in "xyz":
            assert getattr(obj.pose.position, axis) == want["pose"]["position"][axis]
        for axis in "xyzw":
            assert getattr(obj.pose.orientation, axis) == want["pose"]["orientation"][axis]
        assert obj.status == want["status"]
        # float32 fields: the chosen values are exact in binary32.
        assert obj.confidence == want["confidence"]
        assert obj.fitness == want["fitness"]
        assert obj.inlier_rmse_m == want["inlier_rmse_m"]
        assert list(obj.mean_rgb) == want["mean_rgb"]


def test_rust_publishes_task_state_and_cyclone_decodes_every_field():
    message = {
        "header": {"stamp": {"sec": 7, "nanosec": 999_999_999}, "frame_id": "world"},
        "task": "square", "seed": 4_000_000_000,
        "holding": [
            {"predicate": "Attached", "args": ["nut", "peg"], "negated": False},
            {"predicate": "Grasped", "args": ["nut"], "negated": True},
            {"predicate": "HandEmpty", "args": [], "negated": False},
        ],
        "success": True, "step": 2**40 + 3,
    }
    # Latched (the `latched` preset: transient local, keep last 1), published once, on a relative
    # name under the node's namespace: /robot_0/task_state, DDS topic rt/robot_0/task_state.
    got, code, err = receive_from_rust(
        42, "rt/robot_0/task_state", TaskState, True,
        ("task_state", "hitl_tamp_msgs/msg/TaskState", message,
         ("-r", "__ns:=/robot_0", "-p", "qos_durability:=transient_local", "-p", "qos_depth:=1",
          "-p", f"linger_s:={STEP_S}"),
         ("--count", "1")))
    assert code == 0, err
    assert got.header.stamp.sec == 7 and got.header.stamp.nanosec == 999_999_999
    assert got.header.frame_id == "world"
    assert got.task == "square" and got.seed == 4_000_000_000
    assert [(lit.predicate, list(lit.args), lit.negated) for lit in got.holding] == [
        ("Attached", ["nut", "peg"], False), ("Grasped", ["nut"], True), ("HandEmpty", [], False)]
    assert got.success is True
    assert got.step == 2**40 + 3
