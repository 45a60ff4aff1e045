#!/usr/bin/env python3
"""Writes the hand-made seed inputs of every fuzz target into corpus/<target>/seed-*.

Valid inputs of each format, so the fuzzer starts from the code paths past the first check:
Track streams (length-delimited TrackRequest messages: a start and frames of a car seen by
the tracker), unary CreateSession and TrackFrame requests, REST JSON bodies (create and frame, rows and packed points), KITTI label lines, calibrations in both key spellings, velodyne records and the
model manifests of models/. Run from anywhere; standard library only.
"""

import base64
import json
import math
import random
import re
import shutil
import struct
from pathlib import Path

FUZZ = Path(__file__).resolve().parent
CORPUS = FUZZ / "corpus"


# --- protobuf wire format (just what TrackRequest needs) -----------------------------------


def varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def key(field: int, wire: int) -> bytes:
    return varint(field << 3 | wire)


def f_varint(field: int, n: int) -> bytes:
    return key(field, 0) + varint(n)


def f_double(field: int, v: float) -> bytes:
    return key(field, 1) + struct.pack("<d", v)


def f_bytes(field: int, b: bytes) -> bytes:
    return key(field, 2) + varint(len(b)) + b


def box3d(x, y, z, l, w, h, yaw) -> bytes:
    return b"".join(f_double(i + 1, v) for i, v in enumerate([x, y, z, l, w, h, yaw]))


def cloud(points, dim: int) -> bytes:
    data = b"".join(struct.pack("<" + "f" * dim, *p[:dim]) for p in points)
    return f_bytes(1, data) + f_varint(2, len(points)) + f_varint(3, dim)


def start(box, points, dim, seed=7, search=None, candidates=None, aggregation=None, scorer=None,
          session_id="car-1", object_class="Car", top_k=4) -> bytes:
    m = f_bytes(1, session_id.encode()) + f_bytes(2, object_class.encode())
    m += f_bytes(3, box3d(*box)) + f_bytes(4, cloud(points, dim)) + f_varint(5, seed)
    m += f_varint(6, top_k)
    if search is not None:
        m += f_bytes(8, search.encode())
    if candidates is not None:
        m += f_varint(9, candidates)
    if aggregation is not None:
        m += f_bytes(10, aggregation.encode())
    if scorer is not None:
        m += f_bytes(11, scorer.encode())
    return f_bytes(1, m)


def frame(seq, points, dim, oracle=None) -> bytes:
    m = f_varint(1, seq) + f_varint(2, seq * 100_000) + f_bytes(3, cloud(points, dim))
    if oracle is not None:
        m += f_bytes(4, box3d(*oracle))
    return f_bytes(2, m)


def target(target_id, box, object_class="Car", seed=None, search=None) -> bytes:
    """A multi-target session's Target: id (1), class (2), box (3), seed (4), search (6)."""
    m = f_bytes(1, target_id.encode()) + f_bytes(2, object_class.encode())
    m += f_bytes(3, box3d(*box))
    if seed is not None:
        m += f_varint(4, seed)
    if search is not None:
        m += f_bytes(6, search.encode())
    return m


def multi_start(points, dim, targets, session_id="street") -> bytes:
    """A Start with targets (13) and multi_target (14)."""
    m = f_bytes(1, session_id.encode()) + f_bytes(4, cloud(points, dim))
    m += b"".join(f_bytes(13, t) for t in targets) + f_varint(14, 1)
    return f_bytes(1, m)


def multi_frame(seq, points, dim, add=(), drop=(), hold=(), oracles=()) -> bytes:
    """A Frame with drop (5), add (6), oracles (7: id, box) and hold (8)."""
    m = f_varint(1, seq) + f_varint(2, seq * 100_000) + f_bytes(3, cloud(points, dim))
    m += b"".join(f_bytes(5, d.encode()) for d in drop)
    m += b"".join(f_bytes(6, t) for t in add)
    m += b"".join(f_bytes(7, f_bytes(1, i.encode()) + f_bytes(2, box3d(*b))) for i, b in oracles)
    m += b"".join(f_bytes(8, h.encode()) for h in hold)
    return f_bytes(2, m)


