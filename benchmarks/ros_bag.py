"""ROS bag input: reading throughput, and a recorded episode mapped again through the bag.

Throughput: a synthetic RealSense-like ROS 2 MCAP bag (640 x 480 colour ``rgb8`` and aligned
depth ``16UC1``, 30 Hz, camera info with every frame, wheel odometry at 50 Hz, depth stamps
jittered by up to ±3 ms) of ``--seconds`` seconds is written, then read by
:class:`semreg.ros.BagReader`: the scan (topics, stamps from the raw headers, pairing,
odometry interpolation) and the iteration (decoding every frame to an observation dict) are
timed separately in CPU seconds of this single-threaded process (``time.process_time``, so
waiting for a core on a shared machine does not count). The same for a compressed bag
(``jpeg`` colour, ``16UC1; compressedDepth`` depth).

Agreement: ``semreg sim record``'s episode (house ``--house``, ``--steps`` steps, 128²,
pose graph) is mapped through ``semreg map --bag``'s :func:`semreg.ros.mapping.map_bag`;
reported: the argmax agreement on the direct run's explored cells and the largest
difference between the two mapping trajectories.

Run: ``.venv/bin/python benchmarks/ros_bag.py [--quick] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from semreg._io import atomic_write_json
from semreg.geometry import Intrinsics
from semreg.ros import BagReader
from semreg.ros.reader import DEPTH_TOPIC, INFO_TOPIC, ODOM_TOPIC, RGB_TOPIC

#: A RealSense D435's colour camera at 640 x 480 (non-square pixels, off-centre point).
REALSENSE = Intrinsics(640, 480, 615.3, 615.9, 326.4, 240.8)


def write_realsense_bag(path: Path, seconds: float, compressed: bool, seed: int = 0) -> int:
    """A synthetic bag of ``seconds`` at 30 Hz; returns the colour frames written."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from semreg.ros import messages

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    rng = np.random.default_rng(seed)
    k = REALSENSE
    yy, xx = np.mgrid[0 : k.height, 0 : k.width]
    base = np.stack([xx % 256, yy % 256, (xx + yy) % 256], axis=-1).astype(np.int16)
    floor = (1.2 + 0.004 * yy).astype(np.float32)
    n = round(seconds * 30)

    def header(ns: int, frame: str) -> Any:
        return t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
            frame_id=frame,
        )

    img_t = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        con = {
            "rgb": (w.add_connection(RGB_TOPIC, img_t, typestore=store), img_t),
            "depth": (w.add_connection(DEPTH_TOPIC, img_t, typestore=store), img_t),
            "info": (
                w.add_connection(INFO_TOPIC, "sensor_msgs/msg/CameraInfo", typestore=store),
                "sensor_msgs/msg/CameraInfo",
            ),
            "odom": (
                w.add_connection(ODOM_TOPIC, "nav_msgs/msg/Odometry", typestore=store),
                "nav_msgs/msg/Odometry",
            ),
        }

        def put(key: str, ns: int, msg: Any) -> None:
            c, mt = con[key]
            w.write(c, ns, store.serialize_cdr(msg, mt))

        t0 = 10**9
        v = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=v, angular=v), covariance=np.zeros(36)
        )
        odom_ns = t0 - 10**8
        for i in range(n):
            ns = t0 + i * 10**9 // 30
            while odom_ns <= ns + 10**8 // 3:
                s = (odom_ns - t0) * 1e-9
                q = messages.quaternion_from_yaw(0.2 * s)
                pose = t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=0.3 * s, y=0.0, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                )
                put(
                    "odom",
                    odom_ns,
                    t["nav_msgs/msg/Odometry"](
                        header=header(odom_ns, "odom"),
                        child_frame_id="base_link",
                        pose=t["geometry_msgs/msg/PoseWithCovariance"](
                            pose=pose, covariance=np.zeros(36)
                        ),
                        twist=twist,
                    ),
                )
                odom_ns += 10**9 // 50
            rgb = np.clip(base + rng.integers(-4, 5, base.shape), 0, 255).astype(np.uint8)
            depth = floor + rng.normal(0, 0.01, floor.shape).astype(np.float32)
            d_ns = ns + int(rng.integers(-3, 4)) * 10**6
            if compressed:
                rgb_f = messages.compressed_fields(rgb, "jpeg")
                d_f = messages.compressed_fields(depth, "16UC1; compressedDepth")
            else:
                rgb_f = messages.image_fields(rgb, "rgb8")
                d_f = messages.image_fields(depth, "16UC1")
            put("rgb", ns, t[img_t](header=header(ns, "camera_color_optical_frame"), **rgb_f))
            put("depth", d_ns, t[img_t](header=header(d_ns, "camera_color_optical_frame"), **d_f))
            roi = t["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            )
            put(
                "info",
                ns,
                t["sensor_msgs/msg/CameraInfo"](
                    header=header(ns, "camera_color_optical_frame"),
                    height=k.height,
                    width=k.width,
                    distortion_model="plumb_bob",
                    d=np.zeros(5),
                    k=messages.camera_info_k(k),
                    r=np.eye(3).reshape(-1),
                    p=messages.camera_info_p(k),
                    binning_x=0,
                    binning_y=0,
                    roi=roi,
                ),
            )
    return n


def throughput(seconds: float, compressed: bool, workdir: Path) -> dict[str, Any]:
    """Write and read one synthetic bag; CPU seconds of the scan and the decode."""
    path = workdir / ("compressed" if compressed else "raw")
    w0 = time.perf_counter()
    n = write_realsense_bag(path, seconds, compressed)
    write_s = time.perf_counter() - w0
    size = sum(p.stat().st_size for p in path.iterdir())
    c0 = time.process_time()
    reader = BagReader(path)
    c1 = time.process_time()
    frames = 0
    for obs in reader:
        frames += int(obs["rgb"].shape[0] == REALSENSE.height)
    c2 = time.process_time()
    shutil.rmtree(path)
    assert reader.intrinsics == REALSENSE and frames == len(reader)
    return {
        "bag": "jpeg + compressedDepth" if compressed else "rgb8 + 16UC1",
        "frames": frames,
        "written": n,
        "skipped": reader.skipped,
        "bag_mib": size / 2**20,
        "write_s": write_s,
        "scan_cpu_s": c1 - c0,
        "decode_cpu_s": c2 - c1,
        "frames_per_s": frames / (c2 - c0),
    }


def _compare(direct: Any, bag: Any) -> dict[str, Any]:
    ra, rb = direct.region_map(crop=True), bag.region_map(crop=False)
    rr, cc = np.nonzero(ra.explored)
    rc = rb.frame.world_to_cell(ra.frame.cell_to_world(np.stack([rr, cc], axis=1)))
    inside = rb.frame.contains(rc)
    rc = np.clip(rc, 0, [rb.frame.rows - 1, rb.frame.cols - 1])
    same = inside & (ra.argmax[rr, cc] == rb.argmax[rc[:, 0], rc[:, 1]])
    ea = direct.trajectories.as_arrays()["estimate"]
    eb = bag.trajectories.as_arrays()["estimate"]
    d = np.hypot(*(ea[:, :2] - eb[:, :2]).T)
    return {
        "explored_cells": int(rr.size),
        "argmax_agreement": float(same.mean()),
        "trajectory_max_diff_m": float(d.max()),
        "heading_max_diff_rad": float(np.abs(ea[:, 2] - eb[:, 2]).max()),
        "first_step_over_1e-9_m": int(np.argmax(d > 1e-9)) if (d > 1e-9).any() else -1,
    }


def agreement(house: int, steps: int, image_size: int, noise: str, workdir: Path) -> dict[str, Any]:
    """Record an episode, map its bag, compare with the direct run; and the control: the
    bag mapped with the simulator's own odometry deltas instead of the differenced poses."""
    from evaluation.ros_record import record_episode
    from semreg.online import OnlineRegionMapper
    from semreg.ros.mapping import bag_config, map_bag

    t0 = time.perf_counter()
    rec = record_episode(workdir / f"bag_{noise}", house, steps, image_size=image_size, noise=noise)
    t1 = time.perf_counter()
    res = map_bag(rec.path, workdir / f"map_{noise}")
    t2 = time.perf_counter()
    reader = BagReader(rec.path)
    control = OnlineRegionMapper.from_config(
        bag_config(reader), initial_pose=reader.plan.odom_poses[0]
    )
    rounding = 0.0
    for k, obs in enumerate(reader):
        rounding = max(rounding, float(np.abs(obs["odometry"] - rec.odometry[k]).max()))
        control.step({**obs, "odometry": rec.odometry[k]})
    direct = rec.episode.mapper
    return {
        "house": house,
        "steps": int(rec.frames),
        "noise": noise,
        "image_size": image_size,
        "bag": _compare(direct, res.mapper),
        "exact_odometry": _compare(direct, control),
        "odometry_rounding_max": rounding,
        "record_s": t1 - t0,
        "map_bag_s": t2 - t1,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 5 s bag and a 60-step episode")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--house", type=int, default=1007)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--noise", nargs="+", default=["none", "actuation_only"])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--no-throughput", action="store_true", help="only the agreement runs")
    args = ap.parse_args(argv)
    seconds, steps = (5.0, 60) if args.quick else (args.seconds, args.steps)
    import torch

    torch.set_num_threads(1)
    out: dict[str, Any] = {"throughput": [], "agreement": []}
    with tempfile.TemporaryDirectory(prefix="semreg_ros_bench_") as tmp:
        work = Path(tmp)
        for compressed in () if args.no_throughput else (False, True):
            r = throughput(seconds, compressed, work)
            out["throughput"].append(r)
            print(
                f"{r['bag']:<24} {r['frames']} frames ({r['bag_mib']:.0f} MiB): scan "
                f"{r['scan_cpu_s']:.2f} s, decode {r['decode_cpu_s']:.2f} s CPU -> "
                f"{r['frames_per_s']:.0f} frames/s (one core)"
            )
        for noise in args.noise:
            a = agreement(args.house, steps, 128, noise, work)
            out["agreement"].append(a)
            for kind in ("bag", "exact_odometry"):
                c = a[kind]
                print(
                    f"house {a['house']} {a['steps']} steps noise {noise} {kind}: argmax "
                    f"agreement {c['argmax_agreement']:.4f} on {c['explored_cells']} cells, "
                    f"trajectory max diff {c['trajectory_max_diff_m']:.2e} m / "
                    f"{c['heading_max_diff_rad']:.2e} rad (first step over 1e-9 m: "
                    f"{c['first_step_over_1e-9_m']})"
                )
            print(f"odometry rounding through the messages: {a['odometry_rounding_max']:.1e}")
    if args.json:
        atomic_write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
