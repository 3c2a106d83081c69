"""The robomimic HDF5 exporter (bags/scripts/export_robomimic.py) on bags written with rosbags'
own MCAP writer: shapes, dtypes, ranges, the demo per HUMAN segment, and that the actions
integrate back to the recorded end-effector path.

Run: `python3 -m pytest bags/tests/test_export_robomimic.py` (no DDS, no ROS installation).
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import h5py
import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

HERE = Path(__file__).resolve().parent
SPEC = importlib.util.spec_from_file_location('export_robomimic', HERE.parent / 'scripts' / 'export_robomimic.py')
exporter = importlib.util.module_from_spec(SPEC)
sys.modules['export_robomimic'] = exporter
SPEC.loader.exec_module(exporter)

T0 = 1_800_000_000 * 10**9
DT = 50_000_000  # 20 Hz
STEPS = 30
HUMAN_START, HUMAN_END = 5, 25
DX_M = 0.005
DYAW_RAD = 0.02


def write_episode(path: Path, success: bool = True, human: bool = True) -> None:
    store = exporter.project_typestore()
    T = store.types
    Time = T['builtin_interfaces/msg/Time']
    Header = T['std_msgs/msg/Header']
    Pose = T['geometry_msgs/msg/Pose']
    Point = T['geometry_msgs/msg/Point']
    Quat = T['geometry_msgs/msg/Quaternion']
    PoseStamped = T['geometry_msgs/msg/PoseStamped']
    JointState = T['sensor_msgs/msg/JointState']
    Image = T['sensor_msgs/msg/Image']
    F64 = T['std_msgs/msg/Float64MultiArray']
    Layout = T['std_msgs/msg/MultiArrayLayout']
    ObjectState = T['hitl_tamp_msgs/msg/ObjectState']
    ObjectStateArray = T['hitl_tamp_msgs/msg/ObjectStateArray']
    Segment = T['hitl_tamp_msgs/msg/Segment']

    def hdr(t: int):
        return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id='panda_link0')

    def pose(x, y, z, yaw):
        return Pose(position=Point(x=x, y=y, z=z),
                    orientation=Quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        def conn(name, ty):
            return w.add_connection(f'/robot_0/{name}', ty, typestore=store)
        c = {
            'ee': conn('ee_pose', 'geometry_msgs/msg/PoseStamped'),
            'js': conn('joint_states', 'sensor_msgs/msg/JointState'),
            'grip': conn('gripper_controller/commands', 'std_msgs/msg/Float64MultiArray'),
            'front': conn('camera/front/image_raw', 'sensor_msgs/msg/Image'),
            'wrist': conn('camera/wrist/image_raw', 'sensor_msgs/msg/Image'),
            'objs': conn('objects/ground_truth', 'hitl_tamp_msgs/msg/ObjectStateArray'),
            'seg': conn('segment', 'hitl_tamp_msgs/msg/Segment'),
        }

        def put(key, t, msg):
            w.write(c[key], t, store.serialize_cdr(msg, c[key].msgtype))

        def seg(t, index, kind, event, ok=False):
            put('seg', t, Segment(header=hdr(t), episode_id='robot_0/0001', segment_index=index,
                                  kind=kind, event=event, action='attach' if kind == 1 else 'move',
                                  action_args=['square_nut', 'square_peg'], success=ok))

        seg(T0, 0, 0, 0)
        for k in range(STEPS):
            t = T0 + 10 + k * DT
            if k == HUMAN_START:
                seg(t - 5, 0, 0, 1, True)
                if human:
                    seg(t - 4, 1, 1, 0)
            closed = k >= 10
            put('grip', t, F64(layout=Layout(dim=[], data_offset=0), data=np.array([1.0 if closed else -1.0])))
            finger = 0.01 if closed else 0.04
            put('js', t + 1, JointState(
                header=hdr(t), name=[f'panda_joint{i}' for i in range(1, 8)] + ['panda_finger_joint1', 'panda_finger_joint2'],
                position=np.array([0.0] * 7 + [finger, finger]), velocity=np.zeros(9), effort=np.zeros(9)))
            put('ee', t + 2, PoseStamped(header=hdr(t), pose=pose(0.4 + DX_M * k, 0.0, 0.3, DYAW_RAD * k)))
            for key in ('front', 'wrist'):
                img = np.full((84, 84, 3), k, dtype=np.uint8)
                img[0, 0] = (255, 0, 7)
                put(key, t + 3, Image(header=hdr(t), height=84, width=84, encoding='rgb8', is_bigendian=0,
                                      step=84 * 3, data=img.reshape(-1)))
            objs = [ObjectState(name=n, kind=n, pose=pose(0.5, y, 0.05, 0.0), status=0, confidence=1.0,
                                fitness=1.0, inlier_rmse_m=0.0, mean_rgb=np.zeros(3, dtype=np.float32))
                    for n, y in (('square_nut', 0.1), ('square_peg', -0.1))]
            put('objs', t + 4, ObjectStateArray(header=hdr(t), objects=objs))
            if k == HUMAN_END and human:
                seg(t + 5, 1, 1, 1, success)


def test_export_shapes_dtypes_ranges_and_path(tmp_path: Path) -> None:
    bags = []
    for i, ok in enumerate([True, False, True]):
        bags.append(tmp_path / f'ep{i}')
        write_episode(bags[-1], success=ok)
    no_human = tmp_path / 'tamp_only'
    write_episode(no_human, human=False)
    out = tmp_path / 'demos.hdf5'
    summary = exporter.export([*bags, no_human], out, 'square', valid_fraction=0.34)
    assert summary['demos'] == 3
    assert len(summary['skipped']) == 1 and 'tamp_only' in summary['skipped'][0]
    # Steps HUMAN_START..HUMAN_END inclusive: 21 steps, 20 samples.
    n = HUMAN_END - HUMAN_START
    with h5py.File(out, 'r') as f:
        data = f['data']
        assert data.attrs['total'] == 3 * n
        env = json.loads(data.attrs['env_args'])
        assert env['env_name'] == 'square' and env['type'] == 1
        assert sorted(data.keys()) == ['demo_0', 'demo_1', 'demo_2']
        assert [x.decode() for x in f['mask/train'][()]] == ['demo_0', 'demo_1']
        assert [x.decode() for x in f['mask/valid'][()]] == ['demo_2']
        for i, name in enumerate(['demo_0', 'demo_1', 'demo_2']):
            g = data[name]
            assert g.attrs['num_samples'] == n
            a = g['actions'][()]
            assert a.dtype == np.float32 and a.shape == (n, 7)
            assert np.all(a >= -1.0) and np.all(a <= 1.0)
            np.testing.assert_allclose(a[:, 0], DX_M / exporter.MAX_DELTA_POS_M, atol=1e-6)
            np.testing.assert_allclose(a[:, 1:5], 0.0, atol=1e-6)
            np.testing.assert_allclose(a[:, 5], DYAW_RAD / exporter.MAX_DELTA_ROT_RAD, atol=1e-6)
            # Gripper: open until step 10, closed after (the next step's command).
            expected_grip = [1.0 if HUMAN_START + k + 1 >= 10 else -1.0 for k in range(n)]
            np.testing.assert_array_equal(a[:, 6], expected_grip)
            r, d = g['rewards'][()], g['dones'][()]
            assert r.dtype == np.float32 and d.dtype == np.uint8
            assert d.tolist() == [0] * (n - 1) + [1]
            assert r[-1] == (1.0 if i != 1 else 0.0) and r[:-1].sum() == 0
            for key, shape in [('robot0_eef_pos', (3,)), ('robot0_eef_quat', (4,)),
                               ('robot0_gripper_qpos', (2,)), ('object', (14,)),
                               ('agentview_image', (84, 84, 3)), ('robot0_eye_in_hand_image', (84, 84, 3))]:
                for group in ('obs', 'next_obs'):
                    ds = g[f'{group}/{key}']
                    assert ds.shape == (n, *shape), (key, ds.shape)
            img = g['obs/agentview_image'][()]
            assert img.dtype == np.uint8
            assert tuple(img[0, 0, 0]) == (255, 0, 7) and img[0, 5, 5, 0] == HUMAN_START
            np.testing.assert_allclose(np.linalg.norm(g['obs/robot0_eef_quat'][()], axis=1), 1.0, atol=1e-9)
            q = g['obs/robot0_gripper_qpos'][()]
            assert np.all((q >= 0.0) & (q <= 0.04))
            # The actions, scaled back and integrated from the first pose, give the recorded
            # end-effector path (the kinematic replay; replay through the sim's OSC is not done).
            pos = g['obs/robot0_eef_pos'][0] + np.cumsum(a[:, :3] * exporter.MAX_DELTA_POS_M, axis=0)
            np.testing.assert_allclose(pos, g['next_obs/robot0_eef_pos'][()], atol=1e-6)


def test_cli_reports_and_fails_without_demos(tmp_path: Path, capsys) -> None:
    bag = tmp_path / 'tamp_only'
    write_episode(bag, human=False)
    assert exporter.main([str(bag), '-o', str(tmp_path / 'x.hdf5')]) == 1
    assert 'no HUMAN segment' in capsys.readouterr().err
