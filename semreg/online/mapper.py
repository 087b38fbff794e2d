"""The online region mapper: classifier → ego mapper → localisation → fusion, in one object.

:class:`OnlineRegionMapper` owns the four stages and runs them on any observation stream that
follows docs/ARCHITECTURE.md (simulator, Habitat backend, recorded logs); nothing here imports
the simulator. One :class:`~semreg.online.config.OnlineConfig` configures it and is saved with
every output.

One step (:meth:`OnlineRegionMapper.step`):

1. validate the observation (a malformed one raises :class:`PipelineError`, state unchanged);
2. ``classify``: the region distribution P(r | rgb) (C,) of the frame;
3. ``map``: the ego mapper's (2 + C, L, L) egocentric map;
4. ``localise``: the pose used for mapping (ground truth, reported odometry, filter, ICP or
   pose graph); if the localiser fails the pose falls back to dead reckoning on the reported
   odometry, the event is recorded and the run goes on;
5. ``fuse``: the ego map is integrated into the global map at that pose (keyframe stored);
   when the pose graph moves past poses, the map is rebuilt from the keyframes.

The map frame is the world frame of ``initial_pose`` (default the origin); the episode runner
anchors it at the true start pose so that ground truth and map share a frame.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import ConfigError, FormatError, PipelineError, SemregError
from semreg.geometry import GridFrame, Intrinsics, as_pose, se2_compose
from semreg.online.components import (
    RegionClassifierLike,
    build_classifier_and_ego,
    build_global_map,
    camera_intrinsics,
    is_localizer,
    localizer_factory,
    map_from_bytes,
    map_to_bytes,
)
from semreg.online.config import (
    LocalizationMode,
    OnlineConfig,
)
from semreg.online.ego import EgoMapper
from semreg.online.observation import Observation, validate_observation
from semreg.online.snapshot import RegionMap, region_map_of

log = logging.getLogger(__name__)

#: Names of the per-step timing stages the mapper measures (seconds).
MAPPER_STAGES: tuple[str, ...] = ("classify", "map", "localise", "fuse")


@dataclass(frozen=True)
class LocalizationEvent:
    """A localisation fallback or correction recorded during a run.

    ``kind`` is ``"fallback"`` (the localiser failed or reported a degenerate step and the
    pose came from dead reckoning / the localiser's own fallback) or ``"correction"`` (past
    poses moved and the map was re-fused from ``num_keyframes`` keyframes).
    """

    step: int
    kind: str
    detail: str
    num_keyframes: int = 0

    def to_json(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "kind": self.kind,
            "detail": self.detail,
            "num_keyframes": self.num_keyframes,
        }


@dataclass
class StepState:
    """What one :meth:`OnlineRegionMapper.step` produced.

    ``pose`` (3,) world (x m, y m, θ rad) used for mapping; ``covariance`` (3, 3) or None;
    ``source`` names where the pose came from; ``fallback`` is True when that pose is a
    fallback; ``ego_map`` (2 + C, L, L) float32; ``region_proba`` (C,) the frame's
    distribution; ``refused`` True when the map was rebuilt from keyframes this step;
    ``timings`` seconds per stage; ``global_map`` the live global map (a view: do not mutate).
    """

    step: int
    pose: NDArray[np.float64]
    covariance: NDArray[np.float64] | None
    source: str
    fallback: bool
    ego_map: NDArray[np.float32]
    region_proba: NDArray[np.float32]
    refused: bool
    timings: dict[str, float]
    global_map: Any


@dataclass
class Trajectories:
    """Poses recorded per step, world frame, (N, 3): the pose used for mapping, dead
    reckoning on the reported odometry, and the ground truth when the stream has it."""

    estimate: list[NDArray[np.float64]] = field(default_factory=list)
    dead_reckoning: list[NDArray[np.float64]] = field(default_factory=list)
    ground_truth: list[NDArray[np.float64]] = field(default_factory=list)

    def as_arrays(self) -> dict[str, NDArray[np.float64]]:
        out = {
            "estimate": _stack(self.estimate),
            "dead_reckoning": _stack(self.dead_reckoning),
        }
        if self.ground_truth:
            out["ground_truth"] = _stack(self.ground_truth)
        return out


def _stack(poses: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    return np.stack(poses).astype(np.float64) if poses else np.zeros((0, 3))


class OnlineRegionMapper:
    """Classifier → ego mapper → localisation → fusion for one observation stream.

    Components are passed in built (see :meth:`from_config` / :meth:`from_pretrained` for the
    factories): ``classifier`` (``predict_proba(rgb) -> (C,)``), ``ego_mapper`` (an
    :class:`EgoMapper`), ``global_map`` (a ``semreg.maps.GlobalRegionMap``), a
    ``localizer_factory`` (``initial_pose -> Localizer``, None for ``ground_truth`` and
    ``odometry`` modes) and the ``config`` they were built from.
    """

    def __init__(
        self,
        config: OnlineConfig,
        classifier: RegionClassifierLike,
        ego_mapper: EgoMapper,
        global_map: Any,
        localizer_factory: Any = None,
        initial_pose: ArrayLike | None = None,
    ) -> None:
        self.config = config
        self.classifier = classifier
        self.ego_mapper = ego_mapper
        self.global_map = global_map
        self.mode = LocalizationMode.resolve(config.localization.mode)
        if self.mode in (
            LocalizationMode.FILTER,
            LocalizationMode.ICP,
            LocalizationMode.POSE_GRAPH,
        ):
            if localizer_factory is None:
                raise PipelineError(f"localization mode {self.mode.value!r} needs a localizer")
        self._localizer_factory = localizer_factory
        self._initial_pose = (
            np.zeros(3) if initial_pose is None else as_pose(initial_pose, "initial_pose").copy()
        )
        self.localizer: Any = None
        self.trajectories = Trajectories()
        self.events: list[LocalizationEvent] = []
        self.timings: dict[str, float] = dict.fromkeys(MAPPER_STAGES, 0.0)
        self.num_steps = 0
        self._image_shape = (config.camera.height, config.camera.width)
        # Index of the run's step at which the current localiser started (0, or later after a
        # failure restarted it / after a reload).
        self._localizer_offset = 0

    # ------------------------------------------------------------------------------ factories
    @classmethod
    def from_config(
        cls,
        config: OnlineConfig,
        classifier: RegionClassifierLike | None = None,
        initial_pose: ArrayLike | None = None,
    ) -> OnlineRegionMapper:
        """Build every component from ``config``; ``classifier`` (any object with
        ``predict_proba``) replaces the configured checkpoint; ``initial_pose`` (3,) is the
        first pose (default the origin); the map grows from there, in any direction."""
        clf, ego = build_classifier_and_ego(config, classifier)
        return cls(
            config=config,
            classifier=clf,
            ego_mapper=ego,
            global_map=build_global_map(config, initial_pose),
            localizer_factory=localizer_factory(config),
            initial_pose=initial_pose,
        )

    @classmethod
    def from_pretrained(
        cls,
        name: str = "embedded",
        fusion: str = "dirichlet",
        localization: str = "pose_graph",
        *,
        image_size: tuple[int, int] | None = None,
        classifier: RegionClassifierLike | None = None,
        initial_pose: ArrayLike | None = None,
        sensor: str | None = None,
        **sections: dict[str, Any],
    ) -> OnlineRegionMapper:
        """The shipped pipeline: classifier checkpoint ``name`` (``"embedded"`` or a path),
        ``fusion`` and ``localization`` by name; ``image_size`` (H, W) of the stream (default
        the camera config's 224 x 224); ``sensor`` the odometry's profile
        (``localization.presets``: ``"exact"``, ``"biased_odometer"``,
        ``"commanded_motion"``); other config sections by keyword, e.g.
        ``map={"fusion_params": {"alpha0": 0.05}}``."""
        data: dict[str, Any] = {k: dict(v) for k, v in sections.items()}
        data.setdefault("classifier", {})["checkpoint"] = name
        data.setdefault("map", {})["fusion"] = fusion
        data.setdefault("localization", {})["mode"] = localization
        if sensor is not None:
            data["localization"]["sensor"] = sensor
        if image_size is not None:
            data.setdefault("camera", {}).update(height=image_size[0], width=image_size[1])
        config = OnlineConfig.build(**data)
        return cls.from_config(config, classifier=classifier, initial_pose=initial_pose)

    # ---------------------------------------------------------------------------- properties
    @property
    def intrinsics(self) -> Intrinsics:
        """The camera intrinsics the pipeline assumes."""
        return camera_intrinsics(self.config)

    @property
    def frame(self) -> GridFrame:
        """The global map's GridFrame (world ↔ cell): the bounding box of what it holds so
        far (it grows as the map does) unless the config gives the map a size."""
        return self.global_map.frame

    @property
    def pose(self) -> NDArray[np.float64]:
        """The latest pose used for mapping (the initial pose before the first step)."""
        if self.trajectories.estimate:
            return self.trajectories.estimate[-1].copy()
        return self._initial_pose.copy()

    # ---------------------------------------------------------------------------------- step
    def step(self, obs: Mapping[str, Any]) -> StepState:
        """Run one observation through the pipeline (see the module docstring).

        ``obs`` must follow docs/ARCHITECTURE.md (``rgb``, ``depth``, ``action``; optional
        ``odometry``; ``pose`` in ``ground_truth`` mode). Raises :class:`PipelineError` with
        every piece of state unchanged when it is malformed.
        """
        o = validate_observation(
            obs,
            expected_shape=self._image_shape,
            require_pose=self.mode is LocalizationMode.GROUND_TRUTH,
        )
        self._check_motion(o)
        t: dict[str, float] = {}
        t0 = time.perf_counter()
        proba = self._classify(o.rgb)
        t1 = time.perf_counter()
        ego = self.ego_mapper(o.rgb, o.depth, proba)
        t2 = time.perf_counter()
        t["classify"], t["map"] = t1 - t0, t2 - t1
        # the map must take this step's pose: checked on the pose the step would have without
        # a localiser, before the localiser (whose steps cannot be undone) sees the input
        ahead = o.pose if self.mode is LocalizationMode.GROUND_TRUTH else self._dead_reckon(o)
        assert ahead is not None
        self.global_map.check_pose(ahead)
        # ---- state changes start here (the inputs are valid) ----
        saved = self._snapshot()
        try:
            pose, cov, source, fallback, correction = self._localise(o)
            t3 = time.perf_counter()
            t["localise"] = t3 - t2
            k = self.num_steps
            self.global_map.integrate(ego, pose, keyframe_id=k)
            refused = False
            if (
                correction is not None
                and self.config.localization.refuse_on_correction
                and bool(getattr(self.global_map, "keep_keyframes", False))
            ):
                refused = self._refuse(correction, pose)
            t["fuse"] = time.perf_counter() - t3
            self._record(o, pose)
        except BaseException:
            self._restore(saved)
            raise
        for name, sec in t.items():
            self.timings[name] = self.timings.get(name, 0.0) + sec
        self.num_steps += 1
        return StepState(
            step=k,
            pose=pose.copy(),
            covariance=cov,
            source=source,
            fallback=fallback,
            ego_map=ego,
            region_proba=proba,
            refused=refused,
            timings=t,
            global_map=self.global_map,
        )

    def _check_motion(self, o: Observation) -> None:
        """Refuse a step whose odometry is beyond ``config.localization.max_step_m`` /
        ``max_step_rad`` (an odometry glitch), in constant time and before any state changes.
        The first step's odometry is not used, and ``ground_truth`` mode uses none."""
        if self.num_steps == 0 or self.mode is LocalizationMode.GROUND_TRUTH:
            return
        lc = self.config.localization
        dist, turn = float(np.hypot(o.odometry[0], o.odometry[1])), abs(float(o.odometry[2]))
        if dist > lc.max_step_m or turn > lc.max_step_rad:
            raise PipelineError(
                f"odometry step ({dist:.3g} m, {turn:.3g} rad) is beyond the plausible "
                f"{lc.max_step_m:g} m / {lc.max_step_rad:g} rad per step "
                "(localization.max_step_m / max_step_rad)"
            )

    def _snapshot(self) -> dict[str, Any]:
        """What a step may change, cheaply: list lengths and the references it replaces."""
        tr = self.trajectories
        return {
            "estimate": list(tr.estimate),
            "dead_reckoning": len(tr.dead_reckoning),
            "ground_truth": len(tr.ground_truth),
            "events": len(self.events),
            "localizer": self.localizer,
            "offset": self._localizer_offset,
            "localizer_steps": getattr(self.localizer, "n_steps", None),
        }

    def _restore(self, saved: dict[str, Any]) -> None:
        """Undo a step that failed after its checks. The map is unchanged by a failing
        ``integrate``; a :class:`~localization.Localizer` that already took the step is
        rolled back to its checkpoint (the state hash is as before the step). Another
        localiser cannot take a step back: it is dropped, and the next step starts a fresh
        one at the last pose (as after a failure)."""
        tr = self.trajectories
        tr.estimate[:] = saved["estimate"]
        del tr.dead_reckoning[saved["dead_reckoning"] :]
        del tr.ground_truth[saved["ground_truth"] :]
        del self.events[saved["events"] :]
        self._localizer_offset = saved["offset"]
        loc = saved["localizer"]
        if is_localizer(loc):
            # it rolled itself back if its own step failed; a step it took is undone here
            if loc.n_steps != saved["localizer_steps"]:
                loc.rollback(loc.last_checkpoint)
            self.localizer = loc
            return
        moved = loc is not None and getattr(loc, "n_steps", None) != saved["localizer_steps"]
        self.localizer = None if moved else loc

    def run(self, stream: Any) -> StepState | None:
        """Step through an iterable of observations; returns the last state (None if empty)."""
        state = None
        for obs in stream:
            state = self.step(obs)
        return state

    def _classify(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        from semreg.online.ego import check_region_proba

        p = np.asarray(self.classifier.predict_proba(rgb), dtype=np.float32)
        return check_region_proba(p.reshape(-1), self.ego_mapper.num_classes)

    def _dead_reckon(self, o: Observation) -> NDArray[np.float64]:
        if not self.trajectories.estimate:
            return self._initial_pose.copy()
        return se2_compose(self.trajectories.estimate[-1], o.odometry)

    def _localise(
        self, o: Observation
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, str, bool, Any]:
        """Pose for this observation: (pose, covariance, source, fallback, correction)."""
        k = self.num_steps
        if self.mode is LocalizationMode.GROUND_TRUTH:
            assert o.pose is not None
            return o.pose.copy(), np.zeros((3, 3)), "ground_truth", False, None
        if self.mode is LocalizationMode.ODOMETRY:
            return self._dead_reckon(o), None, "odometry", False, None
        if self.localizer is None:
            # First step of the run, or the first after a reload: anchor at the last pose.
            self.localizer = self._localizer_factory(self._dead_reckon(o))
            self._localizer_offset = k
        try:
            res = self.localizer.step(o.depth[..., None], o.odometry)
        except Exception as exc:  # any failure inside the localiser must not end the run
            pose = self._dead_reckon(o)
            detail = f"{type(exc).__name__}: {exc}"
            log.warning("localisation failed at step %d (%s); dead reckoning", k, detail)
            self.events.append(LocalizationEvent(k, "fallback", detail))
            self._restart_localizer(pose)
            return pose, None, "dead_reckoning", True, None
        pose = as_pose(res.pose, "localizer pose").astype(np.float64).reshape(3)
        reason = getattr(res, "fallback", None)
        fallback = bool(reason)
        source = str(getattr(res, "source", self.mode.value))
        if fallback:
            self.events.append(LocalizationEvent(k, "fallback", f"{source}: {reason}"))
        cov = getattr(res, "covariance", None)
        cov_arr = None if cov is None else np.asarray(cov, dtype=np.float64)
        return pose, cov_arr, source, fallback, getattr(res, "correction", None)

    def _restart_localizer(self, pose: NDArray[np.float64]) -> None:
        """After a failure, drop the localiser; the next step starts a fresh one at the last
        pose (poses before the restart can no longer be corrected)."""
        del pose
        self.localizer = None

    def _refuse(self, correction: Any, current: NDArray[np.float64]) -> bool:
        """Re-fuse the keyframes at the corrected poses; True when the map was rebuilt."""
        poses = np.asarray(correction.poses, dtype=np.float64).reshape(-1, 3)
        k = self.num_steps
        # The localiser numbers poses from its own start; keyframe ids count from the run's.
        past = self.trajectories.estimate[: self._localizer_offset]
        full = np.concatenate([np.stack(past), poses]) if past else poses
        if full.shape[0] < k + 1:  # a correction of the past only: keep the newest poses
            recent = [*self.trajectories.estimate, current]
            full = np.concatenate([full, np.stack(recent[full.shape[0] : k + 1])])
        full = full[: k + 1]
        self.global_map.rebuild(full)
        # The corrected past becomes the recorded estimate (the current pose is appended by
        # _record with the localiser's current estimate).
        for i in range(min(k, len(self.trajectories.estimate))):
            self.trajectories.estimate[i] = full[i].copy()
        self.events.append(LocalizationEvent(k, "correction", "pose graph moved past poses", k + 1))
        return True

    def _record(self, o: Observation, pose: NDArray[np.float64]) -> None:
        if self.trajectories.dead_reckoning:
            dr = se2_compose(self.trajectories.dead_reckoning[-1], o.odometry)
        else:
            dr = self._initial_pose.copy()
        self.trajectories.dead_reckoning.append(dr)
        self.trajectories.estimate.append(pose.copy())
        if o.pose is not None:
            self.trajectories.ground_truth.append(o.pose.copy())

    # -------------------------------------------------------------------------------- queries
    def region_map(
        self, crop: bool = True, margin: int = 10, frame: GridFrame | None = None
    ) -> RegionMap:
        """Snapshot of the global map: probabilities (C, H, W), argmax, uncertainty, explored.

        ``frame`` (e.g. a house's ground-truth frame, on the map's lattice) gives the arrays
        on exactly that grid; otherwise ``crop`` restricts them to the bounding box of
        explored cells plus ``margin`` cells (the map's extent otherwise: its view frame
        when it has a size, else the bounding box of its tiles). The returned
        ``frame`` locates the arrays in the world.
        """
        return region_map_of(self.global_map, crop=crop, margin=margin, frame=frame)

    # -------------------------------------------------------------------------------- save/load
    def save(self, path: str | Path) -> Path:
        """Write the run (config, global map, trajectories, events, timings) to one versioned
        file, atomically; returns the path. Reload with :meth:`load`."""
        from semreg.online.io import RunFile, write_run_file

        p = Path(path)
        run = RunFile(
            config_json=self.config.to_json(),
            meta={
                "num_steps": self.num_steps,
                "events": [e.to_json() for e in self.events],
                "timings": self.timings,
                "initial_pose": self._initial_pose.tolist(),
            },
            map_bytes=map_to_bytes(self.global_map),
            trajectories=self.trajectories.as_arrays(),
        )
        write_run_file(p, run)
        return p

    @classmethod
    def load(
        cls, path: str | Path, classifier: RegionClassifierLike | None = None
    ) -> OnlineRegionMapper:
        """Reload a run written by :meth:`save`: the global map bit-exact, config,
        trajectories, events and timings. Stepping on continues from the last pose with a
        fresh localiser (its internal history is not stored)."""
        from semreg.online.io import read_run_file

        run = read_run_file(path)
        try:
            config = OnlineConfig.from_json(run.config_json)
        except ConfigError as exc:
            raise FormatError(f"{path}: config_json: {exc}") from exc
        meta = run.meta
        try:
            gmap = map_from_bytes(run.map_bytes)
        except FormatError as exc:
            raise FormatError(f"{path}: map_file: {exc}") from exc
        for name, traj in run.trajectories.items():
            if traj.shape[0]:
                try:  # a pose the map cannot take would make the next step fail
                    gmap.check_pose(traj[np.argmax(np.abs(traj[:, :2]).max(axis=1))])
                except SemregError as exc:
                    raise FormatError(f"{path}: traj_{name}: {exc}") from exc
        clf, ego = build_classifier_and_ego(config, classifier)
        obj = cls(
            config=config,
            classifier=clf,
            ego_mapper=ego,
            global_map=gmap,
            localizer_factory=localizer_factory(config),
            initial_pose=meta["initial_pose"],
        )
        obj.num_steps = int(meta["num_steps"])
        obj.timings = {str(k): float(v) for k, v in meta["timings"].items()}
        obj.events = [
            LocalizationEvent(
                int(e["step"]), str(e["kind"]), str(e["detail"]), int(e["num_keyframes"])
            )
            for e in meta["events"]
        ]
        tr = run.trajectories
        obj.trajectories = Trajectories(
            estimate=list(tr.get("estimate", np.zeros((0, 3)))),
            dead_reckoning=list(tr.get("dead_reckoning", np.zeros((0, 3)))),
            ground_truth=list(tr.get("ground_truth", np.zeros((0, 3)))),
        )
        return obj


__all__ = [
    "MAPPER_STAGES",
    "LocalizationEvent",
    "OnlineRegionMapper",
    "RegionMap",
    "StepState",
    "Trajectories",
    "region_map_of",
]
