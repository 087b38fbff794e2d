"""``BagWriter``: observations into a ROS 2 bag (MCAP or sqlite3) or a ROS 1 bag.

Written with ``rosbags``' own writers and typestore serialisation (the ``ros`` extra; no ROS
installation). The messages are those :class:`semreg.ros.reader.BagReader` reads, on the same
default topics: colour ``sensor_msgs/Image`` (or ``CompressedImage``), depth registered to it,
``CameraInfo`` with every colour frame, ``nav_msgs/Odometry`` (odom → base_link) and, for a
simulated run, the true pose as ``geometry_msgs/PoseStamped`` in the ``world`` frame.

The bag is written into a hidden temporary path beside the target and renamed into place on
:meth:`BagWriter.close`; an error (or :meth:`BagWriter.abort`) removes it, so a target is
either a whole bag or absent.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import RosError
from semreg.geometry import Intrinsics, check_vec3
from semreg.ros import messages
from semreg.ros.reader import (
    DEPTH_TOPIC,
    GT_TOPIC,
    INFO_TOPIC,
    ODOM_TOPIC,
    RGB_TOPIC,
    require_rosbags,
)

#: Storage of the bag: ROS 2 MCAP (the default of ROS 2 Jazzy), ROS 2 sqlite3, ROS 1.
STORAGES = ("mcap", "sqlite3", "ros1")
COLOR_FORMATS = ("rgb8", "bgr8", "jpeg", "png")
DEPTH_FORMATS = ("32FC1", "16UC1", "16UC1; compressedDepth", "32FC1; compressedDepth")


class BagWriter:
    """Write frames to a new bag at ``path`` (see the module docstring).

    ``intrinsics`` of the colour camera (the depth is registered to it); ``storage`` one of
    :data:`STORAGES`; ``color_format`` (:data:`COLOR_FORMATS`: raw encodings or compressed)
    and ``depth_format`` (:data:`DEPTH_FORMATS`; ``32FC1`` keeps the metres exactly); the
    topics default to the reader's. Use as a context manager; ``path`` must not exist.
    """

    def __init__(
        self,
        path: str | Path,
        intrinsics: Intrinsics,
        *,
        storage: str = "mcap",
        color_format: str = "rgb8",
        depth_format: str = "32FC1",
        rgb_topic: str = RGB_TOPIC,
        depth_topic: str = DEPTH_TOPIC,
        info_topic: str = INFO_TOPIC,
        odom_topic: str = ODOM_TOPIC,
        gt_topic: str = GT_TOPIC,
    ) -> None:
        if storage not in STORAGES:
            raise RosError(f"storage must be one of {STORAGES}, got {storage!r}")
        if color_format not in COLOR_FORMATS:
            raise RosError(f"color_format must be one of {COLOR_FORMATS}, got {color_format!r}")
        if depth_format not in DEPTH_FORMATS:
            raise RosError(f"depth_format must be one of {DEPTH_FORMATS}, got {depth_format!r}")
        dest = Path(path)
        if storage == "ros1" and dest.suffix != ".bag":
            raise RosError(f"a ROS 1 bag's name must end in .bag, got {dest.name}")
        if dest.exists():
            raise RosError(f"{dest} exists; a bag is never overwritten")
        require_rosbags()
        self.path = dest
        self.intrinsics = intrinsics
        self.storage = storage
        self.color_format, self.depth_format = color_format, depth_format
        self.topics = {
            "rgb": rgb_topic,
            "depth": depth_topic,
            "info": info_topic,
            "odom": odom_topic,
            "gt": gt_topic,
        }
        dest.parent.mkdir(parents=True, exist_ok=True)
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
        self._tmp = self._tmpdir / dest.name
        self._writer: Any = None
        self._conns: dict[str, Any] = {}
        self._last_stamp = -1
        self.num_frames = 0
        try:
            self._open()
        except Exception:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            raise

    def _open(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        if self.storage == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            self._store = get_typestore(Stores.ROS1_NOETIC)
            self._writer = Writer1(self._tmp)
            self._serialize = self._store.serialize_ros1
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            self._store = get_typestore(Stores.ROS2_HUMBLE)
            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self._tmp, version=9, storage_plugin=plugin)
            self._serialize = self._store.serialize_cdr
        self._writer.open()
        img = "sensor_msgs/msg/Image"
        cimg = "sensor_msgs/msg/CompressedImage"
        types = {
            "rgb": img if self.color_format in ("rgb8", "bgr8") else cimg,
            "depth": img if self.depth_format in ("32FC1", "16UC1") else cimg,
            "info": "sensor_msgs/msg/CameraInfo",
            "odom": "nav_msgs/msg/Odometry",
            "gt": "geometry_msgs/msg/PoseStamped",
        }
        self._types = types
        for key, msgtype in types.items():
            self._conns[key] = self._writer.add_connection(
                self.topics[key], msgtype, typestore=self._store
            )

    # ----------------------------------------------------------------------------- messages
    def _header(self, stamp: int, frame_id: str) -> Any:
        t = self._store.types
        time = t["builtin_interfaces/msg/Time"](
            sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000
        )
        fields: dict[str, Any] = {"stamp": time, "frame_id": frame_id}
        if self.storage == "ros1":
            fields["seq"] = self.num_frames
        return t["std_msgs/msg/Header"](**fields)

    def _put(self, key: str, stamp: int, msg: Any) -> None:
        self._writer.write(self._conns[key], stamp, self._serialize(msg, self._types[key]))

    def _image(self, key: str, stamp: int, array: NDArray[Any], fmt: str) -> Any:
        t = self._store.types
        header = self._header(stamp, "camera_color_optical_frame")
        if self._types[key].endswith("CompressedImage"):
            return t[self._types[key]](header=header, **messages.compressed_fields(array, fmt))
        return t[self._types[key]](header=header, **messages.image_fields(array, fmt))

    def _camera_info(self, stamp: int) -> Any:
        t = self._store.types
        k = self.intrinsics
        roi = t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        names = ("d", "k", "r", "p") if self.storage != "ros1" else ("D", "K", "R", "P")
        arrays = dict(
            zip(
                names,
                (
                    np.zeros(5),
                    messages.camera_info_k(k),
                    np.eye(3).reshape(-1),
                    messages.camera_info_p(k),
                ),
                strict=True,
            )
        )
        return t["sensor_msgs/msg/CameraInfo"](
            header=self._header(stamp, "camera_color_optical_frame"),
            height=k.height,
            width=k.width,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **arrays,
        )

    def _pose_fields(self, pose: NDArray[np.float64]) -> Any:
        t = self._store.types
        qx, qy, qz, qw = messages.quaternion_from_yaw(float(pose[2]))
        return t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )

    def _odometry(self, stamp: int, pose: NDArray[np.float64]) -> Any:
        t = self._store.types
        cov = np.zeros(36)
        twist = t["geometry_msgs/msg/Twist"](
            linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        )
        return t["nav_msgs/msg/Odometry"](
            header=self._header(stamp, "odom"),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose_fields(pose), covariance=cov
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov.copy()),
        )

    # ------------------------------------------------------------------------------ writing
    def write_frame(
        self,
        stamp: float,
        rgb: ArrayLike,
        depth: ArrayLike,
        odom_pose: ArrayLike,
        gt_pose: ArrayLike | None = None,
    ) -> None:
        """Write one frame at ``stamp`` seconds (> the previous frame's): ``rgb`` (H, W, 3)
        uint8, ``depth`` (H, W[, 1]) float32 metres, ``odom_pose`` (3,) base_link in odom
        (x m, y m, θ rad), ``gt_pose`` (3,) true pose in the world frame (optional)."""
        ns = round(float(stamp) * 1e9)
        if ns <= self._last_stamp or ns < 0:
            raise RosError(f"stamps must increase and be >= 0, got {stamp} s after the last")
        a_rgb = np.asarray(rgb)
        a_depth = np.asarray(depth)
        k = self.intrinsics
        if a_rgb.shape[:2] != (k.height, k.width) or a_depth.shape[:2] != (k.height, k.width):
            raise RosError(
                f"frame of rgb {a_rgb.shape} / depth {a_depth.shape} for a {k.width}x{k.height} "
                "camera"
            )
        odom = check_vec3(odom_pose, "odom_pose", RosError)
        msgs = [
            ("rgb", self._image("rgb", ns, a_rgb, self.color_format)),
            ("depth", self._image("depth", ns, a_depth, self.depth_format)),
            ("info", self._camera_info(ns)),
            ("odom", self._odometry(ns, odom)),
        ]
        if gt_pose is not None:
            gt = check_vec3(gt_pose, "gt_pose", RosError)
            t = self._store.types
            msgs.append(
                (
                    "gt",
                    t["geometry_msgs/msg/PoseStamped"](
                        header=self._header(ns, "world"), pose=self._pose_fields(gt)
                    ),
                )
            )
        for key, msg in msgs:
            self._put(key, ns, msg)
        self._last_stamp = ns
        self.num_frames += 1

    def write_observation(self, obs: dict[str, Any], stamp: float) -> None:
        """Write a simulator observation dict (``rgb``, ``depth``, ``reported_pose`` as the
        odometry pose, ``pose`` as ground truth) at ``stamp`` seconds."""
        self.write_frame(stamp, obs["rgb"], obs["depth"], obs["reported_pose"], obs.get("pose"))

    def close(self) -> Path:
        """Finish the bag and move it into place; returns its path."""
        if self._writer is None:
            raise RosError(f"{self.path}: the bag is already closed")
        try:
            self._writer.close()
            self._writer = None
            if self.path.exists():
                raise RosError(f"{self.path} appeared while writing; the new bag is dropped")
            os.replace(self._tmp, self.path)
        finally:
            self._writer = None
            shutil.rmtree(self._tmpdir, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Drop the bag being written; nothing is left at ``path``."""
        self._writer = None
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
