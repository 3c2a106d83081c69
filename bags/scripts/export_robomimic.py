#!/usr/bin/env python3
"""Export the human segments of recorded episodes to robomimic's HDF5 layout.

    python3 bags/scripts/export_robomimic.py BAG... -o demos.hdf5 [--task square] [--valid 0.1]

One demo per HUMAN segment (between the segment's START and END events), so a policy used inside
the TAMP-gated loop learns exactly what the human did. Reading uses `rosbags` (ROS 2 Jazzy
typestore plus this project's `hitl_tamp_msgs` definitions); writing uses `h5py`.

Layout (robomimic's):
- `data` with attributes `total` (samples over all demos) and `env_args` (JSON: `env_name` = the
  task, `type` = 1 (robosuite-like), `env_kwargs` with the controller's action scaling);
- `data/demo_N` with attribute `num_samples`; datasets `actions` (float32, N x 7), `rewards`
  (float32, 1 at the last step if the segment succeeded), `dones` (uint8, 1 at the last step),
  `obs/*` and `next_obs/*`;
- `mask/train`, `mask/valid`: demo names.

A step is one `objects/ground_truth` message inside the segment (the robot's control period),
with the latest `ee_pose`, `joint_states`, gripper command and images received before it.
Observations: `robot0_eef_pos` (3, m, base frame), `robot0_eef_quat` (4, x y z w),
`robot0_gripper_qpos` (2, the finger joints, m), `robot0_joint_pos` (7, panda_joint1..7, rad,
when `joint_states` names them), `object` (7 per object of the array: position
then quaternion, in the array's order), `fixture_joint_pos` (the other joints of `joint_states`
in its order: the scene's articulated fixtures, e.g. Coffee's `lid_hinge`; only when there are
some), and, when the bag has them, `agentview_image`
(camera/front/image_raw) and `robot0_eye_in_hand_image` (camera/wrist/image_raw) as uint8 HWC.
Action k (from step k to k+1), robomimic's OSC_POSE convention: end-effector delta position
divided by `MAX_DELTA_POS_M` and delta rotation as an axis-angle vector (base frame) divided by
`MAX_DELTA_ROT_RAD`, each clipped to [-1, 1]; then the gripper, -1 open / +1 closed (the last
`gripper_controller/commands` value's sign). A segment of N steps gives N - 1 samples.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

ROOT = Path(__file__).resolve().parents[2]
MAX_DELTA_POS_M = 0.05
MAX_DELTA_ROT_RAD = 0.5
ARM_JOINTS = tuple(f'panda_joint{i}' for i in range(1, 8))
HUMAN = 1
SEGMENT_END = 1


def project_typestore():
    """ROS 2 Jazzy's types plus the project's hitl_tamp_msgs messages."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for path in sorted((ROOT / 'hitl_tamp_msgs' / 'msg').glob('*.msg')):
        store.register(get_types_from_msg(path.read_text(), f'hitl_tamp_msgs/msg/{path.stem}'))
    return store


@dataclass
class Segment:
    """A HUMAN segment's window (log times, ns)."""

    index: int
    start_ns: int
    end_ns: int | None = None
    success: bool = False


@dataclass
class Episode:
    """What one bag gives: per-step observations and the segments."""

    times: list[int] = field(default_factory=list)
    obs: dict[str, list[np.ndarray]] = field(default_factory=dict)
    gripper: list[float] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)


def quat_xyzw(o) -> np.ndarray:
    return np.array([o.x, o.y, o.z, o.w], dtype=np.float64)


def image_array(msg) -> np.ndarray:
    if msg.encoding != 'rgb8':
        raise ValueError(f'image encoding {msg.encoding} is not rgb8')
    data = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)
    return data[:, : msg.width * 3].reshape(msg.height, msg.width, 3).copy()


