"""The `sim_robot` node driven over its ROS interface from an Eclipse Cyclone DDS peer (issue 3,
"What must show"): what a ROS 2 client on another DDS implementation would do with the robot.

One sim process (`/robot_0`, Square, real time, cameras off) and one Cyclone participant:
1. a `joint_position_controller/commands` Float64MultiArray moves joint 1, and `joint_states`
   reports the commanded position (the other joints stay);
2. `controller_manager/switch_controller` (request on `rq/...Request`, reply on `rr/...Reply`)
   activates `osc_controller`; a TwistStamped stream along +x on
   `osc_controller/delta_twist_cmds` moves `ee_pose` along +x by about speed × duration;
3. when the stream stops, the twist goes stale and the arm halts: `ee_pose` stops changing.

Service mapping: the node's servers use ros2-client's "Enhanced" RPC-over-DDS mapping (the request
id travels as the sample identity, no header in the payload; what rmw_fastrtps does). A plain
Cyclone writer's request (payload only) is answered on the reply topic with the payload only.
rmw_cyclonedds' own clients prepend a 16-byte request header in the payload, which this mapping
does not read; that mismatch is not tested here (see sim_robot/README.md).

The IDL types and the Cyclone set-up (loopback only, XCDR1, reliable) come from
test_cyclone_interop.py. Runs only inside the suite's private network namespace
(scripts/netns-run); every wait is bounded, and the whole test takes a few seconds.
"""

import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

# The isolation fixture (autouse: refuses to run outside a loopback-only namespace) and the
# shared Cyclone set-up and types.
from test_cyclone_interop import (  # noqa: F401 (isolated is used as an autouse fixture)
    REPO,
    CyclonePeer,
    Header,
    Pose,
    Time,
    Twist,
    TwistStamped,
    Vector3,
    isolated,
    node_env,
    ros_qos,
    wait_for_match,
)

from cyclonedds import idl  # noqa: E402
from cyclonedds.core import DDSStatus, WaitSet  # noqa: E402
from cyclonedds.idl import annotations, types  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

DOMAIN_ID = 51
# The longest a single wait may take (discovery on loopback takes well under a second).
STEP_S = 10.0
JOINT_1_STEP_RAD = 0.3
TWIST_SPEED_M_PER_S = 0.05
TWIST_DURATION_S = 1.0
TWIST_RATE_HZ = 50.0


