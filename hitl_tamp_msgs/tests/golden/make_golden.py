#!/usr/bin/env python3
"""Write golden CDR vectors for hitl_tamp_msgs with an independent serializer.

Uses rosbags (pinned 0.11.9) and its ROS 2 Jazzy typestore. Our types are registered from OUR
.msg/.srv/.action files (and the standard interfaces under std_interfaces/ that the Jazzy
typestore lacks); standard types the typestore has (Header, Pose, JointState, JointTrajectory,
UUID, PointCloud2, Image, ...) are the typestore's own definitions, so the vectors also check
that our copies of them encode like the originals.

For every sample it writes `<name>.cdr` (4-byte encapsulation header + little-endian CDR, as
rosbags' serialize_cdr emits it) and one `samples.json` describing each sample's ROS type,
the Rust type that must produce the same bytes, and its field values (JSON in the layout
serde_json reads into the generated Rust types).

Usage: make_golden.py [--out DIR]   (default: the folder of this script)
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

HERE = Path(__file__).resolve().parent
PACKAGE_DIR = HERE.parents[1]  # hitl_tamp_msgs/
PACKAGE = "hitl_tamp_msgs"

SECTION_NAMES = {
    "srv": ["Request", "Response"],
    "action": ["Goal", "Result", "Feedback"],
}

DTYPES = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "uint8": np.uint8,
    "int8": np.int8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def split_sections(text: str) -> list[str]:
    """Split a .srv/.action file at its `---` lines."""
    parts, current = [], []
    for line in text.splitlines():
        if line.split("#", 1)[0].strip() == "---":
            parts.append("\n".join(current) + "\n")
            current = []
        else:
            current.append(line)
    parts.append("\n".join(current) + "\n")
    return parts


def register_package(types: dict, package: str, root: Path) -> dict[str, str]:
    """Add the package's interfaces to `types`; return ROS type name -> registered name.

    rosbags resolves a same-package reference `Type` relative to the registering type's
    namespace and only knows `msg`/`action` namespaces, so service and action parts are
    registered under `<pkg>/msg/<Name>_<Part>` (the CDR bytes do not depend on the name).
    """
    names: dict[str, str] = {}
    for path in sorted((root / "msg").glob("*.msg")):
        name = f"{package}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(), name))
        names[name] = name
    for kind in ("srv", "action"):
        for path in sorted((root / kind).glob(f"*.{kind}")):
            parts = split_sections(path.read_text())
            expected = SECTION_NAMES[kind]
            if len(parts) != len(expected):
                sys.exit(f"{path}: expected {len(expected)} parts, found {len(parts)}")
            for part, suffix in zip(parts, expected):
                registered = f"{package}/msg/{path.stem}_{suffix}"
                types.update(get_types_from_msg(part, registered))
                names[f"{package}/{kind}/{path.stem}_{suffix}"] = registered
            if kind == "action":
                # The wrapper messages rosidl generates for every action.
                stem = path.stem
                wrappers = {
                    "SendGoal_Request": f"unique_identifier_msgs/UUID goal_id\n{stem}_Goal goal\n",
                    "SendGoal_Response": "bool accepted\nbuiltin_interfaces/Time stamp\n",
                    "GetResult_Request": "unique_identifier_msgs/UUID goal_id\n",
                    "GetResult_Response": f"int8 status\n{stem}_Result result\n",
                    "FeedbackMessage": f"unique_identifier_msgs/UUID goal_id\n{stem}_Feedback feedback\n",
                }
                for suffix, text in wrappers.items():
                    registered = f"{package}/msg/{stem}_{suffix}"
                    types.update(get_types_from_msg(text, registered))
                    names[f"{package}/action/{stem}_{suffix}"] = registered
    return names


def make_typestore() -> tuple[Typestore, dict[str, str]]:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    names = register_package(types, PACKAGE, PACKAGE_DIR)
    for std_dir in sorted((PACKAGE_DIR / "std_interfaces").iterdir()):
        if not std_dir.is_dir():
            continue
        std_types: dict = {}
        std_names = register_package(std_types, std_dir.name, std_dir)
        for ros_name, registered in std_names.items():
            # Prefer the typestore's own definition of a standard type where it has one.
            if registered in typestore.fielddefs:
                names[ros_name] = registered
                continue
            types[registered] = std_types[registered]
            names[ros_name] = registered
    typestore.register(types)
    return typestore, names


def build(typestore: Typestore, typename: str, value: dict):
    """Build a rosbags message object of `typename` from a JSON-style dict."""
    _, fields = typestore.fielddefs[typename]
    if [f for f, _ in fields] == ["structure_needs_at_least_one_member"] and not value:
        value = {"structure_needs_at_least_one_member": 0}
    missing = {f for f, _ in fields} ^ set(value)
    if missing:
        sys.exit(f"{typename}: sample fields differ from the definition: {sorted(missing)}")
    kwargs = {}
    for field, (nodetype, detail) in fields:
        kwargs[field] = convert(typestore, nodetype, detail, value[field])
    return typestore.types[typename](**kwargs)


def convert(typestore: Typestore, nodetype, detail, value):
    kind = nodetype.name
    if kind == "BASE":
        return value
    if kind == "NAME":
        return build(typestore, detail, value)
    # ARRAY or SEQUENCE: detail = ((element nodetype, element detail), size)
    (elem_type, elem_detail), _size = detail
    if elem_type.name == "BASE" and elem_detail[0] in DTYPES:
        return np.array(value, dtype=DTYPES[elem_detail[0]])
    return [convert(typestore, elem_type, elem_detail, v) for v in value]


def header(sec: int, nanosec: int, frame_id: str) -> dict:
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def pose(x, y, z, qx=0.0, qy=0.0, qz=0.0, qw=1.0) -> dict:
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def literal(predicate, args, negated=False) -> dict:
    return {"predicate": predicate, "args": args, "negated": negated}


def duration(sec, nanosec) -> dict:
    return {"sec": sec, "nanosec": nanosec}


def samples() -> list[dict]:
    """The samples: (name, ROS type, Rust type, value)."""
    nut = {
        "name": "nut",
        "kind": "square_nut",
        "pose": pose(0.125, -0.25, 0.8125, 0.0, 0.0, 0.38268343236508984, 0.9238795325112867),
        "status": 0,
        "confidence": 0.875,
        "fitness": 0.9375,
        "inlier_rmse_m": 0.001953125,
        "mean_rgb": [0.75, 0.5, 0.0],
    }
    peg = {
        "name": "peg",
        "kind": "square_peg",
        "pose": pose(0.2, 0.1, 0.8),
        "status": 1,
        "confidence": 1.0,
        "fitness": 1.0,
        "inlier_rmse_m": 0.0,
        "mean_rgb": [0.25, 0.25, 0.25],
    }
    joint_names = [f"panda_joint{i}" for i in range(1, 8)]
    ready = [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]
    trajectory = {
        "header": header(0, 0, ""),
        "joint_names": joint_names,
        "points": [
            {
                "positions": ready,
                "velocities": [0.0] * 7,
                "accelerations": [],
                "effort": [],
                "time_from_start": duration(0, 0),
            },
            {
                "positions": [q + 0.1 for q in ready],
                "velocities": [0.05] * 7,
                "accelerations": [0.5] * 7,
                "effort": [],
                "time_from_start": duration(1, 500000000),
            },
        ],
    }
    pick = {
        "name": "pick",
        "args": ["nut", "#g0", "#p0", "#q1"],
        "is_human": False,
        "trajectory": trajectory,
        "gripper_after": 2,
        "effects": [literal("AtGrasp", ["nut", "#g0"]), literal("AtPose", ["nut", "#p0"], True)],
        "replan_after": False,
    }
    attach = {
        "name": "attach",
        "args": ["nut", "#g0", "peg"],
        "is_human": True,
        "trajectory": {"header": header(0, 0, ""), "joint_names": [], "points": []},
        "gripper_after": 0,
        "effects": [literal("Attached", ["nut", "peg"])],
        "replan_after": True,
    }
    run_goal = {
        "task": "square",
        "seed": 42,
        "mode": 0,
        "time_limit_s": 600.0,
        "record": True,
    }
    uuid = list(range(0x10, 0x20))
    return [
        {
            "name": "object_state_array",
            "ros_type": f"{PACKAGE}/msg/ObjectStateArray",
            "rust_type": "msg::ObjectStateArray",
            "value": {"header": header(17, 250000000, "panda_link0"), "objects": [nut, peg]},
        },
        {
            "name": "task_state",
            "ros_type": f"{PACKAGE}/msg/TaskState",
            "rust_type": "msg::TaskState",
            "value": {
                "header": header(3, 7, ""),
                "task": "square",
                "seed": 7,
                "holding": [literal("Attached", ["nut", "peg"])],
                "success": True,
                "step": 1234567890123,
            },
        },
        {
            "name": "plan_action_pick",
            "ros_type": f"{PACKAGE}/msg/PlanAction",
            "rust_type": "msg::PlanAction",
            "value": pick,
        },
        {
            "name": "segment",
            "ros_type": f"{PACKAGE}/msg/Segment",
            "rust_type": "msg::Segment",
            "value": {
                "header": header(100, 1, "panda_link0"),
                "episode_id": "robot_0/0003",
                "segment_index": 2,
                "kind": 1,
                "event": 1,
                "action": "attach",
                "action_args": ["nut", "#g0", "peg"],
                "success": True,
            },
        },
        {
            "name": "fleet_status",
            "ros_type": f"{PACKAGE}/msg/FleetStatus",
            "rust_type": "msg::FleetStatus",
            "value": {
                "header": header(5, 0, ""),
                "active_robot": "robot_1",
                "queue": ["robot_3", "robot_0"],
                "robots": [
                    {
                        "robot": "robot_0",
                        "phase": 3,
                        "needed_action": "attach",
                        "waiting_s": 1.5,
                        "demos_completed": 4,
                        "episodes_completed": 5,
                    },
                    {
                        "robot": "robot_1",
                        "phase": 4,
                        "needed_action": "attach",
                        "waiting_s": 0.0,
                        "demos_completed": 3,
                        "episodes_completed": 3,
                    },
                ],
                "operator_busy_s": 90.25,
                "operator_idle_s": 9.75,
                "operator_busy_fraction": 0.9025,
                "demos_completed": 7,
                "dropped_robots": ["robot_2: no heartbeat for 1.0 s"],
            },
        },
        {
            "name": "plan_tamp_request",
            "ros_type": f"{PACKAGE}/srv/PlanTamp_Request",
            "rust_type": "srv::PlanTampRequest",
            "value": {
                "task": "square",
                "robot": {
                    "header": header(12, 5, "panda_link0"),
                    "name": joint_names + ["panda_finger_joint1", "panda_finger_joint2"],
                    "position": ready + [0.04, 0.04],
                    "velocity": [],
                    "effort": [],
                },
                "objects": [nut, peg],
                "held_object": "nut",
                "grasp": pose(0.0, 0.0, 0.1034, 1.0, 0.0, 0.0, 0.0),
                "attached": [],
                "time_budget_s": 2.0,
                "seed": 3,
            },
        },
        {
            "name": "plan_tamp_response",
            "ros_type": f"{PACKAGE}/srv/PlanTamp_Response",
            "rust_type": "srv::PlanTampResponse",
            "value": {
                "status": 0,
                "message": "solved in 2 iterations",
                "plan": [pick, attach],
                "planning_time_s": 0.0425,
                "search_time_s": 0.0031,
                "stream_time_s": 0.039,
                "iterations": 2,
                "stream_evaluations": 57,
                "used_default_constraints": True,
            },
        },
        {
            "name": "reset_scene_request",
            "ros_type": f"{PACKAGE}/srv/ResetScene_Request",
            "rust_type": "srv::ResetSceneRequest",
            "value": {"task": "coffee", "seed": 99, "noise_level": 2},
        },
        {
            "name": "enqueue_robot_response",
            "ros_type": f"{PACKAGE}/srv/EnqueueRobot_Response",
            "rust_type": "srv::EnqueueRobotResponse",
            "value": {"accepted": True, "queue_position": 2, "message": "queued behind robot_1"},
        },
        {
            "name": "release_robot_request",
            "ros_type": f"{PACKAGE}/srv/ReleaseRobot_Request",
            "rust_type": "srv::ReleaseRobotRequest",
            "value": {"robot": "robot_1", "demo_completed": True},
        },
        {
            "name": "run_episode_goal",
            "ros_type": f"{PACKAGE}/action/RunEpisode_Goal",
            "rust_type": "action::RunEpisodeGoal",
            "value": run_goal,
        },
        {
            "name": "run_episode_send_goal_request",
            "ros_type": f"{PACKAGE}/action/RunEpisode_SendGoal_Request",
            "rust_type": "action::RunEpisodeSendGoalRequest",
            "value": {"goal_id": {"uuid": uuid}, "goal": run_goal},
        },
        {
            "name": "run_episode_result",
            "ros_type": f"{PACKAGE}/action/RunEpisode_Result",
            "rust_type": "action::RunEpisodeResult",
            "value": {
                "outcome": 0,
                "message": "success",
                "episode_id": "robot_0/0003",
                "tamp_segments": 3,
                "human_segments": 1,
                "tamp_duration_s": 12.5,
                "human_duration_s": 8.25,
                "waiting_duration_s": 0.5,
                "handoffs": 1,
                "episode_steps": 425,
                "human_steps": 165,
                "bag_path": "/tmp/bags/square/robot_0/0003",
            },
        },
        {
            "name": "run_episode_feedback_message",
            "ros_type": f"{PACKAGE}/action/RunEpisode_FeedbackMessage",
            "rust_type": "action::RunEpisodeFeedbackMessage",
            "value": {
                "goal_id": {"uuid": uuid},
                "feedback": {
                    "phase": 3,
                    "current_action": "attach",
                    "segment_index": 2,
                    "elapsed_s": 21.0,
                    "tamp_s": 12.5,
                    "human_s": 8.0,
                    "waiting_s": 0.5,
                },
            },
        },
        {
            "name": "switch_controller_request",
            "ros_type": "controller_manager_msgs/srv/SwitchController_Request",
            "rust_type": "std_ext::controller_manager_msgs::srv::SwitchControllerRequest",
            "value": {
                "activate_controllers": ["osc_controller"],
                "deactivate_controllers": ["joint_position_controller"],
                "strictness": 2,
                "activate_asap": True,
                "timeout": duration(1, 0),
            },
        },
        {
            "name": "switch_controller_response",
            "ros_type": "controller_manager_msgs/srv/SwitchController_Response",
            "rust_type": "std_ext::controller_manager_msgs::srv::SwitchControllerResponse",
            "value": {"ok": False, "message": "controller 'osc' is not loaded"},
        },
        {
            "name": "point_cloud2",
            "ros_type": "sensor_msgs/msg/PointCloud2",
            "rust_type": "std_ext::sensor_msgs::msg::PointCloud2",
            "value": {
                "header": header(8, 9, "camera_front_optical"),
                "height": 1,
                "width": 3,
                "fields": [
                    {"name": "x", "offset": 0, "datatype": 7, "count": 1},
                    {"name": "y", "offset": 4, "datatype": 7, "count": 1},
                    {"name": "z", "offset": 8, "datatype": 7, "count": 1},
                    {"name": "rgb", "offset": 12, "datatype": 7, "count": 1},
                ],
                "is_bigendian": False,
                "point_step": 16,
                "row_step": 48,
                "data": [(i * 37 + 11) % 256 for i in range(48)],
                "is_dense": True,
            },
        },
        {
            "name": "image_odd_length",
            "ros_type": "sensor_msgs/msg/Image",
            "rust_type": "std_ext::sensor_msgs::msg::Image",
            "value": {
                "header": header(1, 2, "camera_wrist_optical"),
                "height": 1,
                "width": 5,
                "encoding": "mono8",
                "is_bigendian": 0,
                "step": 5,
                "data": [0, 64, 128, 192, 255],
            },
        },
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE, help="output folder")
    args = parser.parse_args()
    typestore, names = make_typestore()
    args.out.mkdir(parents=True, exist_ok=True)
    described = []
    for sample in samples():
        registered = names.get(sample["ros_type"])
        if registered is None:
            sys.exit(f"{sample['name']}: unknown type {sample['ros_type']}")
        message = build(typestore, registered, sample["value"])
        cdr = bytes(typestore.serialize_cdr(message, registered))
        (args.out / f"{sample['name']}.cdr").write_bytes(cdr)
        described.append({**sample, "cdr_file": f"{sample['name']}.cdr", "cdr_len": len(cdr)})
    text = json.dumps({"generator": "rosbags serialize_cdr, ROS2_JAZZY typestore", "samples": described}, indent=1)
    (args.out / "samples.json").write_text(re.sub(r"\n\s+(?=[\d\-\]])", " ", text) + "\n")


if __name__ == "__main__":
    main()
