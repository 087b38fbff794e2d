"""TUM files and ATE/RPE, cross-checked against evo."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics
from evo.core.units import Unit
from evo.tools import file_interface

from localization.errors import LocalizationFormatError, PoseError
from localization.geometry import se2_compose, se2_integrate, wrap_angle
from localization.trajectory import align_se2, ate, read_tum, rpe, write_tum


def _trajs(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = np.tile([[0.23, 0.0, 0.0]] * 6 + [[0.0, 0.0, 0.35]] * 2, (12, 1))
    ref = se2_integrate((1.0, -2.0, 0.3), d)
    est = se2_integrate((1.0, -2.0, 0.3), d + rng.normal(0, [0.02, 0.01, 0.01], d.shape))
    est = se2_compose(np.broadcast_to([0.5, -0.2, 0.2], est.shape), est)  # frame offset
    return est, ref


def test_tum_roundtrip_and_evo_reads(tmp_path: Path) -> None:
    est, _ = _trajs()
    p = tmp_path / "est.tum"
    write_tum(p, est)
    ts, back = read_tum(p)
    np.testing.assert_allclose(back[:, :2], est[:, :2], atol=1e-8)
    assert np.all(np.abs(wrap_angle(back[:, 2] - est[:, 2])) < 1e-8)
    traj = file_interface.read_tum_trajectory_file(str(p))
    np.testing.assert_allclose(traj.positions_xyz[:, :2], est[:, :2], atol=1e-8)
    np.testing.assert_allclose(ts, np.arange(len(est)))


@pytest.mark.parametrize("align", [False, True])
def test_ate_matches_evo(tmp_path: Path, align: bool) -> None:
    est, ref = _trajs(1)
    write_tum(tmp_path / "e.tum", est)
    write_tum(tmp_path / "r.tum", ref)
    te = file_interface.read_tum_trajectory_file(str(tmp_path / "e.tum"))
    tr = file_interface.read_tum_trajectory_file(str(tmp_path / "r.tum"))
    if align:
        te = copy.deepcopy(te)
        te.align(tr, correct_scale=False)
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((tr, te))
    ours = ate(est, ref, align=align)
    assert ours.rmse == pytest.approx(m.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
    assert ours.max == pytest.approx(m.get_statistic(metrics.StatisticsType.max), rel=1e-6)
    if align:
        assert ours.rmse < ate(est, ref).rmse


@pytest.mark.parametrize("delta,unit", [(1, "frames"), (5, "frames"), (1.0, "meters")])
def test_rpe_matches_evo(tmp_path: Path, delta: float, unit: str) -> None:
    est, ref = _trajs(2)
    write_tum(tmp_path / "e.tum", est)
    write_tum(tmp_path / "r.tum", ref)
    te = file_interface.read_tum_trajectory_file(str(tmp_path / "e.tum"))
    tr = file_interface.read_tum_trajectory_file(str(tmp_path / "r.tum"))
    evo_unit = Unit.frames if unit == "frames" else Unit.meters
    m = metrics.RPE(
        metrics.PoseRelation.translation_part,
        delta,
        evo_unit,
        all_pairs=False,
        pairs_from_reference=True,
    )
    m.process_data((tr, te))
    ours = rpe(est, ref, delta, unit)
    assert len(ours.pairs) == len(m.error)
    assert ours.trans_rmse == pytest.approx(m.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
    mr = metrics.RPE(
        metrics.PoseRelation.rotation_angle_rad,
        delta,
        evo_unit,
        all_pairs=False,
        pairs_from_reference=True,
    )
    mr.process_data((tr, te))
    assert ours.rot_rmse == pytest.approx(mr.get_statistic(metrics.StatisticsType.rmse), rel=1e-5)


def test_alignment_recovers_a_rigid_offset() -> None:
    _, ref = _trajs()
    t = np.array([3.0, -1.0, 0.7])
    moved = se2_compose(np.broadcast_to(t, ref.shape), ref)
    a = align_se2(moved, ref)
    assert ate(moved, ref, align=True).rmse < 1e-9
    assert ate(moved, ref).rmse > 1.0
    np.testing.assert_allclose(se2_compose(a, t), 0.0, atol=1e-9)


def test_bad_files_and_inputs(tmp_path: Path) -> None:
    p = tmp_path / "x.tum"
    p.write_text("# format_version: 99\n0 0 0 0 0 0 0 1\n")
    with pytest.raises(LocalizationFormatError):
        read_tum(p)
    p.write_text("0 0 0 0 0 0 1\n")
    with pytest.raises(LocalizationFormatError):
        read_tum(p)
    p.write_text("0 0 0 0 0 0 0 nan\n")
    with pytest.raises(LocalizationFormatError):
        read_tum(p)
    p.write_text("0 0 0 0 0 0 0 1\n")  # foreign file without header reads
    assert read_tum(p)[1].shape == (1, 3)
    with pytest.raises(PoseError):
        ate(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(PoseError):
        rpe(np.zeros((3, 3)), np.zeros((3, 3)), 0.5, "frames")
