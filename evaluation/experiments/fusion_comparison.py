"""Fusion strategies compared on identical evidence: moving average vs Bayesian vs Dirichlet.

:func:`compare_fusions` runs **one** exploration episode (so every strategy sees the same
egocentric maps at the same poses), records each step's ego map and mapping pose, then fuses
the recorded sequence into a fresh global map per strategy variant and scores each against the
ground truth (maskAcc, ovrAcc, IoU, ECE, NLL) plus a reliability diagram.

The *over-confidence* sweep reproduces the seed's observation that plain Bayes is brittle:
the classifier's per-frame distributions are sharpened, ``p_k ∝ p_k ** s`` for ``s`` in
``sharpen`` (s = 1 is the classifier as is), before fusing. A strategy that multiplies
likelihoods (plain Bayes) locks onto the first confident mistakes; averaging and Dirichlet
counting degrade gracefully. :func:`noise_robustness` runs the episode runner over noise
presets × localisation modes for the noise notebook.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from evaluation.episodes import evaluate_region_map, gt_on_frame, run_episode
from semreg.online.components import RegionClassifierLike
from semreg.online.mapper import RegionMap, region_map_of

#: name → (fusion, fusion_params) of the compared variants.
DEFAULT_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "moving_average": ("moving_average", {"mode": "momentum", "momentum": 0.9}),
    "moving_average_count": ("moving_average", {"mode": "count"}),
    "bayesian_plain": ("bayesian", {"temperature": 1.0, "prob_floor": 1e-6}),
    "bayesian_tempered": (
        "bayesian",
        {"temperature": 4.0, "prob_floor": 1e-3, "max_log_ratio": 6.0},
    ),
    "dirichlet": ("dirichlet", {"alpha0": 0.01}),
}


@dataclass
class FusionComparison:
    """Result of :func:`compare_fusions`.

    ``rows``: one dict per (variant, sharpen) with the metrics; ``reliability``: per row key
    ``"<variant>@<sharpen>"`` a dict of ``confidence``, ``accuracy`` and ``count`` arrays over
    equal-width confidence bins (explored GT cells); ``maps``: the fused
    :class:`RegionMap` of every variant at ``sharpen = 1``; ``episode``: the summary of the
    recorded episode.
    """

    rows: list[dict[str, Any]]
    reliability: dict[str, dict[str, NDArray[np.float64]]]
    maps: dict[str, RegionMap] = field(repr=False)
    episode: dict[str, Any]
    gt: NDArray[np.int16] | None = field(default=None, repr=False)

    def table(self) -> str:
        """Markdown table of the rows."""
        from semreg.viz.report import markdown_table

        cols = (
            ("variant", "variant", "{}"),
            ("sharpen", "sharpen s", "{:g}"),
            ("maskAcc", "maskAcc %", "{:.1f}%"),
            ("IoU", "mIoU %", "{:.1f}%"),
            ("ECE", "ECE", "{:.3f}"),
            ("NLL", "NLL", "{:.2f}"),
        )
        return markdown_table(self.rows, cols)

    def best(self, metric: str = "maskAcc", sharpen: float = 1.0) -> str:
        """Variant with the highest ``metric`` at ``sharpen``."""
        rows = [r for r in self.rows if r["sharpen"] == sharpen]
        return str(max(rows, key=lambda r: r[metric])["variant"])


def sharpen_ego(ego: NDArray[np.float32], s: float) -> NDArray[np.float32]:
    """Ego map with its region channels sharpened, ``p_k ∝ p_k ** s`` per cell (s > 0)."""
    if s == 1.0:
        return ego
    out = ego.copy()
    p = np.power(np.maximum(out[2:].astype(np.float64), 1e-12), s)
    out[2:] = (p / p.sum(axis=0, keepdims=True)).astype(np.float32)
    return out


def reliability(
    probs: NDArray[np.float32],
    explored: NDArray[np.bool_],
    gt: NDArray[np.integer],
    bins: int = 10,
) -> dict[str, NDArray[np.float64]]:
    """Reliability diagram over explored GT-labelled cells: per confidence bin (equal width
    in [0, 1]) the mean confidence, the accuracy of the argmax and the cell count."""
    m = explored & (gt >= 0)
    conf = probs[:, m].max(axis=0).astype(np.float64)
    correct = probs[:, m].argmax(axis=0) == gt[m]
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.digitize(conf, edges[1:-1]), 0, bins - 1)
    count = np.bincount(idx, minlength=bins).astype(np.float64)
    csum = np.bincount(idx, weights=conf, minlength=bins)
    asum = np.bincount(idx, weights=correct.astype(np.float64), minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "confidence": np.where(count > 0, csum / np.maximum(count, 1), np.nan),
            "accuracy": np.where(count > 0, asum / np.maximum(count, 1), np.nan),
            "count": count,
        }


def compare_fusions(
    house_seed: int,
    steps: int = 300,
    variants: Mapping[str, tuple[str, dict[str, Any]]] | None = None,
    sharpen: Sequence[float] = (1.0, 3.0),
    noise: str = "none",
    localization: str = "ground_truth",
    image_size: int = 128,
    seed: int = 0,
    classifier: RegionClassifierLike | None = None,
    bins: int = 10,
) -> FusionComparison:
    """Compare fusion variants on one recorded episode (see the module docstring).

    ``variants`` maps a name to ``(fusion, fusion_params)`` (default
    :data:`DEFAULT_VARIANTS`); ``sharpen`` lists the over-confidence exponents. Returns a
    :class:`FusionComparison`.
    """
    from semreg.online.components import build_global_map

    chosen = dict(DEFAULT_VARIANTS if variants is None else variants)
    egos: list[NDArray[np.float32]] = []
    poses: list[NDArray[np.float64]] = []

    def record(obs: Mapping[str, Any], state: Any) -> None:
        egos.append(state.ego_map)
        poses.append(state.pose)

    res = run_episode(
        house_seed,
        steps=steps,
        fusion="moving_average",
        noise=noise,
        localization=localization,
        image_size=image_size,
        seed=seed,
        classifier=classifier,
        on_step=record,
    )
    assert res.mapper is not None and res.region_map is not None
    # Poses after any re-fusion: the recorded mapping trajectory is the corrected one.
    final_poses = res.mapper.trajectories.as_arrays()["estimate"]
    eval_frame = res.region_map.frame
    base = res.spec.online
    gt: NDArray[np.int16] | None = None
    rows: list[dict[str, Any]] = []
    rel: dict[str, dict[str, NDArray[np.float64]]] = {}
    maps: dict[str, RegionMap] = {}
    for s in sharpen:
        seq = [sharpen_ego(e, float(s)) for e in egos]
        for name, (fusion, params) in chosen.items():
            cfg = base.updated(
                map={"fusion": fusion, "fusion_params": dict(params), "keep_keyframes": False}
            )
            gmap = build_global_map(cfg, final_poses[0])
            for ego, pose in zip(seq, final_poses, strict=True):
                gmap.integrate(ego, pose)
            rmap = region_map_of(gmap, frame=eval_frame)
            if gt is None:
                gt, _ = gt_on_frame(res.house, rmap.frame)
            metrics = evaluate_region_map(rmap, res.house)
            rows.append({"variant": name, "fusion": fusion, "sharpen": float(s), **metrics})
            rel[f"{name}@{s:g}"] = reliability(rmap.probabilities, rmap.explored, gt, bins)
            if float(s) == 1.0:
                maps[name] = rmap
    return FusionComparison(rows=rows, reliability=rel, maps=maps, episode=res.summary(), gt=gt)


def noise_robustness(
    house_seeds: Sequence[int],
    steps: int = 200,
    noises: Sequence[str] = ("none", "seed_noisy"),
    localizations: Sequence[str] = ("ground_truth", "odometry", "pose_graph"),
    fusion: str = "dirichlet",
    image_size: int = 128,
    seed: int = 0,
    classifier: RegionClassifierLike | None = None,
) -> list[dict[str, Any]]:
    """Run every (house, noise, localisation) episode; one summary row per run
    (:meth:`~evaluation.episodes.EpisodeResult.summary`)."""
    rows = []
    for h in house_seeds:
        for noise in noises:
            for loc in localizations:
                res = run_episode(
                    h,
                    steps=steps,
                    fusion=fusion,
                    noise=noise,
                    localization=loc,
                    image_size=image_size,
                    seed=seed,
                    classifier=classifier,
                )
                rows.append(res.summary())
    return rows
