"""File I/O: atomic text writes, g2o / TORO pose-graph files, batch Levenberg–Marquardt.

Pose-graph files are the community formats (no ``format_version`` can be added without
breaking other readers): g2o ``VERTEX_SE2`` / ``EDGE_SE2`` and TORO ``VERTEX2`` / ``EDGE2``
(2-D only). :func:`read_pose_graph` validates every line *before* handing the file to GTSAM
(``gtsam.readG2o`` / ``gtsam.load2D`` skip or misread malformed lines silently) and raises
:class:`LocalizationFormatError` naming the line.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
from numpy.typing import NDArray

from localization.errors import LocalizationFormatError

FloatArray = NDArray[np.float64]


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder, fsync, rename."""
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


#: Largest vertex id accepted: gtsam stores keys as 64-bit integers, and a larger id made
#: its reader raise a bare ``RuntimeError`` instead of a format error.
MAX_VERTEX_ID = 2**63 - 1

# (tag → (number of tokens including the tag, indices of integer ids, info diagonal indices))
_TAGS: dict[str, tuple[int, tuple[int, ...], tuple[int, ...]]] = {
    "VERTEX_SE2": (5, (1,), ()),
    "VERTEX2": (5, (1,), ()),
    "VERTEX_XY": (4, (1,), ()),
    "EDGE_SE2": (12, (1, 2), (6, 9, 11)),
    "EDGE2": (12, (1, 2), (6, 8, 9)),
    "EDGE_SE2_XY": (8, (1, 2), (5, 7)),
    "EQUIV": (3, (1, 2), ()),
}


def _info_ok(tag: str, tok: list[str]) -> bool:
    """Positive information diagonal in g2o order (I11 I12 I13 I22 I23 I33) or, for TORO
    tags (files in the wild use both), TORO order (I11 I12 I22 I33 I13 I23)."""
    if tag == "EDGE_SE2_XY":
        return float(tok[5]) > 0 and float(tok[7]) > 0
    g2o_ok = all(float(tok[i]) > 0 for i in (6, 9, 11))
    toro_ok = tag == "EDGE2" and all(float(tok[i]) > 0 for i in (6, 8, 9))
    return g2o_ok or toro_ok


@dataclass(frozen=True)
class GraphFileSummary:
    """What :func:`validate_pose_graph_file` found: format ("g2o" or "toro"), counts."""

    format: str
    n_vertices: int
    n_edges: int


