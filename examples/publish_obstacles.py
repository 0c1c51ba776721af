"""Publish your own sensor's obstacles to swerve: one sphere crossing the arm.

Only eclipse-zenoh and msgpack; the message is docs/obstacle-interface.md's. The
controller listens nowhere, so this listens on ENDPOINT and the controller dials it:

    python examples/publish_obstacles.py [ENDPOINT]   # default tcp/127.0.0.1:7447
    python -m controller --scenario case3 --feed-connect ENDPOINT

A sphere of radius 0.05 m runs along +y at 0.11 m/s, passing case 3's held TCP
with its centre 0.045 m away: unavoided, it hits the wrist. Then it stays put.
"""

import contextlib
import json
import sys
import time

import msgpack
import zenoh

endpoint = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("scouting/multicast/enabled", "false")  # explicit endpoints only
config.insert_json5("listen/endpoints", json.dumps([endpoint]))
START_Y, END_Y, SPEED = -0.4084, 0.1416, 0.11  # base frame [m], [m/s]
with contextlib.suppress(KeyboardInterrupt), zenoh.open(config) as session:
    publisher = session.declare_publisher("swerve/default/obstacles/scene")
    start_ns, seq = time.time_ns(), 0
    while True:
        stamp_ns = time.time_ns()  # when the sensor saw it: wall clock [ns]
        t = (stamp_ns - start_ns) / 1e9
        y = min(START_Y + SPEED * t, END_Y)
        velocity = [0.0, SPEED if y < END_Y else 0.0, 0.0]
        sphere = [1, "sphere", [-0.3744, y, 0.425], [0, 0, 0, 1], [0.05], velocity]
        scene = {"v": 1, "seq": seq, "stamp_ns": stamp_ns, "t": t, "src": "my_sensor"}
        publisher.put(msgpack.packb({**scene, "obs": [sphere]}))  # the whole world
        seq += 1
        time.sleep(0.01)  # about 100 Hz: data older than 0.1 s is stale
