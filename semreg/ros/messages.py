"""Decoding and encoding of the ROS messages semreg reads: images, camera info, odometry, tf.

Pure functions over message objects (any object with the ROS field names: the classes of a
``rosbags`` typestore, or plain stand-ins); nothing here imports ``rosbags``.

Conventions (docs/ros.md):

* colour images decode to (H, W, 3) uint8 RGB; ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` and
  ``CompressedImage`` jpeg/png;
* depth decodes to (H, W) float32 metres, 0 = no return: ``16UC1`` / ``mono16`` millimetres
  (the RealSense driver's), ``32FC1`` metres (NaN and inf become 0), ``CompressedImage`` png
  of 16-bit millimetres and ``compressedDepth`` (16UC1 png, or 32FC1 quantised inverse depth);
* ``CameraInfo``'s K follows ROS (pixel centres at integers); semreg's
  :class:`~semreg.geometry.Intrinsics` puts them at integer + 0.5, so ``cx = K[2] + 0.5``;
* a 2-D pose from ``Odometry`` / ``TransformStamped`` is (x m, y m, yaw rad) in the parent
  frame (odom), yaw from the quaternion.
"""

from __future__ import annotations

import io
import math
import struct
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import BagEncodingError, BagSyncError
from semreg.geometry import Intrinsics

#: Colour encodings of sensor_msgs/Image: channels and whether the order is BGR.
COLOR_ENCODINGS: dict[str, tuple[int, bool]] = {
    "rgb8": (3, False),
    "bgr8": (3, True),
    "rgba8": (4, False),
    "bgra8": (4, True),
}
#: Depth encodings of sensor_msgs/Image: dtype and the factor to metres.
DEPTH_ENCODINGS: dict[str, tuple[str, float]] = {
    "16UC1": ("u2", 1e-3),
    "mono16": ("u2", 1e-3),
    "32FC1": ("f4", 1.0),
}
#: compressed_depth_image_transport's header before the PNG: format enum, depthQuantA, B.
_CDEPTH_HEADER = struct.Struct("<iff")
#: compressed_depth_image_transport's defaults for 32FC1 (depth_quantization, depth_max).
CDEPTH_QUANTIZATION = 100.0
CDEPTH_MAX = 10.0


def stamp_ns(header: Any) -> int:
    """A message header's stamp as integer nanoseconds."""
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _raw_image(msg: Any, dtype: str, channels: int, where: str) -> NDArray[Any]:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dt = np.dtype(dtype).newbyteorder(">" if int(msg.is_bigendian) else "<")
    row = w * channels * dt.itemsize
    data = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if h <= 0 or w <= 0 or step < row or data.size < step * h:
        raise BagSyncError(
            f"{where}: image {w}x{h} with step {step} needs {step * h} bytes, has {data.size}"
        )
    rows = data[: step * h].reshape(h, step)[:, :row]
    # A copy: the message buffer is read-only, and torch wants writable arrays downstream.
    img = rows.copy().view(dt).reshape(h, w, channels)
    return img.astype(dt.newbyteorder("="), copy=False)


def decode_color(msg: Any, where: str = "image") -> NDArray[np.uint8]:
    """A ``sensor_msgs/Image`` or ``CompressedImage`` → (H, W, 3) uint8 RGB.

    ``where`` (e.g. ``"bag.mcap /camera/color/image_raw"``) names the source in errors;
    :class:`BagEncodingError` for an encoding outside :data:`COLOR_ENCODINGS` / jpeg / png.
    """
    if hasattr(msg, "format"):
        return _decode_compressed_color(msg, where)
    enc = str(msg.encoding)
    if enc not in COLOR_ENCODINGS:
        raise BagEncodingError(
            f"{where}: colour encoding {enc!r} is not supported; expected one of "
            f"{sorted(COLOR_ENCODINGS)} or a CompressedImage"
        )
    channels, bgr = COLOR_ENCODINGS[enc]
    img = _raw_image(msg, "u1", channels, where)[..., :3]
    return np.ascontiguousarray(img[..., ::-1] if bgr else img)


def _pil_open(data: bytes, where: str) -> Any:
    from PIL import Image, UnidentifiedImageError

    try:
        im = Image.open(io.BytesIO(data))
        im.load()
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise BagEncodingError(f"{where}: compressed image does not decode: {exc}") from exc
    return im