def validate_pose_graph_file(path: str | os.PathLike[str]) -> GraphFileSummary:
    """Check a 2-D g2o/TORO file line by line; :class:`LocalizationFormatError` on the first
    problem (unreadable, unknown or 3-D tag, wrong token count, non-numeric or non-finite
    value, non-positive information, duplicate vertex, edge to an undefined vertex, empty)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LocalizationFormatError(f"cannot read pose-graph file {path}: {exc}") from exc
    vertices: set[int] = set()
    edges: list[tuple[int, int, int]] = []
    toro = g2o = False
    for n, line in enumerate(text.splitlines(), start=1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        tag = tok[0]
        if tag not in _TAGS:
            raise LocalizationFormatError(f"{path}:{n}: unknown or non-2-D tag {tag!r}")
        count, ids, diag = _TAGS[tag]
        if len(tok) != count and not (tag == "EQUIV" and len(tok) >= count):
            raise LocalizationFormatError(
                f"{path}:{n}: {tag} needs {count - 1} values, got {len(tok) - 1}"
            )
        try:
            nums = [float(x) for x in tok[1:count]]
            keys = [int(tok[i]) for i in ids]
        except ValueError as exc:
            raise LocalizationFormatError(f"{path}:{n}: non-numeric value in {tag}") from exc
        if not all(math.isfinite(v) for v in nums):
            raise LocalizationFormatError(f"{path}:{n}: non-finite value in {tag}")
        if any(k < 0 for k in keys):
            raise LocalizationFormatError(f"{path}:{n}: negative id in {tag}")
        if any(k > MAX_VERTEX_ID for k in keys):
            raise LocalizationFormatError(
                f"{path}:{n}: id in {tag} beyond {MAX_VERTEX_ID} (gtsam keys are 64-bit)"
            )
        if diag and not _info_ok(tag, tok):
            raise LocalizationFormatError(f"{path}:{n}: non-positive information in {tag}")
        toro |= tag in ("VERTEX2", "EDGE2")
        g2o |= tag in ("VERTEX_SE2", "EDGE_SE2", "VERTEX_XY", "EDGE_SE2_XY")
        if tag.startswith("VERTEX"):
            if keys[0] in vertices:
                raise LocalizationFormatError(f"{path}:{n}: duplicate vertex {keys[0]}")
            vertices.add(keys[0])
        elif tag != "EQUIV":
            edges.append((n, keys[0], keys[1]))
    if toro and g2o:
        raise LocalizationFormatError(f"{path}: mixes TORO and g2o tags")
    if not vertices and not edges:
        raise LocalizationFormatError(f"{path}: no vertices or edges")
    if vertices:
        for n, i, j in edges:
            if i not in vertices or j not in vertices:
                raise LocalizationFormatError(f"{path}:{n}: edge {i}-{j} to an undefined vertex")
    return GraphFileSummary("toro" if toro else "g2o", len(vertices), len(edges))


def read_pose_graph(
    path: str | os.PathLike[str],
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, GraphFileSummary]:
    """Validate and load a 2-D g2o (``gtsam.readG2o``) or TORO (``gtsam.load2D``) file →
    ``(graph, initial values, summary)``. The graph has no prior (gauge) factor."""
    summary = validate_pose_graph_file(path)
    p = str(path)
    if summary.format == "toro":
        graph, initial = gtsam.load2D(p)
    else:
        graph, initial = gtsam.readG2o(p, False)
    return graph, initial, summary


def write_g2o(
    path: str | os.PathLike[str], graph: gtsam.NonlinearFactorGraph, values: gtsam.Values
) -> None:
    """Write ``graph`` and ``values`` as a g2o file (``gtsam.writeG2o``) atomically."""
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".g2o", dir=dest.parent)
    os.close(fd)
    try:
        gtsam.writeG2o(graph, values, tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def poses_of(values: gtsam.Values) -> tuple[NDArray[np.int64], FloatArray]:
    """Pose2 values → ``(keys (N,), poses (N, 3))`` sorted by key."""
    keys = sorted(int(k) for k in values.keys())
    poses = np.array(
        [[values.atPose2(k).x(), values.atPose2(k).y(), values.atPose2(k).theta()] for k in keys]
    )
    return np.array(keys, dtype=np.int64), poses.reshape(-1, 3)


@dataclass(frozen=True)
class BatchResult:
    """Batch optimisation: ``values`` (gtsam.Values), ``keys``/``poses`` (N,), (N, 3), the
    graph error (0.5 Σ ‖whitened residual‖²) before and after, LM iterations."""

    values: gtsam.Values
    keys: NDArray[np.int64]
    poses: FloatArray
    initial_error: float
    final_error: float
    iterations: int


def with_prior(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3),
) -> gtsam.NonlinearFactorGraph:
    """A copy of ``graph`` with a prior on the lowest key at its value (fixes the gauge)."""
    g = gtsam.NonlinearFactorGraph(graph)
    k0 = min(int(k) for k in values.keys())
    g.add(
        gtsam.PriorFactorPose2(
            k0, values.atPose2(k0), gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, float))
        )
    )
    return g


def optimize_batch(
    graph: gtsam.NonlinearFactorGraph,
    initial: gtsam.Values,
    add_prior: bool = True,
    max_iterations: int = 100,
    relative_error_tol: float = 1e-5,
) -> BatchResult:
    """Levenberg–Marquardt on ``graph`` from ``initial``; a gauge prior is added on the lowest
    key when ``add_prior``."""
    g = with_prior(graph, initial) if add_prior else graph
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_error_tol)
    opt = gtsam.LevenbergMarquardtOptimizer(g, initial, params)
    result = opt.optimize()
    keys, poses = poses_of(result)
    return BatchResult(
        result, keys, poses, float(g.error(initial)), float(g.error(result)), int(opt.iterations())
    )


def lago_initialize(
    graph: gtsam.NonlinearFactorGraph,
    prior_variances: tuple[float, float, float] = (1e-2, 1e-2, 1e-4),
) -> gtsam.Values:
    """LAGO linear initialisation (``gtsam.lago.initialize``) with a prior on key 0 at the
    identity (GTSAM's own test convention)."""
    g = gtsam.NonlinearFactorGraph(graph)
    g.add(
        gtsam.PriorFactorPose2(
            0,
            gtsam.Pose2(),
            gtsam.noiseModel.Diagonal.Variances(np.asarray(prior_variances, float)),
        )
    )
    return gtsam.lago.initialize(g)