def read_episode(bag: Path, store) -> Episode:
    """Steps and HUMAN segments of one bag."""
    ep = Episode()
    latest: dict[str, np.ndarray] = {}
    grip = -1.0
    segments: dict[int, Segment] = {}
    with AnyReader([bag], default_typestore=store) as reader:
        for conn, t, raw in reader.messages():
            topic = conn.topic
            if not any(
                topic.endswith(s)
                for s in (
                    '/ee_pose', '/joint_states', '/gripper_controller/commands',
                    '/camera/front/image_raw', '/camera/wrist/image_raw', '/segment',
                    '/objects/ground_truth',
                )
            ):
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if topic.endswith('/ee_pose'):
                p = msg.pose.position
                latest['robot0_eef_pos'] = np.array([p.x, p.y, p.z])
                latest['robot0_eef_quat'] = quat_xyzw(msg.pose.orientation)
            elif topic.endswith('/joint_states'):
                names = list(msg.name)
                pos = np.asarray(msg.position, dtype=np.float64)
                fingers = [pos[names.index(n)] for n in ('panda_finger_joint1', 'panda_finger_joint2') if n in names]
                if len(fingers) == 2:
                    latest['robot0_gripper_qpos'] = np.array(fingers)
                arm = [pos[names.index(n)] for n in ARM_JOINTS if n in names]
                if len(arm) == len(ARM_JOINTS):
                    latest['robot0_joint_pos'] = np.array(arm)
                fixtures = [p for n, p in zip(names, pos)
                            if n not in ARM_JOINTS and n not in ('panda_finger_joint1', 'panda_finger_joint2')]
                if fixtures:
                    latest['fixture_joint_pos'] = np.array(fixtures)
            elif topic.endswith('/gripper_controller/commands'):
                if len(msg.data):
                    grip = 1.0 if msg.data[0] > 0 else -1.0
            elif topic.endswith('/camera/front/image_raw'):
                latest['agentview_image'] = image_array(msg)
            elif topic.endswith('/camera/wrist/image_raw'):
                latest['robot0_eye_in_hand_image'] = image_array(msg)
            elif topic.endswith('/segment'):
                if msg.kind != HUMAN:
                    continue
                seg = segments.setdefault(msg.segment_index, Segment(msg.segment_index, t))
                if msg.event == SEGMENT_END:
                    seg.end_ns = t
                    seg.success = bool(msg.success)
                else:
                    seg.start_ns = t
            elif topic.endswith('/objects/ground_truth'):
                if 'robot0_eef_pos' not in latest:
                    continue
                obj = []
                for o in msg.objects:
                    p = o.pose.position
                    obj.extend([p.x, p.y, p.z, *quat_xyzw(o.pose.orientation)])
                step = dict(latest)
                step['object'] = np.array(obj)
                step.setdefault('robot0_gripper_qpos', np.zeros(2))
                ep.times.append(t)
                for k, v in step.items():
                    ep.obs.setdefault(k, []).append(v)
                # Keys seen only later are filled for the earlier steps below.
                ep.gripper.append(grip)
    n = len(ep.times)
    for k, vals in ep.obs.items():
        if len(vals) < n:
            ep.obs[k] = [vals[0]] * (n - len(vals)) + vals
    ep.segments = sorted(segments.values(), key=lambda s: s.index)
    return ep


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def axis_angle(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of a unit quaternion (x, y, z, w)."""
    q = q / np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    s = np.linalg.norm(q[:3])
    if s < 1e-12:
        return 2.0 * q[:3]
    angle = 2.0 * np.arctan2(s, q[3])
    return q[:3] / s * angle


def actions_of(pos: np.ndarray, quat: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """The N-1 actions between N consecutive end-effector poses."""
    out = np.zeros((len(pos) - 1, 7), dtype=np.float32)
    for k in range(len(pos) - 1):
        dp = (pos[k + 1] - pos[k]) / MAX_DELTA_POS_M
        inv = quat[k] * np.array([-1.0, -1.0, -1.0, 1.0])
        dr = axis_angle(quat_mul(quat[k + 1], inv)) / MAX_DELTA_ROT_RAD
        out[k, :3] = np.clip(dp, -1.0, 1.0)
        out[k, 3:6] = np.clip(dr, -1.0, 1.0)
        out[k, 6] = gripper[k + 1]
    return out


def demos_of(ep: Episode):
    """(segment, step indices) of every HUMAN segment with at least 2 steps."""
    times = np.asarray(ep.times, dtype=np.int64)
    for seg in ep.segments:
        end = seg.end_ns if seg.end_ns is not None else np.iinfo(np.int64).max
        idx = np.nonzero((times >= seg.start_ns) & (times <= end))[0]
        if len(idx) >= 2:
            yield seg, idx


def export(bags: list[Path], out: Path, task: str, valid_fraction: float = 0.1) -> dict:
    """Writes the HDF5 file; returns a summary (demos, samples, skipped bags with reasons)."""
    store = project_typestore()
    skipped: list[str] = []
    names: list[str] = []
    total = 0
    with h5py.File(out, 'w') as f:
        data = f.create_group('data')
        for bag in bags:
            try:
                ep = read_episode(bag, store)
            except Exception as e:  # noqa: BLE001 - report any unreadable bag and go on
                skipped.append(f'{bag}: {e}')
                continue
            found = False
            for seg, idx in demos_of(ep):
                found = True
                name = f'demo_{len(names)}'
                g = data.create_group(name)
                obs = {k: np.stack([v[i] for i in idx]) for k, v in ep.obs.items()}
                grip = np.asarray([ep.gripper[i] for i in idx])
                acts = actions_of(obs['robot0_eef_pos'], obs['robot0_eef_quat'], grip)
                n = len(acts)
                g.create_dataset('actions', data=acts)
                rewards = np.zeros(n, dtype=np.float32)
                dones = np.zeros(n, dtype=np.uint8)
                dones[-1] = 1
                if seg.success:
                    rewards[-1] = 1.0
                g.create_dataset('rewards', data=rewards)
                g.create_dataset('dones', data=dones)
                for k, v in obs.items():
                    dtype = np.uint8 if v.ndim == 4 else np.float64
                    g.create_dataset(f'obs/{k}', data=v[:-1].astype(dtype))
                    g.create_dataset(f'next_obs/{k}', data=v[1:].astype(dtype))
                g.attrs['num_samples'] = n
                g.attrs['bag'] = str(bag)
                g.attrs['segment_index'] = seg.index
                names.append(name)
                total += n
            if not found:
                skipped.append(f'{bag}: no HUMAN segment with at least 2 steps')
        data.attrs['total'] = total
        data.attrs['env_args'] = json.dumps({
            'env_name': task,
            'type': 1,
            'env_kwargs': {
                'controller': 'OSC_POSE',
                'max_delta_pos_m': MAX_DELTA_POS_M,
                'max_delta_rot_rad': MAX_DELTA_ROT_RAD,
                'source': 'hitl-tamp ros2 bags',
            },
        })
        n_valid = int(round(len(names) * valid_fraction))
        if len(names) >= 2:
            n_valid = max(1, n_valid)
        valid = names[len(names) - n_valid:] if n_valid else []
        train = names[: len(names) - n_valid]
        mask = f.create_group('mask')
        mask.create_dataset('train', data=np.array(train, dtype='S'))
        mask.create_dataset('valid', data=np.array(valid, dtype='S'))
    return {'demos': len(names), 'samples': total, 'skipped': skipped}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('bags', nargs='+', type=Path)
    ap.add_argument('-o', '--output', type=Path, required=True)
    ap.add_argument('--task', default='square')
    ap.add_argument('--valid', type=float, default=0.1, help='fraction of demos in mask/valid')
    args = ap.parse_args(argv)
    summary = export(args.bags, args.output, args.task, args.valid)
    for s in summary['skipped']:
        print(s, file=sys.stderr)
    print(json.dumps({k: v for k, v in summary.items() if k != 'skipped'}))
    return 0 if summary['demos'] else 1


if __name__ == '__main__':
    sys.exit(main())