def _decode_compressed_color(msg: Any, where: str) -> NDArray[np.uint8]:
    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt or not any(k in fmt for k in ("jpeg", "jpg", "png")):
        raise BagEncodingError(
            f"{where}: compressed colour format {msg.format!r} is not supported (jpeg, png)"
        )
    im = _pil_open(bytes(msg.data), where)
    # compressed_image_transport encodes with OpenCV, which writes the JPEG/PNG in RGB order
    # whatever the source encoding said, so PIL's RGB is the colour as seen.
    return np.ascontiguousarray(np.asarray(im.convert("RGB"), dtype=np.uint8))


def decode_depth(msg: Any, where: str = "depth") -> NDArray[np.float32]:
    """A depth ``sensor_msgs/Image`` or ``CompressedImage`` → (H, W) float32 metres, 0 = none.

    :class:`BagEncodingError` for an encoding outside :data:`DEPTH_ENCODINGS`, png or
    compressedDepth.
    """
    if hasattr(msg, "format"):
        out = _decode_compressed_depth(msg, where)
    else:
        enc = str(msg.encoding)
        if enc not in DEPTH_ENCODINGS:
            raise BagEncodingError(
                f"{where}: depth encoding {enc!r} is not supported; expected one of "
                f"{sorted(DEPTH_ENCODINGS)} or a CompressedImage"
            )
        dtype, scale = DEPTH_ENCODINGS[enc]
        raw = _raw_image(msg, dtype, 1, where)[..., 0]
        out = raw.astype(np.float32) * np.float32(scale) if scale != 1.0 else raw
        out = out.astype(np.float32, copy=False)
    bad = ~np.isfinite(out) | (out < 0)
    if bad.any():
        out = np.where(bad, np.float32(0.0), out).astype(np.float32)
    return np.ascontiguousarray(out)


def _decode_compressed_depth(msg: Any, where: str) -> NDArray[np.float32]:
    fmt = str(msg.format)
    low = fmt.lower()
    data = bytes(msg.data)
    if "compresseddepth" in low:
        if "rvl" in low:
            raise BagEncodingError(f"{where}: compressedDepth rvl is not supported (png only)")
        if len(data) <= _CDEPTH_HEADER.size:
            raise BagEncodingError(f"{where}: compressedDepth message of {len(data)} bytes")
        _, quant_a, quant_b = _CDEPTH_HEADER.unpack_from(data)
        raw = np.asarray(_pil_open(data[_CDEPTH_HEADER.size :], where), dtype=np.uint16)
        if low.startswith("32fc1"):
            v = raw.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.float32(quant_a) / (v - np.float32(quant_b))
            return np.where(raw > 0, d, 0.0).astype(np.float32)
        if low.startswith("16uc1") or low.startswith("mono16"):
            return raw.astype(np.float32) * np.float32(1e-3)
        raise BagEncodingError(f"{where}: compressedDepth of {fmt!r} (16UC1 or 32FC1 expected)")
    if "png" in low:
        raw = np.asarray(_pil_open(data, where))
        if raw.dtype not in (np.uint16, np.int32) or raw.ndim != 2:
            raise BagEncodingError(f"{where}: png depth must be 16-bit mono, got {raw.dtype}")
        return raw.astype(np.float32) * np.float32(1e-3)
    raise BagEncodingError(
        f"{where}: compressed depth format {fmt!r} is not supported (compressedDepth, png)"
    )


# --------------------------------------------------------------------------------- encoding
def image_fields(array: NDArray[Any], encoding: str) -> dict[str, Any]:
    """The ``sensor_msgs/Image`` fields (height, width, encoding, is_bigendian, step, data)
    of an (H, W, 3) uint8 RGB image (``rgb8`` / ``bgr8``) or an (H, W) float32 metres depth
    (``32FC1``, or ``16UC1`` millimetres, rounded and clipped to 65.535 m)."""
    a = np.asarray(array)
    if encoding in ("rgb8", "bgr8"):
        if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
            raise BagEncodingError(f"{encoding} needs (H, W, 3) uint8, got {a.shape} {a.dtype}")
        raw = a[..., ::-1] if encoding == "bgr8" else a
    elif encoding == "32FC1":
        raw = _depth2d(a).astype("<f4")
    elif encoding == "16UC1":
        raw = np.clip(np.rint(_depth2d(a) * 1000.0), 0, 65535).astype("<u2")
    else:
        raise BagEncodingError(f"cannot encode {encoding!r} (rgb8, bgr8, 32FC1, 16UC1)")
    raw = np.ascontiguousarray(raw)
    h, w = raw.shape[:2]
    return {
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": raw.strides[0],
        "data": raw.reshape(-1).view(np.uint8),
    }


