"""Image, camera-info and pose messages: every encoding round-trips; bad ones are refused."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from semreg.errors import BagEncodingError, BagSyncError
from semreg.geometry import Intrinsics
from semreg.ros import messages

H, W = 48, 64


def _rgb(seed: int = 0) -> np.ndarray:
    # Smooth colour ramps plus a little noise, so lossy jpeg has something to keep.
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([4 * xx, 5 * yy, 2 * (xx + yy)], axis=-1) % 256
    return np.clip(base + rng.integers(-3, 4, base.shape), 0, 255).astype(np.uint8)


def _depth(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.3, 9.0, (H, W)).astype(np.float32)
    d[rng.random((H, W)) < 0.1] = 0.0  # no returns
    return d


def _msg(**fields: object) -> SimpleNamespace:
    return SimpleNamespace(**fields)


@pytest.mark.parametrize("enc", ["rgb8", "bgr8"])
def test_raw_colour_round_trips_exactly(enc: str) -> None:
    rgb = _rgb()
    out = messages.decode_color(_msg(**messages.image_fields(rgb, enc)))
    np.testing.assert_array_equal(out, rgb)


def test_padded_rows_and_alpha_and_big_endian() -> None:
    rgb = _rgb()
    rgba = np.concatenate([rgb[..., ::-1], np.full((H, W, 1), 7, np.uint8)], axis=-1)
    padded = np.zeros((H, W * 4 + 12), np.uint8)
    padded[:, : W * 4] = rgba.reshape(H, -1)
    msg = _msg(
        height=H,
        width=W,
        encoding="bgra8",
        is_bigendian=0,
        step=W * 4 + 12,
        data=padded.reshape(-1),
    )
    np.testing.assert_array_equal(messages.decode_color(msg), rgb)
    mm = np.arange(H * W, dtype=np.uint16).reshape(H, W)
    msg = _msg(
        height=H,
        width=W,
        encoding="16UC1",
        is_bigendian=1,
        step=2 * W,
        data=np.frombuffer(mm.astype(">u2").tobytes(), np.uint8),
    )
    np.testing.assert_allclose(messages.decode_depth(msg), mm * 1e-3, rtol=1e-6)


def test_depth_encodings_round_trip() -> None:
    d = _depth()
    exact = messages.decode_depth(_msg(**messages.image_fields(d, "32FC1")))
    np.testing.assert_array_equal(exact, d)
    mm = messages.decode_depth(_msg(**messages.image_fields(d, "16UC1")))
    assert np.abs(mm - d).max() <= 0.5e-3 + 1e-6  # millimetre rounding
    np.testing.assert_array_equal(mm == 0, d == 0)


def test_nan_depth_becomes_no_return() -> None:
    d = _depth()
    d[0, :5] = np.nan
    d[1, :5] = np.inf
    out = messages.decode_depth(_msg(**messages.image_fields(d, "32FC1")))
    assert np.all(np.isfinite(out))
    assert np.all(out[:2, :5] == 0)


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_colour_round_trips(fmt: str) -> None:
    rgb = _rgb()
    out = messages.decode_color(_msg(**messages.compressed_fields(rgb, fmt)))
    err = np.abs(out.astype(int) - rgb)
    if fmt == "png":
        assert err.max() == 0
    else:
        assert err.mean() < 4.0


def test_compressed_depth_round_trips() -> None:
    d = _depth()
    mm = messages.decode_depth(_msg(**messages.compressed_fields(d, "16UC1; compressedDepth")))
    assert np.abs(mm - d).max() <= 0.5e-3 + 1e-6
    inv = messages.decode_depth(_msg(**messages.compressed_fields(d, "32FC1; compressedDepth")))
    valid = d > 0
    np.testing.assert_array_equal(inv > 0, valid)
    # Inverse-depth quantisation: the step grows with d^2 / (Q (Q + 1)).
    step = d[valid] ** 2 / (messages.CDEPTH_QUANTIZATION * (messages.CDEPTH_QUANTIZATION + 1))
    assert np.all(np.abs(inv[valid] - d[valid]) <= step)


@pytest.mark.parametrize(
    ("decode", "msg"),
    [
        (
            messages.decode_color,
            _msg(height=H, width=W, encoding="yuv422", is_bigendian=0, step=2 * W, data=b""),
        ),
        (messages.decode_color, _msg(format="bayer", data=b"123")),
        (messages.decode_color, _msg(format="jpeg", data=b"not a jpeg")),
        (
            messages.decode_depth,
            _msg(height=H, width=W, encoding="8UC1", is_bigendian=0, step=W, data=b""),
        ),
        (messages.decode_depth, _msg(format="16UC1; compressedDepth rvl", data=b"0" * 40)),
        (messages.decode_depth, _msg(format="theora", data=b"0" * 40)),
    ],
)
def test_unsupported_encoding_is_refused(decode: Any, msg: SimpleNamespace) -> None:
    with pytest.raises(BagEncodingError):
        decode(msg, "bag.mcap /camera/topic")


def test_truncated_image_data_is_refused() -> None:
    fields = messages.image_fields(_rgb(), "rgb8")
    fields["data"] = fields["data"][:-10]
    with pytest.raises(BagSyncError):
        messages.decode_color(_msg(**fields))


def test_camera_info_moves_the_principal_point_half_a_pixel() -> None:
    k = Intrinsics(W, H, 41.0, 47.0, 27.3, 20.6)
    msg = _msg(width=W, height=H, k=messages.camera_info_k(k))
    assert messages.intrinsics_from_camera_info(msg) == k
    assert msg.k[2] == pytest.approx(26.8)
    with pytest.raises(BagSyncError):
        messages.intrinsics_from_camera_info(_msg(width=W, height=H, k=np.zeros(9)))


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5, math.pi])
def test_yaw_quaternion_round_trip(yaw: float) -> None:
    q = messages.quaternion_from_yaw(yaw)
    assert math.isclose(math.cos(messages.yaw_from_quaternion(*q) - yaw), 1.0, abs_tol=1e-12)