def end() -> bytes:
    return f_bytes(3, b"")


def delimited(messages) -> bytes:
    return b"".join(varint(len(m)) + m for m in messages)


def car_points(box, n, rng):
    """Points on the sides of a box (x, y, z, l, w, h, yaw), plus some ground clutter."""
    x, y, z, l, w, h, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    pts = []
    for _ in range(n):
        u, v, t = rng.uniform(-0.5, 0.5), rng.choice([-0.5, 0.5]), rng.uniform(-0.5, 0.5)
        if rng.random() < 0.5:
            u, v = v, u
        lx, ly, lz = u * l, v * w, t * h
        pts.append([x + c * lx - s * ly, y + s * lx + c * ly, z + lz, rng.uniform(0, 1)])
    for _ in range(n // 4):
        pts.append([x + rng.uniform(-6, 6), y + rng.uniform(-6, 6), z - h / 2, 0.1])
    return pts


def track_streams():
    rng = random.Random(1)
    car = (10.0, 2.0, -0.9, 3.9, 1.6, 1.5, 0.1)
    moved = [(10.0 + 0.4 * i, 2.0 + 0.05 * i, -0.9, 3.9, 1.6, 1.5, 0.1) for i in range(4)]
    frames = [car_points(b, 48, rng) for b in moved]
    ped = (6.0, -3.0, -1.0, 0.8, 0.7, 1.8, -1.2)
    yield "car-kalman", delimited(
        [start(car, frames[0], 4)] + [frame(i, frames[i], 4) for i in (1, 2, 3)] + [end()]
    )
    yield "car-dim3-exhaustive", delimited(
        [start(car, frames[0], 3, search="exhaustive", candidates=8, aggregation="first")]
        + [frame(1, frames[1], 3), frame(2, frames[2], 3)]
    )
    yield "car-particle-oracle", delimited(
        [start(car, frames[0], 4, search="particle", candidates=12,
               aggregation="first-and-previous", scorer="chamfer", seed=3)]
        + [frame(1, frames[1], 4, oracle=moved[1]), frame(2, frames[2], 4)]
    )
    yield "pedestrian-previous", delimited(
        [start(ped, car_points(ped, 24, rng), 4, aggregation="previous",
               object_class="Pedestrian", session_id="")]
        + [frame(1, car_points(ped, 24, rng), 4)]
    )
    yield "learned-needs-models", delimited(
        [start(car, frames[0], 4, search="rpn", scorer="siamese")] + [frame(1, frames[1], 4)]
    )
    yield "frame-without-start", delimited([frame(1, frames[1], 4), end()])
    yield "multi-target-changes", delimited(
        [multi_start(frames[0], 4, [target("a", car, seed=1), target("p", ped, "Pedestrian")])]
        + [multi_frame(1, frames[1], 4, add=[target("b", moved[1], search="particle")],
                       drop=["p"], oracles=[("a", moved[1])]),
           multi_frame(2, frames[2], 4, hold=["b"], drop=["nobody"]),
           frame(3, frames[3], 4, oracle=moved[3]), end()]
    )


def create_requests():
    """CreateSessionRequest: its `start` is field 1, as in TrackRequest, so a start message is
    a whole request."""
    rng = random.Random(5)
    car = (10.0, 2.0, -0.9, 3.9, 1.6, 1.5, 0.1)
    ped = (6.0, -3.0, -1.0, 0.8, 0.7, 1.8, -1.2)
    yield "car-defaults", start(car, car_points(car, 48, rng), 4)
    yield "car-dim3-exhaustive", start(car, car_points(car, 32, rng), 3, search="exhaustive",
                                       candidates=8, aggregation="first")
    yield "pedestrian-particle", start(ped, car_points(ped, 24, rng), 4, search="particle",
                                       candidates=12, scorer="chamfer",
                                       object_class="Pedestrian", session_id="")
    yield "learned-needs-models", start(car, car_points(car, 16, rng), 4, search="rpn",
                                        scorer="siamese")
    yield "no-start", b""
    yield "multi-target", multi_start(car_points(car, 48, rng), 4,
                                      [target("a", car, seed=2), target("b", ped, "Pedestrian")])


def track_frame_requests():
    """TrackFrameRequest: session_id (1), frame (2, as in TrackRequest), top_k (3)."""
    rng = random.Random(7)
    moved = (10.4, 2.05, -0.9, 3.9, 1.6, 1.5, 0.1)
    pts = car_points(moved, 48, rng)
    sid = f_bytes(1, b"car-1")
    yield "car", sid + frame(1, pts, 4)
    yield "car-dim3-top-k", sid + frame(2, pts, 3) + f_varint(3, 4)
    yield "car-oracle", sid + frame(3, pts, 4, oracle=moved)
    yield "no-frame", sid
    yield "no-session-id", frame(1, pts, 4)


# --- REST JSON bodies -------------------------------------------------------------------------


def rest_bodies():
    rng = random.Random(3)
    car = (10.0, 2.0, -0.9, 3.9, 1.6, 1.5, 0.1)
    names = ["x", "y", "z", "l", "w", "h", "yaw"]
    box = {k: v for k, v in zip(names, car)}
    pts = car_points(car, 12, rng)
    rows = [[round(v, 3) for v in p] for p in pts]
    packed = base64.b64encode(b"".join(struct.pack("<4f", *p) for p in pts)).decode()
    packed3 = base64.b64encode(b"".join(struct.pack("<3f", *p[:3]) for p in pts)).decode()
    yield "create-rows", json.dumps({
        "session_id": "car-1", "object_class": "Car", "init_box": box, "init_points": rows,
        "seed": 7, "top_k": 4,
    })
    yield "create-packed-overrides", json.dumps({
        "object_class": "Pedestrian", "init_box": box,
        "init_points": {"data": packed, "num_points": len(pts), "point_dim": 4},
        "search": "exhaustive", "candidates": 8, "aggregation": "first-and-previous",
        "scorer": "chamfer",
    })
    yield "create-learned", json.dumps({
        "init_box": box, "init_points": [r[:3] for r in rows], "search": "rpn",
        "scorer": "siamese", "candidates": 2000,
    })
    yield "frame-rows", json.dumps({"seq": 1, "timestamp_us": 100000, "points": rows})
    yield "create-multi-target", json.dumps({
        "session_id": "street", "init_points": rows, "top_k": 2,
        "targets": [{"target_id": "a", "object_class": "Car", "init_box": box, "seed": 3},
                    {"target_id": "b", "init_box": box, "search": "particle"}],
    })
    yield "frame-target-changes", json.dumps({
        "seq": 3, "points": rows, "drop_targets": ["a"], "hold_targets": ["b"],
        "add_targets": [{"target_id": "c", "init_box": box}],
        "target_oracles": [{"target_id": "b", "oracle_box": box}],
    })
    yield "frame-packed3", json.dumps({
        "seq": 2, "points": {"data": packed3, "num_points": len(pts), "point_dim": 3},
        "top_k": 2,
    })


# --- KITTI text and binary files -------------------------------------------------------------

VAN = ("0 0 Van 0 0 -1.793451 296.744956 161.752147 455.226042 292.372804 2.000000 1.823255 "
       "4.433886 -4.552284 1.858523 13.410495 -2.115488")
DONT_CARE = ("0 -1 DontCare -1 -1 -10.000000 375.290000 175.410000 399.460000 221.840000 "
             "-1000.000000 -1000.000000 -1000.000000 -10.000000 -1.000000 -1.000000 -1.000000")
CYCLIST = ("3 2 Cyclist 1 2 1.570000 600.000000 170.000000 640.000000 250.000000 1.700000 "
           "0.600000 1.800000 2.000000 1.600000 20.000000 1.500000")


def label_files():
    yield "tracking", "\n".join([VAN, DONT_CARE, CYCLIST]) + "\n"
    yield "results-with-score", "\n".join([VAN + " 0.875000", CYCLIST + " 0.5"]) + "\n"
    detection = " ".join(VAN.split()[2:])
    yield "detection", "\n".join([detection, " ".join(DONT_CARE.split()[2:]), ""]) + "\n"
    yield "detection-with-score", detection + " 0.9\n\n"


def exp12(v: float) -> str:
    return f"{v:.12e}"


CALIB_KEYS = {
    "P0": [721.5377, 0, 609.5593, 0, 0, 721.5377, 172.854, 0, 0, 0, 1, 0],
    "P1": [721.5377, 0, 609.5593, -387.5744, 0, 721.5377, 172.854, 0, 0, 0, 1, 0],
    "P2": [721.5377, 0, 609.5593, 44.85728, 0, 721.5377, 172.854, 0.2163791, 0, 0, 1, 0.002745884],
    "P3": [721.5377, 0, 609.5593, -339.5242, 0, 721.5377, 172.854, 2.199936, 0, 0, 1, 0.002729905],
    "R_rect": [0.9999239, 0.00983776, -0.007445048, -0.009869795, 0.9999421, -0.004278459,
               0.007402527, 0.004351614, 0.9999631],
    "Tr_velo_cam": [0.007533745, -0.9999714, -0.000616602, -0.004069766, 0.01480249, 0.0007280733,
                    -0.9998902, -0.07631618, 0.9998621, 0.007523790, 0.01480755, -0.2717806],
    "Tr_imu_velo": [0.9999976, 0.0007553071, -0.002035826, -0.8086759, -0.0007854027, 0.9998898,
                    -0.01482298, 0.3195559, 0.002024406, 0.01482454, 0.9998881, -0.7997231],
}


def calib_files():
    lines = []
    for k, v in CALIB_KEYS.items():
        name = k + ":" if k.startswith("P") else k
        lines.append(f"{name} {' '.join(exp12(x) for x in v)}  ")
    yield "tracking", "\n".join(lines) + "\n"
    detection = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam",
                 "Tr_imu_velo": "Tr_imu_to_velo"}
    lines = [f"{detection.get(k, k)}: {' '.join(repr(float(x)) for x in v)}"
             for k, v in CALIB_KEYS.items()]
    yield "detection", "\n".join(lines) + "\n"
    minimal = [f"{k} {' '.join(str(x) for x in CALIB_KEYS[k])}" for k in
               ("P2", "R_rect", "Tr_velo_cam")]
    yield "minimal", "\n".join(minimal) + "\n"