def _depth2d(a: NDArray[Any]) -> NDArray[np.float32]:
    d = a[..., 0] if a.ndim == 3 and a.shape[2] == 1 else a
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
        raise BagEncodingError(f"depth must be (H, W[, 1]) float metres, got {a.shape} {a.dtype}")
    return d.astype(np.float32)


def compressed_fields(array: NDArray[Any], fmt: str) -> dict[str, Any]:
    """The ``sensor_msgs/CompressedImage`` fields (format, data) of an RGB image (``"jpeg"``,
    ``"png"``) or a depth image in metres (``"16UC1; compressedDepth"`` or
    ``"32FC1; compressedDepth"``, the formats of compressed_depth_image_transport)."""
    from PIL import Image

    buf = io.BytesIO()
    low = fmt.lower()
    if low in ("jpeg", "png"):
        a = np.asarray(array)
        if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
            raise BagEncodingError(f"{fmt} needs (H, W, 3) uint8, got {a.shape} {a.dtype}")
        Image.fromarray(a).save(buf, format="JPEG" if low == "jpeg" else "PNG", quality=95)
        return {"format": low, "data": np.frombuffer(buf.getvalue(), np.uint8)}
    d = _depth2d(np.asarray(array))
    if low == "16uc1; compresseddepth":
        raw = np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)
        header = _CDEPTH_HEADER.pack(0, 0.0, 0.0)
    elif low == "32fc1; compresseddepth":
        quant_a = CDEPTH_QUANTIZATION * (CDEPTH_QUANTIZATION + 1.0)
        quant_b = 1.0 - quant_a / CDEPTH_MAX
        with np.errstate(divide="ignore"):
            inv = np.where(d > 0, quant_a / np.maximum(d, 1e-6) + quant_b, 0.0)
        raw = np.clip(np.rint(inv), 0, 65535).astype(np.uint16)
        header = _CDEPTH_HEADER.pack(0, quant_a, quant_b)
    else:
        raise BagEncodingError(f"cannot compress to {fmt!r}")
    Image.fromarray(raw).save(buf, format="PNG")
    data = header + buf.getvalue()
    return {"format": fmt, "data": np.frombuffer(data, np.uint8)}


# ------------------------------------------------------------------------------ camera info
def intrinsics_from_camera_info(msg: Any, where: str = "camera_info") -> Intrinsics:
    """``sensor_msgs/CameraInfo`` → :class:`Intrinsics` (width, height, fx, fy, cx, cy in
    pixels; the principal point moved by +0.5 px to semreg's pixel-centre convention).

    Distortion (``D``) is not applied (the RealSense colour stream's is zero); a
    non-square-pixel K is kept as is. :class:`BagSyncError` for a zero-size or uncalibrated
    (zero focal length) camera.
    """
    k = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=np.float64).reshape(-1)
    w, h = int(msg.width), int(msg.height)
    if k.size != 9 or w <= 0 or h <= 0 or k[0] <= 0 or k[4] <= 0:
        raise BagSyncError(f"{where}: uncalibrated camera (size {w}x{h}, K {k.tolist()})")
    return Intrinsics(w, h, float(k[0]), float(k[4]), float(k[2]) + 0.5, float(k[5]) + 0.5)


def camera_info_k(k: Intrinsics) -> NDArray[np.float64]:
    """The row-major ROS K (9,) of ``k`` (principal point moved by −0.5 px)."""
    return np.array([k.fx, 0.0, k.cx - 0.5, 0.0, k.fy, k.cy - 0.5, 0.0, 0.0, 1.0])


def camera_info_p(k: Intrinsics) -> NDArray[np.float64]:
    """The row-major ROS projection matrix P (12,) of a monocular camera ``k``."""
    return np.array([k.fx, 0.0, k.cx - 0.5, 0.0, 0.0, k.fy, k.cy - 0.5, 0.0, 0.0, 0.0, 1.0, 0.0])


# ------------------------------------------------------------------------------------ poses
def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (radians, about z) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` radians about z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def pose2d_of(position: Any, orientation: Any) -> NDArray[np.float64]:
    """(3,) (x m, y m, yaw rad) of a geometry_msgs position/translation and quaternion."""
    o = orientation
    yaw = yaw_from_quaternion(float(o.x), float(o.y), float(o.z), float(o.w))
    return np.array([float(position.x), float(position.y), yaw])


def odometry_pose(msg: Any) -> NDArray[np.float64]:
    """``nav_msgs/Odometry`` → (3,) pose of ``child_frame_id`` in ``header.frame_id``."""
    return pose2d_of(msg.pose.pose.position, msg.pose.pose.orientation)
