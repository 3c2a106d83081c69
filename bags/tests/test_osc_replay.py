"""Exported actions replayed through the simulator's OSC reproduce the recorded end-effector path
(issue 6's export test).

A Square episode is recorded in-process from `sim_robot`'s library (`bags/examples/osc_replay.rs
record`: the scripted operator doing the whole task, every control step written with the
recorder's topics), exported with `bags/scripts/export_robomimic.py`, and reloaded. Its actions,
unscaled with the scaling the file states in `env_args` (robomimic's OSC_POSE: delta position /
`max_delta_pos_m`, delta axis-angle / `max_delta_rot_rad`, gripper +-1), are replayed open loop
from the demo's first joint configuration (`obs/robot0_joint_pos[0]`) through the simulator's OSC
(`osc_replay replay`): one twist `delta / control period` and one gripper value per control step.

Tolerances (the replay is open loop over the whole 8.7 s episode, and the OSC's acceleration
limits make a constant twist per period move a little differently from the human's varying one):
every replayed end-effector position within `POS_TOL_M` of the recorded one, every orientation
within `ANG_TOL_RAD`, and the nut ends on the peg (the replayed gripper grasps it and the path
inserts it). Measured: 5.5 mm and 0.007 rad at worst for this seed (2.9-3.5 mm for seeds 0, 1, 7).
A 5 % error in the position scale moves the path 34 mm and the nut misses the peg, a 10 % error in
the rotation scale turns the hand 0.17 rad off; the tests check both, so they fail if the
exporter's scaling and the one it states disagree.

Run: `python3 -m pytest bags/tests/test_osc_replay.py` (builds the example with cargo unless
BAGS_BIN_DIR is set and holds `examples/osc_replay`). No DDS. About 2 s after the build.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SPEC = importlib.util.spec_from_file_location('export_robomimic', HERE.parent / 'scripts' / 'export_robomimic.py')
exporter = importlib.util.module_from_spec(SPEC)
sys.modules.setdefault('export_robomimic', exporter)
SPEC.loader.exec_module(exporter)

TASK = 'square'
SEED = 3
POS_TOL_M = 0.01
ANG_TOL_RAD = 0.02
TIMEOUT_S = 300


@pytest.fixture(scope='session')
def replay_exe() -> Path:
    if env := os.environ.get('BAGS_BIN_DIR'):
        exe = Path(env) / 'examples' / 'osc_replay'
        if exe.exists():
            return exe
    subprocess.run(
        ['cargo', 'build', '-q', '--locked', '-p', 'bags', '--example', 'osc_replay'],
        cwd=ROOT, check=True, timeout=1800,
    )
    target = Path(os.environ.get('CARGO_TARGET_DIR', ROOT / 'target'))
    return target / 'debug' / 'examples' / 'osc_replay'


def run(exe: Path, *args: str) -> str:
    p = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert p.returncode == 0, p.stderr
    return p.stdout


def angle_between(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    dots = np.abs(np.sum(qa * qb, axis=1) / (np.linalg.norm(qa, axis=1) * np.linalg.norm(qb, axis=1)))
    return 2.0 * np.arccos(np.clip(dots, 0.0, 1.0))


@pytest.fixture(scope='module')
def demo(replay_exe: Path, tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp('osc_replay')
    bag = tmp / 'bag'
    json.loads(run(replay_exe, 'record', str(bag), '--task', TASK, '--seed', str(SEED)))
    out = tmp / 'demos.hdf5'
    summary = exporter.export([bag], out, TASK)
    assert summary['demos'] == 1 and not summary['skipped'], summary
    with h5py.File(out, 'r') as f:
        env = json.loads(f['data'].attrs['env_args'])
        g = f['data/demo_0']
        d = {
            'tmp': tmp,
            'scale': env['env_kwargs'],
            'actions': g['actions'][()],
            'q0': g['obs/robot0_joint_pos'][0],
            'finger_m': float(g['obs/robot0_gripper_qpos'][0][0]),
            'first_pos': g['obs/robot0_eef_pos'][0],
            'pos': g['next_obs/robot0_eef_pos'][()],
            'quat': g['next_obs/robot0_eef_quat'][()],
            'rewards': g['rewards'][()],
        }
    return d


def replay(exe: Path, demo: dict, max_delta_pos_m: float, max_delta_rot_rad: float) -> dict:
    path = demo['tmp'] / f'replay-{max_delta_pos_m}-{max_delta_rot_rad}.json'
    path.write_text(json.dumps({
        'task': TASK,
        'seed': SEED,
        'q0': demo['q0'].tolist(),
        'finger_m': demo['finger_m'],
        'actions': demo['actions'].astype(np.float64).tolist(),
        'max_delta_pos_m': max_delta_pos_m,
        'max_delta_rot_rad': max_delta_rot_rad,
    }))
    out = json.loads(run(exe, 'replay', str(path)))
    out['ee_pos'] = np.asarray(out['ee_pos'])
    out['ee_quat'] = np.asarray(out['ee_quat'])
    return out


def test_recorded_demo_is_a_whole_successful_episode(demo: dict) -> None:
    # A full-teleop Square episode: the arm travels and the gripper both closes and opens.
    acts = demo['actions']
    assert acts.dtype == np.float32 and acts.shape[1] == 7 and len(acts) > 100
    assert np.all(np.abs(acts) <= 1.0)
    assert set(np.unique(acts[:, 6])) == {-1.0, 1.0}
    path_m = np.linalg.norm(np.diff(np.vstack([demo['first_pos'], demo['pos']]), axis=0), axis=1).sum()
    assert path_m > 0.3, path_m
    assert demo['rewards'][-1] == 1.0
    assert demo['scale']['max_delta_pos_m'] == exporter.MAX_DELTA_POS_M
    assert demo['scale']['max_delta_rot_rad'] == exporter.MAX_DELTA_ROT_RAD


def test_actions_replayed_through_the_osc_reproduce_the_recorded_path(replay_exe: Path, demo: dict) -> None:
    s = demo['scale']
    out = replay(replay_exe, demo, s['max_delta_pos_m'], s['max_delta_rot_rad'])
    assert out['ee_pos'].shape == demo['pos'].shape
    pos_err = np.linalg.norm(out['ee_pos'] - demo['pos'], axis=1)
    ang_err = angle_between(out['ee_quat'], demo['quat'])
    assert pos_err.max() < POS_TOL_M, f'worst {pos_err.max():.4f} m at step {pos_err.argmax()}'
    assert ang_err.max() < ANG_TOL_RAD, f'worst {ang_err.max():.4f} rad at step {ang_err.argmax()}'
    # The replayed gripper grasps the nut and the replayed path puts it on the peg.
    assert out['success'], out['holding']


def test_a_wrong_position_scale_does_not_reproduce_the_path(replay_exe: Path, demo: dict) -> None:
    # The check can fail: actions unscaled 5 % short leave the path and the nut off the peg.
    s = demo['scale']
    out = replay(replay_exe, demo, 0.95 * s['max_delta_pos_m'], s['max_delta_rot_rad'])
    pos_err = np.linalg.norm(out['ee_pos'] - demo['pos'], axis=1)
    assert pos_err.max() > 2 * POS_TOL_M, pos_err.max()
    assert not out['success']


def test_a_wrong_rotation_scale_does_not_reproduce_the_orientations(replay_exe: Path, demo: dict) -> None:
    # Rotations unscaled 10 % short turn the hand 0.17 rad less than recorded.
    s = demo['scale']
    out = replay(replay_exe, demo, s['max_delta_pos_m'], 0.9 * s['max_delta_rot_rad'])
    ang_err = angle_between(out['ee_quat'], demo['quat'])
    assert ang_err.max() > 2 * ANG_TOL_RAD, ang_err.max()
