"""One episode of the localisation experiment: the exploring policy, the recording of a
simulated episode, and every estimator run on it (false loop closures injected for the
outlier rows). See :mod:`evaluation.experiments.localization_ate`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from localization import CameraModel, Localizer, LocalizerConfig
from localization.factories import OdometryBackend, make_loop_params, make_odometry
from localization.geometry import se2_between, se2_integrate, wrap_angle
from localization.odometry import OdometryStep

FloatArray = NDArray[np.float64]


#: ``icp_kiss`` / ``icp_planar``: odometry alone with each registration backend; the filter
#: and the pose graph use the configured one (``config.icp.backend``), which is "(b)".
METHODS = ("dead_reckoning", "icp_kiss", "icp_planar", "filter", "pose_graph")
BACKENDS = ("kiss", "planar")


def explore_action(
    depth: NDArray[np.float32], collided: bool, rng: np.random.Generator, state: dict[str, Any]
) -> str:
    """Next action of the exploring policy (see the module docstring); ``state`` carries the
    pending turn between calls."""
    if state.get("turns", 0) > 0:
        state["turns"] -= 1
        return str(state["dir"])
    d = depth[..., 0] if depth.ndim == 3 else depth
    h, w = d.shape
    centre = d[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
    valid = centre[centre > 0]
    blocked = valid.size < centre.size // 4 or float(np.percentile(valid, 10)) < 0.7
    if blocked or collided:
        state["dir"] = str(rng.choice(["left", "right"]))
        state["turns"] = int(rng.integers(2, 9))
        return str(state["dir"])
    if rng.random() < 0.05:
        state["dir"] = str(rng.choice(["left", "right"]))
        state["turns"] = int(rng.integers(0, 3))
        return str(state["dir"])
    return "forward"


@dataclass(frozen=True)
class Recording:
    """One simulated episode: depth (T, H, W) float32, reported odometry (T, 3), true poses
    (T, 3), collisions, the camera."""

    depth: NDArray[np.float32]
    odometry: FloatArray
    poses: FloatArray
    collisions: int
    camera: CameraModel


def record_episode(preset: str, house_seed: int, steps: int, size: int) -> Recording:
    """Simulate ``steps`` actions of the exploring policy in house ``house_seed``."""
    from semreg.sim import Env, EnvConfig, generate_house

    house = generate_house(seed=house_seed)
    env = Env(house, EnvConfig(width=size, height=size, noise=preset), seed=house_seed)
    rng = np.random.default_rng(house_seed + 12345)
    obs = env.reset()
    depth = np.empty((steps + 1, size, size), np.float32)
    odo = np.zeros((steps + 1, 3))
    poses = np.zeros((steps + 1, 3))
    state: dict[str, Any] = {}
    collisions = 0
    for k in range(steps + 1):
        depth[k] = obs["depth"][..., 0]
        odo[k] = obs["odometry"]
        poses[k] = obs["pose"]
        collisions += bool(obs["collided"])
        if k < steps:
            obs = env.step(explore_action(obs["depth"], bool(obs["collided"]), rng, state))
    cfg = env.config
    cam = CameraModel.from_hfov(size, size, cfg.hfov_deg, cfg.camera_height)
    return Recording(depth, odo, poses, collisions, cam)


@dataclass(frozen=True)
class EpisodeAte:
    """ATE (m) per method for one episode, unaligned and SE(2)-aligned, plus diagnostics."""

    preset: str
    episode: int
    house_seed: int
    steps: int
    backend: str
    ate: dict[str, float]
    ate_aligned: dict[str, float]
    loop_closures: int
    injected: dict[str, int]
    false_kept: dict[str, int]
    icp_fallbacks: int
    collisions: int
    seconds: float


def _false_closure(
    rng: np.random.Generator, est: FloatArray, truth: FloatArray, k: int, min_gap: int
) -> tuple[int, FloatArray]:
    last = k - min_gap
    near = np.flatnonzero(np.linalg.norm(est[: last + 1, :2] - est[k, :2], axis=1) < 2.0)
    j = (
        int(rng.choice(near))
        if (len(near) and rng.random() < 0.5)
        else int(rng.integers(0, last + 1))
    )
    true_rel = se2_between(truth[j], truth[k])
    for _ in range(100):
        r = 1.0 * math.sqrt(rng.random())
        a = rng.uniform(-math.pi, math.pi)
        z = np.array([r * math.cos(a), r * math.sin(a), rng.uniform(-0.8, 0.8)])
        err = se2_between(true_rel, z)
        if math.hypot(err[0], err[1]) > 0.3 or abs(float(wrap_angle(err[2]))) > 0.15:
            return j, z
    return j, true_rel + np.array([1.0, 0.0, 0.0])


def _run_odometry(
    config: LocalizerConfig, rec: Recording
) -> tuple[OdometryBackend, list[OdometryStep]]:
    """``config``'s odometry over the recording (the first frame without a motion) → the
    odometry (its state at the end) and its steps."""
    odo = make_odometry(config, rec.camera)
    n = len(rec.poses)
    return odo, [odo.step(rec.depth[k], rec.odometry[k] if k else np.zeros(3)) for k in range(n)]


def run_episode(
    rec: Recording,
    config: LocalizerConfig,
    outlier_fractions: Sequence[float],
    rng: np.random.Generator,
    graph_only: bool = False,
    comparator: LocalizerConfig | None = None,
) -> tuple[dict[str, FloatArray], dict[str, int], dict[str, int], int, int]:
    """All estimators on one recording → (trajectories, injected, false kept, closures,
    ICP fallbacks). ``graph_only``: only dead reckoning, the configured backend's odometry
    and the pose graph (clean and with outliers) — the same numbers for those, and the
    same random draws, at about a third of the cost (for re-running a graph change).
    ``comparator``: the setting of the other backend's odometry (default: ``config`` with
    that backend; the experiment passes :func:`comparator_config`)."""
    gt = rec.poses
    n = len(gt)
    trajs: dict[str, FloatArray] = {"dead_reckoning": se2_integrate(gt[0], rec.odometry[1:])}
    runs: dict[str, list[OdometryStep]] = {}
    for backend in (config.icp.backend,) if graph_only else BACKENDS:
        if backend == config.icp.backend:
            cfg_b = config
        elif comparator is not None and comparator.icp.backend == backend:
            cfg_b = comparator
        else:
            cfg_b = config.updated(icp={"backend": backend})
        runs[backend] = _run_odometry(cfg_b, rec)[1]
        trajs[f"icp_{backend}"] = se2_integrate(
            gt[0], np.array([s.delta for s in runs[backend][1:]])
        )
    steps = runs[config.icp.backend]
    fallbacks = sum(s.fallback is not None for s in steps[1:])
    for mode in ("pose_graph",) if graph_only else ("filter", "pose_graph"):
        loc = Localizer(config.updated(mode=mode), rec.camera, gt[0])
        for k in range(n):
            loc.step_odometry(steps[k], rec.odometry[k] if k else np.zeros(3))
        if mode == "pose_graph":
            assert loc.graph is not None
            loc.verify_loop_closures()  # final batch GNC check of the pending closures
            n_true = sum(1 for c in loc.graph.loop_closures if c.active)
        trajs[mode] = loc.trajectory()
    injected: dict[str, int] = {}
    kept: dict[str, int] = {}
    lc_cov = make_loop_params(config).covariance()
    min_gap = config.loop.min_gap
    for f in outlier_fractions:
        if f <= 0:
            continue
        name = f"pose_graph_out{round(100 * f)}"
        n_false = max(1, round(f / (1.0 - f) * max(n_true, 1)))
        at = set(
            rng.choice(
                np.arange(min_gap, n), size=min(n_false, n - min_gap), replace=False
            ).tolist()
        )
        loc = Localizer(config.updated(mode="pose_graph"), rec.camera, gt[0])
        false_ids: list[int] = []
        for k in range(n):
            loc.step_odometry(steps[k], rec.odometry[k] if k else np.zeros(3))
            if k in at:
                assert loc.graph is not None
                j, z = _false_closure(rng, loc.graph.estimate(), gt, k, min_gap)
                dec, _ = loc.add_loop_closure(j, k, z, lc_cov)
                if dec.closure_id is not None:  # accepted, or parked (may be re-admitted)
                    false_ids.append(dec.closure_id)
        assert loc.graph is not None
        loc.verify_loop_closures()
        trajs[name] = loc.trajectory()
        injected[name] = len(at)
        kept[name] = sum(1 for c in false_ids if loc.graph.loop_closures[c].active)
    return trajs, injected, kept, n_true, fallbacks
