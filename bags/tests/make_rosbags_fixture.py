#!/usr/bin/env python3
"""Write a rosbag2 (version 9, MCAP) bag with rosbags' own writer, for the reader's tests.

Usage: python3 make_rosbags_fixture.py OUT_DIR
The checked-in fixture `fixtures/rosbags_v9` was made with rosbags 0.11.9 by
`python3 bags/tests/make_rosbags_fixture.py bags/tests/fixtures/rosbags_v9`.
Contents (asserted by tests/rosbags_fixture.rs): /joint_states 20 JointState, /ee_pose 10
PoseStamped, /camera/image_raw 4 Image 4x3 rgb8, /chatter 3 String ("hello 0".."hello 2");
log times from 1_700_000_000 s in 10 ms steps; custom_data task=square, operator=scripted.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.stores.ros2_jazzy import (
    builtin_interfaces__msg__Time as Time,
    geometry_msgs__msg__Point as Point,
    geometry_msgs__msg__Pose as Pose,
    geometry_msgs__msg__PoseStamped as PoseStamped,
    geometry_msgs__msg__Quaternion as Quaternion,
    sensor_msgs__msg__Image as Image,
    sensor_msgs__msg__JointState as JointState,
    std_msgs__msg__Header as Header,
    std_msgs__msg__String as String,
)

T0 = 1_700_000_000 * 10**9
STEP = 10_000_000


def header(t: int) -> Header:
    return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id='panda_link0')


SENSOR_QOS = Qos(
    QosHistory.KEEP_LAST,
    5,
    QosReliability.BEST_EFFORT,
    QosDurability.VOLATILE,
    QosTime(0, 0),
    QosTime(0, 0),
    QosLiveliness.AUTOMATIC,
    QosTime(0, 0),
    False,
)


def main(out: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        js = w.add_connection('/joint_states', JointState.__msgtype__, typestore=store)
        pose = w.add_connection('/ee_pose', PoseStamped.__msgtype__, typestore=store)
        img = w.add_connection(
            '/camera/image_raw',
            Image.__msgtype__,
            typestore=store,
            offered_qos_profiles=[SENSOR_QOS],
        )
        chat = w.add_connection('/chatter', String.__msgtype__, typestore=store)
        for i in range(20):
            t = T0 + i * STEP
            msg = JointState(
                header=header(t),
                name=['j1', 'j2'],
                position=np.array([float(i), 0.5]),
                velocity=np.array([], dtype=np.float64),
                effort=np.array([], dtype=np.float64),
            )
            w.write(js, t, store.serialize_cdr(msg, JointState.__msgtype__))
            if i % 2 == 0:
                p = PoseStamped(
                    header=header(t),
                    pose=Pose(
                        position=Point(x=0.1 * i, y=0.0, z=0.5),
                        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                w.write(pose, t, store.serialize_cdr(p, PoseStamped.__msgtype__))
            if i % 5 == 0:
                im = Image(
                    header=header(t),
                    height=3,
                    width=4,
                    encoding='rgb8',
                    is_bigendian=0,
                    step=12,
                    data=np.arange(36, dtype=np.uint8),
                )
                w.write(img, t, store.serialize_cdr(im, Image.__msgtype__))
            if i % 7 == 0:
                s = String(data=f'hello {i // 7}')
                w.write(chat, t, store.serialize_cdr(s, String.__msgtype__))
        w.set_custom_data('task', 'square')
        w.set_custom_data('operator', 'scripted')


if __name__ == '__main__':
    main(Path(sys.argv[1]))
