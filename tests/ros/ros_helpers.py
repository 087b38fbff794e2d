"""Small bags for the reader's tests, written with rosbags' own writer and typestore."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from semreg.geometry import Intrinsics
from semreg.ros import messages

H, W = 48, 64
K = Intrinsics(W, H, 41.0, 47.0, 27.3, 20.6)


def frames(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rgb, depth (H, W, 1) m, odom pose) of ``n`` frames along a gentle arc."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 6.0, (H, W, 1)).astype(np.float32)
        out.append((rgb, depth, np.array([0.1 * i, 0.01 * i * i, 0.05 * i])))
    return out


class RawBag:
    """A ROS 2 MCAP bag with arbitrary messages (stamps in ns, any order)."""

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_HUMBLE)
        self.t = self.store.types
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.conns: dict[str, tuple[Any, str]] = {}

    def header(self, ns: int, frame: str = "camera") -> Any:
        time = self.t["builtin_interfaces/msg/Time"](sec=int(ns) // 10**9, nanosec=int(ns) % 10**9)
        return self.t["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def put(self, topic: str, msgtype: str, ns: int, msg: Any) -> None:
        """Write ``msg`` logged at ``ns`` (the bag's receive time, not its header stamp)."""
        if topic not in self.conns:
            self.conns[topic] = (
                self.writer.add_connection(topic, msgtype, typestore=self.store),
                msgtype,
            )
        con, mt = self.conns[topic]
        self.writer.write(con, int(ns), self.store.serialize_cdr(msg, mt))

    def image(
        self, topic: str, ns: int, array: np.ndarray, enc: str, log_ns: int | None = None
    ) -> None:
        fields = messages.image_fields(array, enc)
        msg = self.t["sensor_msgs/msg/Image"](header=self.header(ns), **fields)
        self.put(topic, "sensor_msgs/msg/Image", ns if log_ns is None else log_ns, msg)

    def info(self, topic: str, ns: int, k: Intrinsics = K) -> None:
        t = self.t
        roi = t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        msg = t["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns),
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
        )
        self.put(topic, "sensor_msgs/msg/CameraInfo", ns, msg)

    def _pose(self, pose: np.ndarray) -> Any:
        t = self.t
        qx, qy, qz, qw = messages.quaternion_from_yaw(float(pose[2]))
        return t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )

    def odom(self, topic: str, ns: int, pose: np.ndarray) -> None:
        t = self.t
        v = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        msg = t["nav_msgs/msg/Odometry"](
            header=self.header(ns, "odom"),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose(pose), covariance=np.zeros(36)
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=v, angular=v), covariance=np.zeros(36)
            ),
        )
        self.put(topic, "nav_msgs/msg/Odometry", ns, msg)

    def tf(self, ns: int, pose: np.ndarray, parent: str = "odom", child: str = "base_link") -> None:
        t = self.t
        qx, qy, qz, qw = messages.quaternion_from_yaw(float(pose[2]))
        tr = t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(pose[0]), y=float(pose[1]), z=0.0),
            rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )
        other = t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, "base_link"), child_frame_id="camera_link", transform=tr
        )
        ts = t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent), child_frame_id=child, transform=tr
        )
        self.put(
            "/tf", "tf2_msgs/msg/TFMessage", ns, t["tf2_msgs/msg/TFMessage"](transforms=[other, ts])
        )

    def close(self) -> None:
        self.writer.close()


def write_stream(
    path: Path,
    stamps: Iterable[tuple[int, int, int]],
    poses: list[np.ndarray],
    imgs: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    depth_enc: str = "32FC1",
    depth_shape: tuple[int, int] | None = None,
    tf: bool = False,
) -> None:
    """A bag of colour/depth/info at (colour ns, depth ns, odom ns) per frame."""
    bag = RawBag(path)
    for i, (c_ns, d_ns, o_ns) in enumerate(stamps):
        rgb, depth, _ = imgs[i]
        if depth_shape is not None:
            depth = np.ones((*depth_shape, 1), np.float32)
        bag.image("/camera/color/image_raw", c_ns, rgb, "rgb8")
        bag.image("/camera/aligned_depth_to_color/image_raw", d_ns, depth, depth_enc)
        bag.info("/camera/color/camera_info", c_ns)
        if tf:
            bag.tf(o_ns, poses[i])
        else:
            bag.odom("/odom", o_ns, poses[i])
    bag.close()
