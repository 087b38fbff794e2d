"""Trajectories: TUM files, absolute trajectory error (ATE) and relative pose error (RPE).

Poses are (N, 3) ``(x, y, θ)`` arrays; estimate and reference are associated by index (the
same step). Metrics follow evo's definitions so the numbers cross-check (see the tests):

* ATE: RMSE (and mean/median/max) of the translation error ``‖t_ref,i − t_est,i‖`` after an
  optional least-squares SE(2) alignment of the estimate onto the reference (Umeyama without
  scale; for planar trajectories this equals evo's SE(3) alignment).
* RPE: for index pairs ``(i, j)``, the error pose ``(ref_i^-1 ref_j)^-1 (est_i^-1 est_j)``;
  translation RMSE (m) and rotation RMSE (rad). Pairs are consecutive with ``delta`` frames
  (``unit="frames"``) or ``delta`` metres of *reference* path (``unit="meters"``), chosen as
  evo does without ``all_pairs``.

TUM files (``timestamp tx ty tz qx qy qz qw``, z = 0, yaw-only quaternions) carry a comment
header ``# format_version: 1``; foreign TUM files without the header are read too.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization.errors import LocalizationFormatError, PoseError
from localization.geometry import as_pose, se2_between, se2_compose, wrap_angle
from localization.io import atomic_write_text

FloatArray = NDArray[np.float64]

TUM_FORMAT_VERSION = 1


# ------------------------------------------------------------------------------------- TUM
def write_tum(
    path: str | os.PathLike[str], poses: ArrayLike, timestamps: ArrayLike | None = None
) -> None:
    """Write (N, 3) poses to a TUM file atomically; ``timestamps`` (N,) default 0, 1, 2 … s."""
    p = as_pose(poses, "poses").reshape(-1, 3)
    ts = (
        np.arange(len(p), dtype=np.float64) if timestamps is None else np.asarray(timestamps, float)
    )
    if ts.shape != (len(p),) or not np.all(np.isfinite(ts)):
        raise PoseError(f"timestamps must be finite with shape ({len(p)},), got {ts.shape}")
    lines = [
        f"# format_version: {TUM_FORMAT_VERSION}",
        "# localization TUM trajectory: timestamp tx ty tz qx qy qz qw (z = 0, yaw only)",
    ]
    for t, (x, y, th) in zip(ts, p, strict=True):
        lines.append(
            f"{t:.9f} {x:.9f} {y:.9f} 0.000000000 0.000000000 0.000000000 "
            f"{math.sin(th / 2):.12f} {math.cos(th / 2):.12f}"
        )
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_tum(path: str | os.PathLike[str]) -> tuple[FloatArray, FloatArray]:
    """Read a TUM file → ``(timestamps (N,), poses (N, 3))``; orientation projected to yaw.

    Raises :class:`LocalizationFormatError` on a malformed file or another format version.
    """
    try:
        text = open(path, encoding="utf-8").read()
    except (OSError, UnicodeDecodeError) as exc:
        raise LocalizationFormatError(f"cannot read TUM file {path}: {exc}") from exc
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if s[1:].strip().startswith("format_version:"):
                v = s.split(":", 1)[1].strip()
                if v != str(TUM_FORMAT_VERSION):
                    raise LocalizationFormatError(
                        f"{path}: format_version {v}, this reader knows {TUM_FORMAT_VERSION}"
                    )
            continue
        parts = s.split()
        if len(parts) != 8:
            raise LocalizationFormatError(f"{path}:{n}: TUM rows need 8 numbers, got {len(parts)}")
        try:
            vals = [float(x) for x in parts]
        except ValueError as exc:
            raise LocalizationFormatError(f"{path}:{n}: non-numeric value") from exc
        if not all(math.isfinite(v) for v in vals):
            raise LocalizationFormatError(f"{path}:{n}: non-finite value")
        rows.append(vals)
    if not rows:
        raise LocalizationFormatError(f"{path}: no poses")
    m = np.array(rows)
    qx, qy, qz, qw = m[:, 4], m[:, 5], m[:, 6], m[:, 7]
    norm = np.sqrt(qx**2 + qy**2 + qz**2 + qw**2)
    if np.any(norm < 1e-9):
        raise LocalizationFormatError(f"{path}: zero quaternion")
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    return m[:, 0].copy(), np.stack([m[:, 1], m[:, 2], wrap_angle(yaw)], axis=1)


# --------------------------------------------------------------------------------- metrics
def _pair(est: ArrayLike, ref: ArrayLike) -> tuple[FloatArray, FloatArray]:
    e = as_pose(est, "estimate").reshape(-1, 3)
    r = as_pose(ref, "reference").reshape(-1, 3)
    if e.shape != r.shape:
        raise PoseError(f"estimate {e.shape} and reference {r.shape} differ in length")
    if len(e) == 0:
        raise PoseError("empty trajectories")
    return e, r


def align_se2(est: ArrayLike, ref: ArrayLike) -> FloatArray:
    """Least-squares SE(2) transform ``T`` (3,) with ``T ⊕ est_i ≈ ref_i`` in translation."""
    e, r = _pair(est, ref)
    me, mr = e[:, :2].mean(0), r[:, :2].mean(0)
    h = (e[:, :2] - me).T @ (r[:, :2] - mr)
    ang = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(ang), math.sin(ang)
    t = mr - np.array([[c, -s], [s, c]]) @ me
    return np.array([t[0], t[1], ang])


@dataclass(frozen=True)
class AteResult:
    """ATE statistics (m), per-pose errors (N,), and the alignment applied (3,)."""

    rmse: float
    mean: float
    median: float
    max: float
    errors: FloatArray
    alignment: FloatArray


def ate(est: ArrayLike, ref: ArrayLike, align: bool = False) -> AteResult:
    """Absolute trajectory error of (N, 3) ``est`` against ``ref`` (same indices)."""
    e, r = _pair(est, ref)
    t = align_se2(e, r) if align else np.zeros(3)
    ea = se2_compose(np.broadcast_to(t, e.shape), e)
    err = np.linalg.norm(ea[:, :2] - r[:, :2], axis=1)
    return AteResult(
        float(np.sqrt(np.mean(err**2))),
        float(err.mean()),
        float(np.median(err)),
        float(err.max()),
        err,
        t,
    )


@dataclass(frozen=True)
class RpeResult:
    """RPE: translation RMSE (m), rotation RMSE (rad), the index pairs (K, 2) and per-pair
    translation errors (K,)."""

    trans_rmse: float
    rot_rmse: float
    pairs: NDArray[np.int64]
    trans_errors: FloatArray


def rpe_pairs(ref: ArrayLike, delta: float, unit: str = "frames") -> NDArray[np.int64]:
    """Consecutive index pairs ``delta`` frames or ``delta`` metres of reference path apart."""
    r = as_pose(ref, "reference").reshape(-1, 3)
    if unit == "frames":
        step = int(delta)
        if step < 1 or step != delta:
            raise PoseError(f"delta in frames must be a positive integer, got {delta}")
        ids = np.arange(0, len(r), step)
    elif unit == "meters":
        if not delta > 0:
            raise PoseError(f"delta in metres must be positive, got {delta}")
        idl = [0]
        path = 0.0
        for i in range(1, len(r)):
            path += float(np.linalg.norm(r[i, :2] - r[i - 1, :2]))
            if path >= delta:
                idl.append(i)
                path = 0.0
        ids = np.array(idl)
    else:
        raise PoseError(f"unit must be 'frames' or 'meters', got {unit!r}")
    return np.stack([ids[:-1], ids[1:]], axis=1).astype(np.int64).reshape(-1, 2)


def rpe(est: ArrayLike, ref: ArrayLike, delta: float = 1, unit: str = "frames") -> RpeResult:
    """Relative pose error over :func:`rpe_pairs` (see the module docstring)."""
    e, r = _pair(est, ref)
    pairs = rpe_pairs(r, delta, unit)
    if len(pairs) == 0:
        raise PoseError("trajectory too short for one RPE pair")
    de = se2_between(e[pairs[:, 0]], e[pairs[:, 1]])
    dr = se2_between(r[pairs[:, 0]], r[pairs[:, 1]])
    err = se2_between(dr, de)
    t = np.linalg.norm(err[:, :2], axis=1)
    return RpeResult(
        float(np.sqrt(np.mean(t**2))), float(np.sqrt(np.mean(err[:, 2] ** 2))), pairs, t
    )


def pose_error_metrics(trajectories: Mapping[str, NDArray[np.float64]]) -> dict[str, float]:
    """Pose errors of a run's ``estimate`` (``ate``, ``ate_aligned``, ``rpe``, ``rpe_rot``)
    and ``dead_reckoning`` (same names + ``_dead_reckoning``), each (N, 3) world poses,
    against ``ground_truth``: ATE = translation RMSE (m) without alignment (the frames share
    the start pose) and with SE(2) alignment; RPE = per-step translation RMSE (m) and
    rotation RMSE (rad). Empty without a ground-truth trajectory."""
    gt = trajectories.get("ground_truth")
    if gt is None or len(gt) < 2:
        return {}
    out: dict[str, float] = {}
    for name, key in (("estimate", ""), ("dead_reckoning", "_dead_reckoning")):
        est = trajectories[name]
        out[f"ate{key}"] = ate(est, gt, align=False).rmse
        out[f"ate_aligned{key}"] = ate(est, gt, align=True).rmse
        r = rpe(est, gt)
        out[f"rpe{key}"] = r.trans_rmse
        out[f"rpe_rot{key}"] = r.rot_rmse
    return out
