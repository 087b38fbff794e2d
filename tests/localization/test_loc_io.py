"""g2o / TORO files (GTSAM's shipped benchmarks), batch LM, LAGO, corrupt files."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest

from localization.errors import LocalizationFormatError
from localization.geometry import wrap_angle
from localization.io import (
    lago_initialize,
    optimize_batch,
    poses_of,
    read_pose_graph,
    validate_pose_graph_file,
    write_g2o,
)


def _data(name: str) -> str:
    return str(gtsam.findExampleDataFile(name))


def test_w100_counts_and_lm_reduces_error() -> None:
    graph, initial, summary = read_pose_graph(_data("w100.graph"))
    assert graph.size() == 300 and initial.size() == 100  # GTSAM's testDataset expectations
    assert summary.format == "toro" and summary.n_vertices == 100
    res = optimize_batch(graph, initial)
    assert res.final_error < 0.05 * res.initial_error
    assert res.iterations >= 1 and res.poses.shape == (100, 3)


def test_w100_30_g2o_reads() -> None:
    graph, initial, _ = read_pose_graph(_data("w100_30.g2o"))
    assert initial.size() == 30 and graph.size() > 30
    res = optimize_batch(graph, initial)
    assert res.final_error <= res.initial_error


def test_lago_matches_gtsam_reference_output() -> None:
    graph, _, _ = read_pose_graph(_data("noisyToyGraph.txt"))
    actual = lago_initialize(graph)
    _, expected, _ = read_pose_graph(_data("optimizedNoisyToyGraph.txt"))
    k_e, p_e = poses_of(expected)
    k_a, p_a = poses_of(actual)
    np.testing.assert_array_equal(k_e, k_a)
    np.testing.assert_allclose(p_a[:, :2], p_e[:, :2], atol=1e-5)
    assert np.all(np.abs(wrap_angle(p_a[:, 2] - p_e[:, 2])) < 1e-5)


def test_write_read_roundtrip(tmp_path: Path) -> None:
    graph, initial, _ = read_pose_graph(_data("noisyToyGraph.txt"))
    out = tmp_path / "out.g2o"
    write_g2o(out, graph, initial)
    g2, v2, s2 = read_pose_graph(out)
    assert g2.size() == graph.size() and s2.n_vertices == initial.size()
    np.testing.assert_allclose(poses_of(v2)[1], poses_of(initial)[1], atol=1e-5)
    assert abs(g2.error(v2) - graph.error(initial)) < 1e-3 * max(1.0, graph.error(initial))


GOOD = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n"


@pytest.mark.parametrize(
    "text",
    [
        "",
        "VERTEX_SE2 0 0 0\n",
        GOOD.replace("EDGE_SE2 0 1 1", "EDGE_SE2 0 1 x"),
        GOOD.replace("EDGE_SE2 0 1 1", "EDGE_SE2 0 1 nan"),
        GOOD.replace("EDGE_SE2 0 1", "EDGE_SE2 0 7"),
        GOOD + "VERTEX_SE2 1 2 0 0\n",
        GOOD.replace("0 0 1 0 1\n", "0 0 1 0 -1\n"),
        GOOD + "VERTEX_SE3:QUAT 2 0 0 0 0 0 0 1\n",
        GOOD + "EDGE2 0 1 1 0 0 1 0 1 1 0 0\n",
    ],
    ids=["empty", "short", "text", "nan", "undef", "dup", "info", "3d", "mixed"],
)
def test_corrupt_files_raise(tmp_path: Path, text: str) -> None:
    p = tmp_path / "bad.g2o"
    p.write_text(text)
    with pytest.raises(LocalizationFormatError):
        read_pose_graph(p)


def test_good_small_file_validates(tmp_path: Path) -> None:
    p = tmp_path / "good.g2o"
    p.write_text(GOOD)
    s = validate_pose_graph_file(p)
    assert (s.format, s.n_vertices, s.n_edges) == ("g2o", 2, 1)
    with pytest.raises(LocalizationFormatError):
        read_pose_graph(tmp_path / "missing.g2o")