def velodyne_files():
    rng = random.Random(2)
    yield "one-point", struct.pack("<4f", 1.0, -2.0, 0.5, 0.25)
    pts = car_points((12.0, -1.0, -0.8, 4.0, 1.7, 1.5, 0.3), 24, rng)
    yield "car", b"".join(struct.pack("<4f", *p) for p in pts)
    yield "empty", b""


def manifest_seed(path: Path) -> bytes:
    """A model manifest with the training machine's absolute paths (provenance only, never
    read by the server) made relative."""
    return relative_paths(path.read_bytes())


def relative_paths(text: bytes) -> bytes:
    """`"/work/runs/x.pt"` → `"runs/x.pt"`, `"/tmp/x.pt"` → `"tmp/x.pt"`."""
    return re.sub(rb'"/(?:work/)?', b'"', text)


def write(target: str, name: str, data) -> None:
    d = CORPUS / target
    d.mkdir(parents=True, exist_ok=True)
    (d / f"seed-{name}").write_bytes(data.encode() if isinstance(data, str) else data)


def main() -> None:
    for name, data in track_streams():
        write("track_request", name, data)
    for name, body in rest_bodies():
        write("rest_body", name, body)
    for name, data in create_requests():
        write("create_session_request", name, data)
    for name, data in track_frame_requests():
        write("track_frame_request", name, data)
    for name, text in label_files():
        write("kitti_label", name, text)
    for name, text in calib_files():
        write("kitti_calib", name, text)
    for name, data in velodyne_files():
        write("kitti_velodyne", name, data)
    models = FUZZ.parent / "models"
    # One model set per class (models/<Class>/).
    for m in sorted(models.glob("*/manifest.json")):
        write("model_manifest", f"models-{m.parent.name}", manifest_seed(m))
    for m in sorted((models / "ablation").glob("*/manifest.json")):
        write("model_manifest", f"ablation-{m.parent.name}", manifest_seed(m))
    shutil.rmtree(FUZZ / "__pycache__", ignore_errors=True)


if __name__ == "__main__":
    main()
