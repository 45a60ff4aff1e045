"""Tracks one object of a KITTI tracking directory with a running `bevtrack serve`.

python track_kitti.py DATA SCENE TRACK_ID [--server localhost:50051] [--api-key KEY]
"""

import argparse

from bevtrack_client import Client
from bevtrack_client.kitti import load_scan, load_tracklet

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("data")
p.add_argument("scene", type=int)
p.add_argument("track_id", type=int)
p.add_argument("--server", default="localhost:50051")
p.add_argument("--api-key")
a = p.parse_args()
t = load_tracklet(a.data, a.scene, a.track_id)
with Client(a.server, api_key=a.api_key) as client:
    with client.session(t.boxes[0], load_scan(a.data, a.scene, t.frames[0]), t.object_class) as s:
        for frame, gt in zip(t.frames[1:], t.boxes[1:], strict=True):
            r = s.track(load_scan(a.data, a.scene, frame), timestamp_us=frame * 100_000)
            print(
                f"frame {frame:4d}  x {r.box.x:7.2f}  y {r.box.y:7.2f}  yaw {r.box.yaw:5.2f}  "
                f"score {r.score:6.3f}  off GT {r.box.distance(gt):4.2f} m  "
                f"{r.timing.total_us / 1e3:5.1f} ms"
            )
