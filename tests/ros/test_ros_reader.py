"""BagReader on ROS 2 MCAP / sqlite3 and ROS 1 bags, and its refusals of bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from ros_helpers import K, RawBag, frames, write_stream

from semreg.errors import BagEncodingError, BagSyncError, BagTopicError, RosError
from semreg.geometry import se2_between, se2_compose
from semreg.ros import BagReader, BagWriter

S = 1_000_000_000


@pytest.mark.parametrize(
    ("storage", "name", "color", "depth"),
    [
        ("mcap", "run", "rgb8", "32FC1"),
        ("sqlite3", "run", "bgr8", "16UC1"),
        ("ros1", "run.bag", "png", "16UC1; compressedDepth"),
        ("mcap", "run", "jpeg", "32FC1; compressedDepth"),
    ],
)
def test_written_bag_reads_back(
    tmp_path: Path, storage: str, name: str, color: str, depth: str
) -> None:
    fr = frames(6)
    with BagWriter(
        tmp_path / name, K, storage=storage, color_format=color, depth_format=depth
    ) as w:
        for i, (rgb, d, pose) in enumerate(fr):
            w.write_frame(2.0 + 0.1 * i, rgb, d, pose, gt_pose=pose + 1.0)
    reader = BagReader(tmp_path / name)
    assert reader.intrinsics == K
    obs = list(reader)
    assert len(obs) == len(reader) == 6
    np.testing.assert_allclose(reader.stamps, 2.0 + 0.1 * np.arange(6), atol=1e-9)
    pose = fr[0][2]
    for o, (rgb, d, p) in zip(obs, fr, strict=True):
        assert o["rgb"].shape == (48, 64, 3) and o["rgb"].dtype == np.uint8
        assert o["depth"].shape == (48, 64, 1) and o["depth"].dtype == np.float32
        if color in ("rgb8", "bgr8", "png"):
            np.testing.assert_array_equal(o["rgb"], rgb)
        if depth == "32FC1":
            np.testing.assert_array_equal(o["depth"], d)
        elif depth.startswith("16UC1"):
            assert np.abs(o["depth"] - d).max() <= 0.5e-3 + 1e-6
        # The odometry composes back to the written odometry poses.
        pose = se2_compose(pose, o["odometry"])
        np.testing.assert_allclose(pose, p, atol=1e-9)
        np.testing.assert_allclose(o["pose"], p + 1.0, atol=1e-9)
    np.testing.assert_array_equal(obs[0]["odometry"], np.zeros(3))


def test_mcap_file_path_and_writer_refuses_existing(tmp_path: Path) -> None:
    fr = frames(2)
    with BagWriter(tmp_path / "b", K) as w:
        for i, (rgb, d, pose) in enumerate(fr):
            w.write_frame(1.0 + i, rgb, d, pose)
    mcap = next((tmp_path / "b").glob("*.mcap"))
    assert len(BagReader(mcap)) == 2
    with pytest.raises(RosError, match="exists"):
        BagWriter(tmp_path / "b", K)


def test_writer_error_leaves_nothing(tmp_path: Path) -> None:
    fr = frames(3)
    with pytest.raises(RosError):
        with BagWriter(tmp_path / "b", K) as w:
            w.write_frame(1.0, *fr[0][:3])
            w.write_frame(0.5, *fr[1][:3])  # stamps must increase
    assert list(tmp_path.iterdir()) == []


def test_jittered_depth_and_odometry_tf(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    n = 12
    fr = frames(n)
    c = (S + np.arange(n) * S // 30).astype(np.int64)
    d = c + rng.integers(-8, 8, n) * 1_000_000
    o = c + 4_000_000  # odometry 4 ms after each frame: interpolated, not copied
    poses = [p for _, _, p in fr]
    write_stream(tmp_path / "b", zip(c, d, o, strict=True), poses, fr, tf=True)
    reader = BagReader(tmp_path / "b", odom_topic="/tf")
    obs = list(reader)
    # The first frame precedes every odometry sample: skipped and counted.
    assert reader.skipped == {"no_depth": 0, "no_odometry": 1}
    assert len(obs) == n - 1
    for k, ob in enumerate(obs, start=1):
        np.testing.assert_array_equal(ob["rgb"], fr[k][0])
        np.testing.assert_array_equal(ob["depth"], fr[k][1])
        # Odometry at the colour stamp lies between the samples around it.
        lo, hi = poses[k - 1], poses[k]
        assert lo[0] - 1e-12 <= ob["odom_pose"][0] <= hi[0] + 1e-12
    with pytest.raises(BagSyncError, match="no odometry"):
        BagReader(tmp_path / "b", odom_topic="/tf", missing_odometry="raise")


def test_missing_topic_lists_the_topics(tmp_path: Path) -> None:
    fr = frames(2)
    with BagWriter(tmp_path / "b", K) as w:
        for i, (rgb, d, pose) in enumerate(fr):
            w.write_frame(1.0 + i, rgb, d, pose)
    with pytest.raises(BagTopicError, match="/camera/color/camera_info") as err:
        BagReader(tmp_path / "b", rgb_topic="/cam/rgb")
    assert "/cam/rgb" in str(err.value) and str(tmp_path / "b") in str(err.value)
    with pytest.raises(BagTopicError, match="message type"):
        BagReader(tmp_path / "b", rgb_topic="/odom")


def test_bad_streams_are_refused(tmp_path: Path) -> None:
    fr = frames(3)
    poses = [p for _, _, p in fr]
    st = [(S + i * S // 10,) * 3 for i in range(3)]
    write_stream(tmp_path / "size", st, poses, fr, depth_shape=(24, 32))
    with pytest.raises(BagSyncError, match="registered"):
        BagReader(tmp_path / "size")
    write_stream(tmp_path / "enc", st, poses, fr, depth_enc="16UC1")
    assert len(BagReader(tmp_path / "enc")) == 3
    # Header stamps out of order although the bag logged the messages in order.
    bag = RawBag(tmp_path / "order")
    for i, c_ns in enumerate([S, 3 * S, 2 * S]):
        bag.image("/camera/color/image_raw", c_ns, fr[i][0], "rgb8", log_ns=(i + 1) * S)
        bag.image("/camera/aligned_depth_to_color/image_raw", (i + 1) * S, fr[i][1], "32FC1")
        bag.info("/camera/color/camera_info", (i + 1) * S)
        bag.odom("/odom", (i + 1) * S, poses[i])
    bag.close()
    with pytest.raises(BagSyncError, match="not increasing") as err:
        BagReader(tmp_path / "order")
    assert "/camera/color/image_raw" in str(err.value)


def test_unsupported_encoding_names_the_topic(tmp_path: Path) -> None:
    from ros_helpers import RawBag

    fr = frames(1)
    bag = RawBag(tmp_path / "b")
    bag.image("/camera/color/image_raw", S, fr[0][0], "rgb8")
    t = bag.t
    msg = t["sensor_msgs/msg/Image"](
        header=bag.header(S),
        height=48,
        width=64,
        encoding="8UC1",
        is_bigendian=0,
        step=64,
        data=np.zeros(48 * 64, np.uint8),
    )
    bag.put("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", S, msg)
    bag.info("/camera/color/camera_info", S)
    bag.odom("/odom", S, np.zeros(3))
    bag.close()
    with pytest.raises(BagEncodingError, match="aligned_depth_to_color"):
        BagReader(tmp_path / "b")


def test_truncated_or_foreign_file_is_a_typed_error(tmp_path: Path) -> None:
    fr = frames(4)
    with BagWriter(tmp_path / "b", K) as w:
        for i, (rgb, d, pose) in enumerate(fr):
            w.write_frame(1.0 + i, rgb, d, pose)
    mcap = next((tmp_path / "b").glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(RosError, match=str(tmp_path / "b")):
        list(BagReader(tmp_path / "b"))
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(RosError):
        BagReader(junk)
    with pytest.raises(RosError, match="does not exist"):
        BagReader(tmp_path / "absent")


def test_odometry_is_the_relative_motion(tmp_path: Path) -> None:
    fr = frames(4)
    with BagWriter(tmp_path / "b", K) as w:
        for i, (rgb, d, pose) in enumerate(fr):
            w.write_frame(1.0 + 0.05 * i, rgb, d, pose)
    obs = list(BagReader(tmp_path / "b"))
    for a, b, o in zip(fr[:-1], fr[1:], obs[1:], strict=True):
        np.testing.assert_allclose(o["odometry"], se2_between(a[2], b[2]), atol=1e-12)
