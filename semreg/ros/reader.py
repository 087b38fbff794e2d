"""``BagReader``: a ROS 1 bag or ROS 2 bag (sqlite3, MCAP) as a stream of semreg observations.

Built on ``rosbags`` (the ``ros`` extra; no ROS installation). Construction scans the bag
once: it checks the topics, reads the camera intrinsics, reads every stamp (from the raw
message headers, without decoding images), pairs depth with colour and interpolates the
odometry at the colour stamps. Iterating then decodes only the frames of that plan and
yields observation dicts that :meth:`semreg.online.OnlineRegionMapper.step` accepts.

Frames: the odometry pose is the base frame (``base_link``) in the odometry frame
(``odom``), read from ``nav_msgs/Odometry`` or from ``tf2_msgs/TFMessage`` (the odom →
base_link transform). Each observation's ``odometry`` is the base-frame motion since the
previous observation (zeros first), ``odom_pose`` the pose itself.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import (
    BagEncodingError,
    BagSyncError,
    BagTopicError,
    MissingExtraError,
    RosError,
    SemregError,
)
from semreg.geometry import Intrinsics, se2_between
from semreg.ros import messages
from semreg.ros.sync import PoseTrack, check_monotonic, pair_nearest

log = logging.getLogger(__name__)

#: Topic defaults: the RealSense ROS driver (aligned depth) and a wheel base's odometry.
RGB_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
ODOM_TOPIC = "/odom"
#: Where ``semreg sim record`` puts the simulator's true pose (geometry_msgs/PoseStamped).
GT_TOPIC = "/ground_truth/pose"

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
ODOM_TYPE = "nav_msgs/msg/Odometry"
TF_TYPE = "tf2_msgs/msg/TFMessage"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"

MISSING_ODOMETRY = ("skip", "raise")


def require_rosbags() -> Any:
    """The ``rosbags`` package, or :class:`MissingExtraError` naming the ``ros`` extra."""
    try:
        import rosbags.highlevel
    except ImportError as exc:
        raise MissingExtraError(
            "reading ROS bags needs the 'ros' extra: pip install 'semreg[ros]' (rosbags)"
        ) from exc
    return rosbags


def _header_stamp(raw: bytes | memoryview, ros2: bool) -> int:
    """Stamp (ns) of a serialised message whose first field is a std_msgs/Header.

    ROS 2 CDR: 4 bytes of encapsulation (byte 1: 1 = little endian), then int32 sec, uint32
    nanosec. ROS 1: uint32 seq, then uint32 sec, uint32 nsec, little endian.
    """
    if ros2:
        endian = "<" if raw[1] == 1 else ">"
        sec, nsec = struct.unpack_from(endian + "iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


@dataclass
class BagPlan:
    """The frames a scan found: colour/depth message indices, stamps (ns), odometry poses
    (N, 3) at the colour stamps, optional ground-truth poses, and why frames were dropped."""

    color_idx: NDArray[np.int64]
    depth_idx: NDArray[np.int64]
    stamps: NDArray[np.int64]
    odom_poses: NDArray[np.float64]
    gt_poses: NDArray[np.float64] | None
    skipped: dict[str, int] = field(default_factory=dict)


class BagReader:
    """Observations from a ROS bag (see the module docstring).

    Args:
        path: a ROS 2 bag folder (or its ``.mcap`` / ``.db3`` file) or a ROS 1 ``.bag``.
        rgb_topic, depth_topic: ``sensor_msgs/Image`` or ``CompressedImage`` topics; the
            depth must be registered to the colour camera (same size, same K).
        info_topic: the colour camera's ``sensor_msgs/CameraInfo``.
        odom_topic: ``nav_msgs/Odometry``, or ``/tf`` (``tf2_msgs/TFMessage``) with the
            ``odom_frame`` → ``base_frame`` transform.
        gt_topic: optional ``geometry_msgs/PoseStamped`` ground truth (a simulated bag's);
            when the bag has it, observations carry ``pose``.
        pair_tolerance_s: largest colour–depth stamp gap of a pair (seconds).
        odom_tolerance_s: largest gap between a colour stamp and the odometry samples
            around it (seconds).
        missing_odometry: ``"skip"`` drops (and counts) frames without odometry within the
            tolerance; ``"raise"`` refuses the bag.

    Raises:
        MissingExtraError: ``rosbags`` is not installed.
        RosError: the file cannot be read (truncated, not a bag); its subclasses
            :class:`BagTopicError` (a topic is missing or of the wrong type; the message lists
            the bag's topics), :class:`BagEncodingError`, :class:`BagSyncError` (stamps out
            of order, sizes that differ, no frame left).
    """

    def __init__(
        self,
        path: str | Path,
        rgb_topic: str = RGB_TOPIC,
        depth_topic: str = DEPTH_TOPIC,
        info_topic: str = INFO_TOPIC,
        odom_topic: str = ODOM_TOPIC,
        *,
        gt_topic: str | None = GT_TOPIC,
        pair_tolerance_s: float = 0.02,
        odom_tolerance_s: float = 0.1,
        missing_odometry: str = "skip",
        odom_frame: str = "odom",
        base_frame: str = "base_link",
    ) -> None:
        if missing_odometry not in MISSING_ODOMETRY:
            raise RosError(f"missing_odometry must be one of {MISSING_ODOMETRY}")
        if not (pair_tolerance_s >= 0 and odom_tolerance_s >= 0):
            raise RosError("tolerances must be non-negative seconds")
        require_rosbags()
        p = Path(path)
        if p.is_file() and p.suffix in (".mcap", ".db3") and (p.parent / "metadata.yaml").exists():
            p = p.parent
        if not p.exists():
            raise RosError(f"bag {p} does not exist")
        self.path = p
        self.rgb_topic, self.depth_topic = rgb_topic, depth_topic
        self.info_topic, self.odom_topic, self.gt_topic = info_topic, odom_topic, gt_topic
        self._pair_tol = round(pair_tolerance_s * 1e9)
        self._odom_tol = round(odom_tolerance_s * 1e9)
        self._missing = missing_odometry
        self._frames = (odom_frame.strip("/"), base_frame.strip("/"))
        self.topics: dict[str, str] = {}
        self.intrinsics: Intrinsics = self._scan_checked()

    # ------------------------------------------------------------------------------- opening
    def _open(self) -> Any:
        rb = require_rosbags()
        from rosbags.typesys import Stores, get_typestore

        is2 = self.path.suffix != ".bag"
        store = get_typestore(Stores.ROS2_HUMBLE if is2 else Stores.ROS1_NOETIC)
        try:
            return rb.highlevel.AnyReader([self.path], default_typestore=store)
        except Exception as exc:
            raise RosError(f"{self.path}: not a readable ROS bag ({exc})") from exc

    def _where(self, topic: str) -> str:
        return f"{self.path} {topic}"

    def _scan_checked(self) -> Intrinsics:
        try:
            return self._scan()
        except SemregError:
            raise
        except Exception as exc:  # rosbags' own reader errors: a truncated or foreign file
            raise RosError(
                f"{self.path}: cannot read the bag ({type(exc).__name__}: {exc})"
            ) from exc

    def _connections(self, reader: Any, topic: str, types: tuple[str, ...]) -> list[Any]:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())) or "none"
            raise BagTopicError(f"{self.path}: no topic {topic!r}; the bag has: {have}")
        bad = [c.msgtype for c in conns if c.msgtype not in types]
        if bad:
            raise BagTopicError(f"{self._where(topic)}: message type {bad[0]} (expected {types})")
        return conns

    # ---------------------------------------------------------------------------------- scan
    def _scan(self) -> Intrinsics:
        with self._open() as reader:
            self._ros2 = bool(reader.is2)
            self.topics = {c.topic: c.msgtype for c in reader.connections}
            rgb = self._connections(reader, self.rgb_topic, IMAGE_TYPES)
            depth = self._connections(reader, self.depth_topic, IMAGE_TYPES)
            info = self._connections(reader, self.info_topic, (INFO_TYPE,))
            odom = self._connections(reader, self.odom_topic, (ODOM_TYPE, TF_TYPE))
            gt = []
            if self.gt_topic is not None and self.gt_topic in self.topics:
                gt = self._connections(reader, self.gt_topic, (POSE_TYPE,))
            k: Intrinsics | None = None
            stamps: dict[str, list[int]] = {"rgb": [], "depth": []}
            odom_st: list[int] = []
            odom_pose: list[NDArray[np.float64]] = []
            gt_st: list[int] = []
            gt_pose: list[NDArray[np.float64]] = []
            first: dict[str, Any] = {}
            groups = (("rgb", rgb), ("depth", depth), ("info", info), ("odom", odom))
            ids = {id(c): name for name, cs in (*groups, ("gt", gt)) for c in cs}
            for con, _, raw in reader.messages(connections=[*rgb, *depth, *info, *odom, *gt]):
                name = ids[id(con)]
                if name in stamps:
                    stamps[name].append(_header_stamp(raw, self._ros2))
                    if name not in first:
                        first[name] = reader.deserialize(raw, con.msgtype)
                elif name == "info":
                    if k is None:
                        msg = reader.deserialize(raw, con.msgtype)
                        k = messages.intrinsics_from_camera_info(msg, self._where(con.topic))
                elif name == "odom":
                    msg = reader.deserialize(raw, con.msgtype)
                    for st, pose in self._odom_samples(msg, con.msgtype):
                        odom_st.append(st)
                        odom_pose.append(pose)
                else:
                    msg = reader.deserialize(raw, con.msgtype)
                    gt_st.append(messages.stamp_ns(msg.header))
                    gt_pose.append(messages.pose2d_of(msg.pose.position, msg.pose.orientation))
        if k is None:
            raise BagTopicError(f"{self._where(self.info_topic)}: no CameraInfo message")
        for name, topic in (("rgb", self.rgb_topic), ("depth", self.depth_topic)):
            if not stamps[name]:
                raise BagTopicError(f"{self._where(topic)}: no messages")
        self._check_first(first, k)
        c_st = np.asarray(stamps["rgb"], np.int64)
        d_st = np.asarray(stamps["depth"], np.int64)
        check_monotonic(c_st, self._where(self.rgb_topic))
        check_monotonic(d_st, self._where(self.depth_topic))
        track = self._track(odom_st, odom_pose, self._where(self.odom_topic))
        ci, di = pair_nearest(c_st, d_st, self._pair_tol)
        skipped = {"no_depth": int(c_st.size - ci.size)}
        poses, ok = track.interpolate(c_st[ci], self._odom_tol)
        if not ok.all():
            if self._missing == "raise":
                i = int(np.nonzero(~ok)[0][0])
                raise BagSyncError(
                    f"{self._where(self.odom_topic)}: {int((~ok).sum())} frame(s) have no "
                    f"odometry within {self._odom_tol * 1e-9:.3f} s (first at "
                    f"{c_st[ci[i]] * 1e-9:.9f} s)"
                )
        skipped["no_odometry"] = int((~ok).sum())
        ci, di, poses = ci[ok], di[ok], poses[ok]
        if ci.size == 0:
            raise BagSyncError(
                f"{self.path}: no frame has depth within {self._pair_tol * 1e-9:.3f} s and "
                f"odometry within {self._odom_tol * 1e-9:.3f} s ({c_st.size} colour frames)"
            )
        gt_poses = None
        if gt_st:
            gt_track = self._track(gt_st, gt_pose, self._where(str(self.gt_topic)))
            gt_poses, gt_ok = gt_track.interpolate(c_st[ci], self._odom_tol)
            if not gt_ok.all():
                gt_poses = None
                log.warning("%s: ground truth does not cover every frame; ignored", self.path)
        self.plan = BagPlan(ci, di, c_st[ci], poses, gt_poses, skipped)
        if any(skipped.values()):
            log.info("%s: skipped frames %s", self.path, skipped)
        return k

    def _check_first(self, first: dict[str, Any], k: Intrinsics) -> None:
        rgb = messages.decode_color(first["rgb"], self._where(self.rgb_topic))
        depth = messages.decode_depth(first["depth"], self._where(self.depth_topic))
        if rgb.shape[:2] != depth.shape:
            raise BagSyncError(
                f"{self.path}: colour {self.rgb_topic} is {rgb.shape[1]}x{rgb.shape[0]} but depth "
                f"{self.depth_topic} is {depth.shape[1]}x{depth.shape[0]}; the depth must be "
                "registered to the colour camera (aligned_depth_to_color)"
            )
        if rgb.shape[:2] != (k.height, k.width):
            raise BagSyncError(
                f"{self._where(self.info_topic)}: camera info is {k.width}x{k.height} but the "
                f"colour images are {rgb.shape[1]}x{rgb.shape[0]}"
            )

    def _odom_samples(self, msg: Any, msgtype: str) -> list[tuple[int, NDArray[np.float64]]]:
        if msgtype == ODOM_TYPE:
            return [(messages.stamp_ns(msg.header), messages.odometry_pose(msg))]
        out = []
        parent, child = self._frames
        for tf in msg.transforms:
            if tf.header.frame_id.strip("/") == parent and tf.child_frame_id.strip("/") == child:
                t = tf.transform
                out.append(
                    (messages.stamp_ns(tf.header), messages.pose2d_of(t.translation, t.rotation))
                )
        return out

    def _track(self, st: list[int], poses: list[NDArray[np.float64]], where: str) -> PoseTrack:
        if not st:
            raise BagSyncError(
                f"{where}: no odometry samples ({self._frames[0]} → {self._frames[1]})"
            )
        s = np.asarray(st, np.int64)
        check_monotonic(s, where)
        return PoseTrack(s, np.stack(poses))

    # ----------------------------------------------------------------------------- iteration
    def __len__(self) -> int:
        """Frames the iteration yields."""
        return int(self.plan.color_idx.size)

    @property
    def skipped(self) -> dict[str, int]:
        """Colour frames left out: ``no_depth`` (none within the pair tolerance) and
        ``no_odometry`` (none within the odometry tolerance)."""
        return dict(self.plan.skipped)

    @property
    def stamps(self) -> NDArray[np.float64]:
        """(N,) colour stamps of the frames, seconds."""
        return self.plan.stamps.astype(np.float64) * 1e-9

    def __iter__(self) -> Iterator[dict[str, Any]]:
        """Observation dicts in stamp order: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W, 1)
        float32 m, ``odometry`` (3,) base-frame motion since the previous frame (zeros
        first), ``odom_pose`` (3,) in the odom frame, ``stamp`` s, ``step``, ``action`` None,
        and ``pose`` (3,) when the bag has ground truth."""
        try:
            yield from self._iterate()
        except SemregError:
            raise
        except Exception as exc:
            raise RosError(
                f"{self.path}: cannot read the bag ({type(exc).__name__}: {exc})"
            ) from exc

    def _iterate(self) -> Iterator[dict[str, Any]]:
        plan = self.plan
        want_rgb = {int(c): n for n, c in enumerate(plan.color_idx)}
        want_depth = {int(d): n for n, d in enumerate(plan.depth_idx)}
        rgb_buf: dict[int, NDArray[np.uint8]] = {}
        depth_buf: dict[int, NDArray[np.float32]] = {}
        counts = {"rgb": 0, "depth": 0}
        nxt = 0
        shape = (self.intrinsics.height, self.intrinsics.width)
        with self._open() as reader:
            rgb = [c for c in reader.connections if c.topic == self.rgb_topic]
            depth = [c for c in reader.connections if c.topic == self.depth_topic]
            rgb_ids = {id(c) for c in rgb}
            for con, _, raw in reader.messages(connections=[*rgb, *depth]):
                is_rgb = id(con) in rgb_ids
                name = "rgb" if is_rgb else "depth"
                i = counts[name]
                counts[name] += 1
                frame = (want_rgb if is_rgb else want_depth).get(i)
                if frame is None:
                    continue
                msg = reader.deserialize(raw, con.msgtype)
                if is_rgb:
                    img = messages.decode_color(msg, self._where(con.topic))
                    got = img.shape[:2]
                    rgb_buf[frame] = img
                else:
                    d = messages.decode_depth(msg, self._where(con.topic))
                    got = d.shape
                    depth_buf[frame] = d
                if got != shape:
                    raise BagSyncError(
                        f"{self._where(con.topic)}: message {i} is {got[1]}x{got[0]}, the "
                        f"camera is {shape[1]}x{shape[0]}"
                    )
                while nxt in rgb_buf and nxt in depth_buf:
                    yield self._observation(nxt, rgb_buf.pop(nxt), depth_buf.pop(nxt))
                    nxt += 1
        if nxt != len(self):
            raise BagSyncError(f"{self.path}: {len(self) - nxt} planned frame(s) were not read")

    def _observation(
        self, n: int, rgb: NDArray[np.uint8], depth: NDArray[np.float32]
    ) -> dict[str, Any]:
        plan = self.plan
        pose = plan.odom_poses[n]
        odometry = np.zeros(3) if n == 0 else se2_between(plan.odom_poses[n - 1], pose)
        obs: dict[str, Any] = {
            "rgb": rgb,
            "depth": depth[..., None],
            "odometry": odometry,
            "odom_pose": pose.copy(),
            "stamp": float(plan.stamps[n]) * 1e-9,
            "step": n,
            "action": None,
        }
        if plan.gt_poses is not None:
            obs["pose"] = plan.gt_poses[n].copy()
        return obs


__all__ = [
    "DEPTH_TOPIC",
    "GT_TOPIC",
    "INFO_TOPIC",
    "ODOM_TOPIC",
    "RGB_TOPIC",
    "BagEncodingError",
    "BagReader",
    "require_rosbags",
]