# sensor_msgs/msg/JointState
@dataclass
@annotations.final
class JointState(idl.IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: types.sequence[str]
    position: types.sequence[types.float64]
    velocity: types.sequence[types.float64]
    effort: types.sequence[types.float64]


# geometry_msgs/msg/PoseStamped
@dataclass
@annotations.final
class PoseStamped(idl.IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


# std_msgs/msg/MultiArrayDimension, MultiArrayLayout, Float64MultiArray
@dataclass
@annotations.final
class MultiArrayDimension(idl.IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str
    size: types.uint32
    stride: types.uint32


@dataclass
@annotations.final
class MultiArrayLayout(idl.IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: types.sequence[MultiArrayDimension]
    data_offset: types.uint32


@dataclass
@annotations.final
class Float64MultiArray(idl.IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout
    data: types.sequence[types.float64]


# builtin_interfaces/msg/Duration
@dataclass
@annotations.final
class Duration(idl.IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: types.int32
    nanosec: types.uint32


# controller_manager_msgs/srv/SwitchController (Jazzy), request and response
@dataclass
@annotations.final
class SwitchControllerRequest(
    idl.IdlStruct, typename="controller_manager_msgs::srv::dds_::SwitchController_Request_"
):
    activate_controllers: types.sequence[str]
    deactivate_controllers: types.sequence[str]
    strictness: types.int32
    activate_asap: bool
    timeout: Duration


@dataclass
@annotations.final
class SwitchControllerResponse(
    idl.IdlStruct, typename="controller_manager_msgs::srv::dds_::SwitchController_Response_"
):
    ok: bool
    message: str


STRICT = 2


def sim_robot() -> Path:
    """The sim_robot binary: $SIM_ROBOT_BIN, else the Cargo target dir's debug build."""
    if "SIM_ROBOT_BIN" in os.environ:
        return Path(os.environ["SIM_ROBOT_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = target / "debug" / "sim_robot"
    if not path.is_file():
        pytest.fail(f"{path} not found: build it first (cargo build -p sim_robot) or set SIM_ROBOT_BIN")
    return path


def stamp_s(header: Header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def wait_reader_matched(reader: DataReader, timeout_s: float):
    """Block until the reader has matched a writer (a DDS status, not a sleep)."""
    waitset = WaitSet(reader.get_participant())
    reader.set_status_mask(DDSStatus.SubscriptionMatched)
    waitset.attach(reader)
    try:
        if not reader.get_matched_publications():
            assert waitset.wait(duration(seconds=timeout_s)) > 0, "no Rust publisher matched"
        assert reader.get_matched_publications(), "no Rust publisher matched"
    finally:
        waitset.detach(reader)


def latest(reader: DataReader, what: str, pred=lambda m: True, timeout_s: float = STEP_S):
    """The newest sample satisfying `pred` among those that arrive until one does (bounded)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = [m for m in reader.take(N=100) if pred(m)]
        if found:
            return found[-1]
        time.sleep(0.01)  # poll period, bounded by the deadline
    pytest.fail(f"no {what} within {timeout_s} s")


def drain(reader: DataReader):
    while reader.take(N=100):
        pass


def twist(vx: float) -> TwistStamped:
    now = time.time()
    return TwistStamped(
        header=Header(stamp=Time(sec=int(now), nanosec=int((now % 1) * 1e9)), frame_id="panda_link0"),
        twist=Twist(linear=Vector3(x=vx, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.0)),
    )


def call_switch(peer: CyclonePeer, request: SwitchControllerRequest) -> SwitchControllerResponse:
    """Calls controller_manager/switch_controller over the Enhanced mapping's topics."""
    reply_topic = Topic(peer.participant, "rr/robot_0/controller_manager/switch_controllerReply",
                        SwitchControllerResponse, qos=ros_qos())
    replies = DataReader(peer.participant, reply_topic, qos=ros_qos())
    peer.entities += [reply_topic, replies]
    requests = peer.writer("rq/robot_0/controller_manager/switch_controllerRequest", SwitchControllerRequest)
    # The reply can only reach us once the server's reply writer has matched our reader.
    wait_reader_matched(replies, STEP_S)
    wait_for_match(requests, STEP_S)
    requests.write(request)
    reply = replies.take_one(timeout=duration(seconds=STEP_S))
    assert reply is not None, "no switch_controller reply"
    return reply


def test_a_cyclone_peer_moves_the_sim_by_joint_targets_and_twists_and_a_stale_stream_halts_it():
    t0 = time.monotonic()
    sim = subprocess.Popen(
        [str(sim_robot()), "--ros-args", "-r", "__ns:=/robot_0", "-p", "task:=square", "-p", "seed:=0",
         "-p", "front_points_rate_hz:=0.0", "-p", "front_image_rate_hz:=0.0",
         "-p", "wrist_image_rate_hz:=0.0", "-p", "publish_clock:=false"],
        env=node_env(DOMAIN_ID), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    peer = CyclonePeer(DOMAIN_ID)
    try:
        joints = peer.reader("rt/robot_0/joint_states", JointState)
        poses = peer.reader("rt/robot_0/ee_pose", PoseStamped)
        joint_cmd = peer.writer("rt/robot_0/joint_position_controller/commands", Float64MultiArray)
        twist_cmd = peer.writer("rt/robot_0/osc_controller/delta_twist_cmds", TwistStamped)

        # joint_states arrive with the Panda's names.
        first = latest(joints, "joint_states")
        assert list(first.name[:7]) == [f"panda_joint{i}" for i in range(1, 8)], first.name
        q0 = list(first.position[:7])

        # 1. A joint position command moves joint 1; joint_states report it; the others stay.
        target = [q0[0] + JOINT_1_STEP_RAD] + q0[1:]
        wait_for_match(joint_cmd, STEP_S)
        joint_cmd.write(Float64MultiArray(layout=MultiArrayLayout(dim=[], data_offset=0), data=target))
        reached = latest(joints, f"joint_states with joint 1 at {target[0]:.4f} rad",
                         lambda m: abs(m.position[0] - target[0]) < 1e-4)
        for i in range(1, 7):
            assert abs(reached.position[i] - q0[i]) < 1e-6, f"joint {i + 1} moved: {reached.position[i]} vs {q0[i]}"

        # 2. switch_controller activates the OSC.
        reply = call_switch(peer, SwitchControllerRequest(
            activate_controllers=["osc_controller"], deactivate_controllers=["joint_position_controller"],
            strictness=STRICT, activate_asap=False, timeout=Duration(sec=0, nanosec=0)))
        assert reply.ok, reply.message
        assert "osc_controller" in reply.message, reply.message

        # A twist stream along +x moves ee_pose along +x.
        drain(poses)
        start = latest(poses, "ee_pose").pose.position
        wait_for_match(twist_cmd, STEP_S)
        stream_start = time.monotonic()
        while time.monotonic() - stream_start < TWIST_DURATION_S:
            twist_cmd.write(twist(TWIST_SPEED_M_PER_S))
            time.sleep(1.0 / TWIST_RATE_HZ)
        last_twist_wall_s = time.time()
        streamed_s = time.monotonic() - stream_start

        # 3. The stream has stopped: within the 0.1 s staleness and the 0.05 s halt ramp the arm
        # stops. Collect ee_pose for 1.2 s of wall time after the last twist.
        samples = []
        deadline = time.monotonic() + 1.2
        while time.monotonic() < deadline:
            samples += poses.take(N=100)
            time.sleep(0.02)
        samples += poses.take(N=100)
        assert samples, "no ee_pose after the stream"
        end = samples[-1].pose.position
        dx, dy, dz = end.x - start.x, end.y - start.y, end.z - start.z
        expected = TWIST_SPEED_M_PER_S * streamed_s
        assert 0.6 * expected < dx < 1.3 * expected, f"moved {dx:.4f} m along x, expected about {expected:.4f}"
        assert abs(dy) < 0.005 and abs(dz) < 0.005, f"off the commanded direction: dy {dy:.4f}, dz {dz:.4f}"

        # Halted: every pose stamped 0.4 s or more after the last twist (staleness 0.1 s, ramp
        # 0.05 s, a period and scheduling slack) is where the first of them is, over 0.6 s or more.
        still = [s for s in samples if stamp_s(s.header) >= last_twist_wall_s + 0.4]
        assert len(still) >= 10, f"only {len(still)} ee_pose samples after the halt"
        assert stamp_s(still[-1].header) - stamp_s(still[0].header) >= 0.6
        ref = still[0].pose.position
        drift = max(max(abs(s.pose.position.x - ref.x), abs(s.pose.position.y - ref.y),
                        abs(s.pose.position.z - ref.z)) for s in still)
        assert drift < 1e-5, f"the arm still moves {drift * 1e3:.3f} mm after the stream stopped"
        # And it came to rest promptly: no more than 0.4 s at the commanded speed past the last twist.
        overshoot = ref.x - min((s.pose.position.x for s in samples
                                 if stamp_s(s.header) >= last_twist_wall_s), default=ref.x)
        assert overshoot < TWIST_SPEED_M_PER_S * 0.4, f"moved {overshoot * 1e3:.1f} mm after the last twist"
    finally:
        peer.close()
        sim.terminate()
        try:
            _, err = sim.communicate(timeout=STEP_S)
        except subprocess.TimeoutExpired:
            sim.kill()
            _, err = sim.communicate()
    assert sim.returncode == 0, f"sim_robot exited with {sim.returncode}: {err}"
    assert time.monotonic() - t0 < 30.0
