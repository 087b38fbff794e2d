"""Log an online mapping run to rerun (https://rerun.io): a ``.rrd`` file or a spawned viewer.

Every step on the ``step`` timeline (and ``stamp``, seconds, when the observation has one):

========================================  ==================================================
entity path                               what
========================================  ==================================================
``camera/rgb``                            the colour image (JPEG, quality 90)
``camera/depth``                          the depth image (millimetres, ``meter`` = 1000)
``map/ego``                               the ego map: label colours where explored,
                                          occupied cells dark grey
``map/regions``                           the global region map (argmax, label colours;
                                          every ``map_every`` steps and the last)
``map/uncertainty``                       its normalised entropy (0 black … 1 white)
``world/trajectory/estimate``             the mapping pose's path (world metres, z = 0)
``world/trajectory/ground_truth``         the true path (simulator / simulated bag)
``world/graph/edges``                     pose-graph odometry edges
``world/graph/loop_closures``             the graph's active loop closures
========================================  ==================================================

The ``rerun`` extra (``rerun-sdk``) is needed; without it :class:`RerunLogger` raises
:class:`~semreg.errors.MissingExtraError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from semreg.errors import MissingExtraError, PipelineError
from semreg.labels import colorize

#: Entity paths by content (the table above).
ENTITY_PATHS: dict[str, str] = {
    "rgb": "camera/rgb",
    "depth": "camera/depth",
    "ego": "map/ego",
    "regions": "map/regions",
    "uncertainty": "map/uncertainty",
    "estimate": "world/trajectory/estimate",
    "ground_truth": "world/trajectory/ground_truth",
    "edges": "world/graph/edges",
    "closures": "world/graph/loop_closures",
}
_OCCUPIED = np.array([40, 40, 40], np.uint8)


def require_rerun() -> Any:
    """The ``rerun`` module, or :class:`MissingExtraError` naming the ``rerun`` extra."""
    try:
        import rerun
    except ImportError as exc:
        raise MissingExtraError(
            "rerun logging needs the 'rerun' extra: pip install 'semreg[rerun]' (rerun-sdk)"
        ) from exc
    return rerun


def rerun_available() -> bool:
    """Whether the ``rerun`` extra is installed."""
    try:
        require_rerun()
    except MissingExtraError:
        return False
    return True


def ego_map_image(ego: NDArray[np.float32]) -> NDArray[np.uint8]:
    """(2 + C, L, L) ego map → (L, L, 3) uint8: label colours of the region argmax where
    explored (channel 1 > 0.5), white elsewhere, occupied (channel 0 > 0.5) dark grey."""
    e = np.asarray(ego)
    if e.ndim != 3 or e.shape[0] < 3:
        raise PipelineError(f"ego map must be (2 + C, L, L), got {e.shape}")
    labels = np.where(e[1] > 0.5, np.argmax(e[2:], axis=0), -1)
    rgb = colorize(labels)
    rgb[(e[0] > 0.5) & (e[1] > 0.5)] = _OCCUPIED
    return rgb


def _strip(poses: NDArray[np.float64]) -> NDArray[np.float32]:
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    return np.concatenate([p[:, :2], np.zeros((len(p), 1))], axis=1).astype(np.float32)


def check_rerun_target(target: str | Path) -> None:
    """PipelineError unless ``target`` is ``"spawn"`` or a ``.rrd`` path; MissingExtraError
    without the extra (checks a run makes before it starts)."""
    require_rerun()
    if str(target) != "spawn" and Path(target).suffix != ".rrd":
        raise PipelineError(f"--rerun takes 'spawn' or a PATH.rrd, got {str(target)!r}")


class RerunLogger:
    """Log steps of an :class:`~semreg.online.OnlineRegionMapper` run to rerun.

    ``target`` is a ``.rrd`` path (written as the run goes) or ``"spawn"`` (a viewer);
    ``name`` the recording's application id; ``map_every`` the step interval of the global
    map images (they are the large part of a recording). Raises MissingExtraError without
    the extra and PipelineError for a bad target, before anything is written.
    """

    def __init__(self, target: str | Path, name: str = "semreg", map_every: int = 10) -> None:
        rr = require_rerun()
        check_rerun_target(target)
        if isinstance(map_every, bool) or not isinstance(map_every, int) or map_every < 1:
            raise PipelineError(f"map_every must be an int >= 1, got {map_every!r}")
        self._rr = rr
        self.map_every = map_every
        self.rec = rr.RecordingStream(name)
        if str(target) == "spawn":
            self.path: Path | None = None
            self.rec.spawn()
        else:
            p = Path(target)
            p.parent.mkdir(parents=True, exist_ok=True)
            self.path = p
            self.rec.save(str(p))
        self._estimate: list[NDArray[np.float64]] = []
        self._truth: list[NDArray[np.float64]] = []
        self._last: tuple[int, Any] | None = None
        self._map_logged = -1

    def _time(self, step: int, stamp: float | None) -> None:
        self.rec.set_time("step", sequence=step)
        if stamp is not None:
            self.rec.set_time("stamp", duration=float(stamp))

    def log_step(self, obs: Mapping[str, Any], state: Any, mapper: Any = None) -> None:
        """Log one step: ``obs`` the observation dict, ``state`` the mapper's
        :class:`~semreg.online.mapper.StepState`, ``mapper`` (optional) for its pose graph."""
        rr = self._rr
        stamp = obs.get("stamp")
        self._time(int(state.step), None if stamp is None else float(stamp))
        # JPEG colour and millimetre depth keep a 500-step recording in tens of MB, not
        # hundreds (the images are most of it).
        self.rec.log(ENTITY_PATHS["rgb"], rr.Image(np.asarray(obs["rgb"])).compress(90))
        depth = np.asarray(obs["depth"], dtype=np.float32)
        mm = np.clip(np.rint(depth.reshape(depth.shape[:2]) * 1000.0), 0, 65535)
        self.rec.log(ENTITY_PATHS["depth"], rr.DepthImage(mm.astype(np.uint16), meter=1000.0))
        self.rec.log(ENTITY_PATHS["ego"], rr.Image(ego_map_image(state.ego_map)))
        self._estimate.append(np.asarray(state.pose, dtype=np.float64))
        self.rec.log(ENTITY_PATHS["estimate"], rr.LineStrips3D([_strip(np.stack(self._estimate))]))
        if obs.get("pose") is not None:
            self._truth.append(np.asarray(obs["pose"], dtype=np.float64))
            self.rec.log(
                ENTITY_PATHS["ground_truth"],
                rr.LineStrips3D([_strip(np.stack(self._truth))], colors=[(0, 160, 0)]),
            )
        if mapper is not None and getattr(mapper, "localizer", None) is not None:
            self.log_graph(mapper.localizer)
        self._last = (int(state.step), state.global_map)
        if int(state.step) % self.map_every == 0:
            self._log_map(int(state.step), state.global_map)

    def _log_map(self, step: int, global_map: Any) -> None:
        from semreg.online.mapper import region_map_of

        rr = self._rr
        rmap = region_map_of(global_map, crop=True)
        self.rec.log(ENTITY_PATHS["regions"], rr.Image(colorize(rmap.argmax)))
        unc = np.where(rmap.explored, rmap.uncertainty, 1.0)
        self.rec.log(
            ENTITY_PATHS["uncertainty"], rr.Image(np.clip(unc * 255.0, 0, 255).astype(np.uint8))
        )
        self._map_logged = step

    def log_graph(self, localizer: Any) -> None:
        """Log the localiser's pose graph (odometry edges, active loop closures), if any."""
        graph = getattr(localizer, "graph", None)
        if graph is None or graph.n_poses < 2:
            return
        rr = self._rr
        est = _strip(graph.estimate())
        self.rec.log(ENTITY_PATHS["edges"], rr.LineStrips3D([est], colors=[(120, 120, 255)]))
        segs = [
            np.stack([est[c.i], est[c.j]])
            for c in graph.loop_closures
            if c.active and max(c.i, c.j) < len(est)
        ]
        if segs:
            self.rec.log(ENTITY_PATHS["closures"], rr.LineStrips3D(segs, colors=[(255, 0, 0)]))

    def close(self, mapper: Any = None) -> Path | None:
        """Log the final global map (and ``mapper``'s graph), flush and return the ``.rrd``
        path (None for a spawned viewer)."""
        if self._last is not None and self._last[0] != self._map_logged:
            self._time(self._last[0], None)
            self._log_map(*self._last)
        if mapper is not None and getattr(mapper, "localizer", None) is not None:
            self.log_graph(mapper.localizer)
        self.rec.flush()
        self.rec.disconnect()
        return self.path


def recorded_entity_paths(path: str | Path) -> set[str]:
    """Entity paths (without the leading ``/``) logged in the ``.rrd`` file ``path``."""
    require_rerun()
    from rerun.chunk import RrdReader

    return {c.entity_path.lstrip("/") for c in RrdReader(str(path)).stream()} - {"__properties"}
