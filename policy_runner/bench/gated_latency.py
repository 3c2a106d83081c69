#!/usr/bin/env python3
"""End-to-end latency of the policy path, observation -> gate twist, from recorded bags.

    python3 policy_runner/bench/gated_latency.py BAG_DIR...

Record a policy run (`tests/harness --mode policy --policy CKPT --record ...`); in each bag's
POLICY segments, every `objects/ground_truth` message is a step the policy runner acts on, and
the gate forwards the runner's twist to `osc_controller/delta_twist_cmds`. The latency of a step
is the recorder's receive time of the first OSC command after the objects message minus the
objects message's receive time (one host, one recorder clock): simulator publish -> runner
(observation, LSTM step, publish) -> gate (safety filter) -> command. Prints a readable line and,
last, one JSON object with p50/p99/max in ms and the number of steps. Reads bags with `rosbags`
(requirements-test.txt); the message types it needs are registered from hitl_tamp_msgs/msg.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

REPO = Path(__file__).resolve().parents[2]


def typestore():
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted((REPO / "hitl_tamp_msgs" / "msg").glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"hitl_tamp_msgs/msg/{f.stem}"))
    store.register(types)
    return store


def steps(bag: Path, store) -> list[float]:
    """Latencies (s) of the policy steps of one bag."""
    out = []
    with AnyReader([bag], default_typestore=store) as reader:
        conns = [c for c in reader.connections
                 if c.topic.endswith(("/segment", "/objects/ground_truth", "/osc_controller/delta_twist_cmds"))]
        in_policy = False
        pending = None  # receive time of the last objects message not yet answered
        for conn, t_ns, raw in reader.messages(connections=conns):
            if conn.topic.endswith("/segment"):
                seg = reader.deserialize(raw, conn.msgtype)
                if seg.kind == 2:  # POLICY
                    in_policy = seg.event == 0  # START
                    pending = None
            elif not in_policy:
                continue
            elif conn.topic.endswith("/objects/ground_truth"):
                pending = t_ns
            elif pending is not None:
                out.append((t_ns - pending) / 1e9)
                pending = None
    return out


def main() -> int:
    bags = [Path(p) for p in sys.argv[1:]]
    if not bags:
        print(__doc__, file=sys.stderr)
        return 2
    store = typestore()
    lat = []
    for b in bags:
        lat += steps(b, store)
    if not lat:
        print("no policy steps in these bags (record a --mode policy run)", file=sys.stderr)
        return 1
    lat.sort()
    q = lambda p: lat[min(len(lat) - 1, round(p * (len(lat) - 1)))] * 1e3
    res = {"steps": len(lat), "bags": len(bags), "p50_ms": q(0.5), "p99_ms": q(0.99), "max_ms": lat[-1] * 1e3}
    print(f"observation -> gate twist over {len(lat)} policy steps in {len(bags)} bags: "
          f"p50 {res['p50_ms']:.1f} ms, p99 {res['p99_ms']:.1f} ms, max {res['max_ms']:.1f} ms")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
