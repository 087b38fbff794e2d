"""``semreg map --bag``: map a recorded ROS bag with the online pipeline and write its outputs.

:func:`map_bag` reads the bag (:class:`~semreg.ros.reader.BagReader`, which validates the
whole bag before anything is created), builds the camera section from the bag's
``CameraInfo`` and the mount given here, anchors the map frame at the first odometry pose
(the map frame is the odom frame) and steps the mapper over every frame. The outputs are those
of a simulated run less the ground-truth metrics:

* ``region_map.png`` (label colours, legend), ``uncertainty_map.png``, ``trajectory_map.png``;
* ``map.semreg`` (the run file), ``map_ros.pgm`` + ``map_ros.yaml`` (map_server);
* ``trajectory_estimate.tum`` and, for a simulated bag, ``trajectory_ground_truth.tum``
  (stamps of the bag);
* ``map.json`` (frames, skipped frames, timings, pose errors when the bag has ground truth),
  ``config.json`` (the online config used) and the ``run.json`` manifest.

The configuration is the library's online default (:class:`~semreg.online.OnlineConfig`,
the one a simulated run uses) with only the camera taken from the bag: every strategy left
unnamed here stays the default's, and the map has no size (it grows with the path), so a
recorded episode maps to the same map as the direct run.

Nothing is written before the last frame is mapped: a bad frame half-way leaves the folder as
it was (a folder this call created is removed again).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from semreg._io import atomic_write_json
from semreg.errors import ConfigError
from semreg.ros.reader import DEPTH_TOPIC, INFO_TOPIC, ODOM_TOPIC, RGB_TOPIC, BagReader

MANIFEST = "run.json"


@dataclass
class BagMapResult:
    """What :func:`map_bag` wrote: ``files``, the ``summary`` (also in ``map.json``), the
    live ``mapper`` and the wall time (s)."""

    files: list[Path]
    summary: dict[str, Any]
    wall_time_s: float
    mapper: Any = field(default=None, repr=False)


def bag_config(
    reader: BagReader,
    *,
    fusion: str | None = None,
    localization: str | None = None,
    ego: str | None = None,
    camera_height: float = 1.25,
    camera_pitch_deg: float = 0.0,
    map_size: int | None = None,
    online: Any = None,
) -> Any:
    """The :class:`~semreg.online.OnlineConfig` of a bag run: ``online`` (default the
    library's) with the camera from the bag's intrinsics and the given mount.

    ``fusion`` / ``localization`` / ``ego`` name strategies to use instead of ``online``'s
    (None keeps them: no second set of defaults that could drift from the direct run's);
    ``map_size`` gives the map a fixed view frame of that many cells centred on the first
    odometry pose (on the 5 cm lattice); None (default) keeps ``online``'s map section, a
    map that grows with the path like a simulated run's.
    """
    from semreg.online.config import OnlineConfig

    base = online if online is not None else OnlineConfig()
    k = reader.intrinsics
    sections: dict[str, dict[str, Any]] = {"map": {}}
    if fusion is not None:
        sections["map"]["fusion"] = fusion
    if localization is not None:
        sections["localization"] = {"mode": localization}
    if ego is not None:
        sections["ego"] = {"kind": ego}
    if map_size is not None:
        res = base.map.resolution
        start = reader.plan.odom_poses[0]
        center = (float(np.round(start[0] / res) * res), float(np.round(start[1] / res) * res))
        sections["map"].update(size=map_size, center=center)
    return base.updated(
        camera={
            "width": k.width,
            "height": k.height,
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "camera_height": camera_height,
            "camera_pitch_deg": camera_pitch_deg,
        },
        **sections,
    )


def map_bag(
    bag: str | Path,
    out_dir: str | Path,
    *,
    rgb_topic: str = RGB_TOPIC,
    depth_topic: str = DEPTH_TOPIC,
    info_topic: str = INFO_TOPIC,
    odom_topic: str = ODOM_TOPIC,
    missing_odometry: str = "skip",
    fusion: str | None = None,
    localization: str | None = None,
    ego: str | None = None,
    camera_height: float = 1.25,
    camera_pitch_deg: float = 0.0,
    map_size: int | None = None,
    max_frames: int | None = None,
    online: Any = None,
    classifier: Any = None,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
    rerun: str | Path | None = None,
    threads: int | None = 1,
) -> BagMapResult:
    """Map ``bag`` into ``out_dir`` (see the module docstring).

    Topics as :class:`BagReader`; ``missing_odometry`` ``"skip"`` (count) or ``"raise"``;
    ``fusion`` / ``localization`` / ``ego`` name the strategies (None: the online config's,
    as in a simulated run); ``camera_height`` (m) and ``camera_pitch_deg`` (positive down)
    the camera mount; ``map_size`` a fixed view frame (cells per side; None: the map grows);
    ``max_frames`` maps only the first frames; ``progress(done, total)`` after each frame;
    ``rerun`` a ``.rrd`` path or ``"spawn"`` to log every step (the ``rerun`` extra).

    Raises :class:`~semreg.errors.RosError` for a bad bag and
    :class:`~semreg.errors.PipelineError` for a used output folder, before writing.
    """
    from semreg.online.mapper import OnlineRegionMapper
    from semreg.online.run_dir import prepare_out_dir, torch_threads
    from semreg.viz.rerun_log import check_rerun_target

    t0 = time.perf_counter()
    if max_frames is not None and max_frames < 1:
        raise ConfigError(f"max_frames must be >= 1, got {max_frames}")
    reader = BagReader(
        bag,
        rgb_topic=rgb_topic,
        depth_topic=depth_topic,
        info_topic=info_topic,
        odom_topic=odom_topic,
        missing_odometry=missing_odometry,
    )
    config = bag_config(
        reader,
        fusion=fusion,
        localization=localization,
        ego=ego,
        camera_height=camera_height,
        camera_pitch_deg=camera_pitch_deg,
        map_size=map_size,
        online=online,
    )
    if config.localization.mode.value == "ground_truth" and reader.plan.gt_poses is None:
        raise ConfigError(f"{reader.path} has no ground truth; choose another --localization")
    if rerun is not None:
        check_rerun_target(rerun)
    d = Path(out_dir)
    created = not d.exists()
    prepare_out_dir(d, overwrite)
    total = len(reader) if max_frames is None else min(len(reader), max_frames)
    logger = None
    try:
        if rerun is not None:
            from semreg.viz.rerun_log import RerunLogger

            logger = RerunLogger(rerun, name=f"semreg map {reader.path.name}")
        with torch_threads(threads):
            mapper = OnlineRegionMapper.from_config(
                config, classifier=classifier, initial_pose=reader.plan.odom_poses[0]
            )
            for n, obs in enumerate(reader):
                if n >= total:
                    break
                state = mapper.step(obs)
                if logger is not None:
                    logger.log_step(obs, state, mapper)
                if progress is not None:
                    progress(n + 1, total)
        if logger is not None:
            logger.close(mapper)
    except BaseException:
        # A failed run leaves the folder as it was: no partial recording, no new folder.
        if logger is not None and logger.path is not None:
            logger.rec.disconnect()
            logger.path.unlink(missing_ok=True)
        if created and d.is_dir() and not any(d.iterdir()):
            d.rmdir()
        raise
    extra = [logger.path] if logger is not None and logger.path is not None else []
    files, summary = _write_outputs(
        mapper, reader, d, total, time.perf_counter() - t0, [p for p in extra if p.parent == d]
    )
    return BagMapResult(
        files=files, summary=summary, wall_time_s=time.perf_counter() - t0, mapper=mapper
    )


def _write_outputs(
    mapper: Any, reader: BagReader, d: Path, frames: int, wall: float, extra: list[Path]
) -> tuple[list[Path], dict[str, Any]]:
    from localization.trajectory import write_tum
    from semreg.maps.io import export_region_png, export_ros_map
    from semreg.viz import report

    rmap = mapper.region_map()
    trajectories = mapper.trajectories.as_arrays()
    stamps = reader.stamps[:frames]
    title = f"{reader.path.name} · {mapper.mode.value} · {mapper.config.map.fusion.value}"
    files = [
        export_region_png(mapper.global_map, d / "region_map.png"),
        report.save_uncertainty(rmap, d / "uncertainty_map.png", None, title),
        report.save_trajectories(trajectories, d / "trajectory_map.png", None, None, title),
    ]
    files.extend(export_ros_map(mapper.global_map, d / "map_ros"))
    files.append(mapper.save(d / "map.semreg"))
    for name in ("estimate", "ground_truth"):
        if name in trajectories:
            write_tum(d / f"trajectory_{name}.tum", trajectories[name], stamps)
            files.append(d / f"trajectory_{name}.tum")
    summary: dict[str, Any] = {
        "bag": str(reader.path),
        "frames": frames,
        "skipped": reader.skipped,
        "intrinsics": vars(reader.intrinsics),
        "localization": mapper.mode.value,
        "fusion": mapper.config.map.fusion.value,
        "explored_area_m2": float(rmap.explored.sum()) * rmap.frame.resolution**2,
        "events": [e.to_json() for e in mapper.events],
        "ms_per_step": {k: 1e3 * v / max(frames, 1) for k, v in mapper.timings.items()},
    }
    if "ground_truth" in trajectories:
        from localization.trajectory import pose_error_metrics

        summary["pose_errors"] = pose_error_metrics(trajectories)
    atomic_write_json(d / "map.json", summary)
    atomic_write_json(d / "config.json", mapper.config.model_dump(mode="json"))
    files.extend([d / "map.json", d / "config.json", *extra])
    atomic_write_json(
        d / MANIFEST,
        {
            "kind": "semreg.map_bag",
            "format_version": 1,
            "wall_time_s": wall,
            "files": sorted({p.name for p in files}),
        },
    )
    files.append(d / MANIFEST)
    return files, summary
