"""Metrics on hand-built maps: maskAcc, ovrAcc, IoU, ECE, NLL, regridding, evaluate_map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation.metrics import (
    MapMetrics,
    MetricsError,
    evaluate,
    evaluate_map,
    expected_calibration_error,
    iou_per_class,
    mask_accuracy,
    mean_iou,
    negative_log_likelihood,
    overall_accuracy,
    regrid_labels,
)
from semreg.geometry import GridFrame
from semreg.maps import GlobalRegionMap

# A 2 x 4 house: left half class 0, right half class 1, one wall cell (-1).
GT = np.array([[0, 0, 1, 1], [0, 0, 1, -1]])
# Explored: all but the bottom-left; one mistake (top-right says 0).
PRED = np.array([[0, 0, 1, 0], [-1, 0, 1, 1]])


def test_accuracies_by_hand() -> None:
    # V = 7 cells; V ∩ E = 6 (bottom-left unexplored); correct there: 5.
    assert mask_accuracy(PRED, GT) == pytest.approx(5 / 6)
    assert overall_accuracy(PRED, GT) == pytest.approx(5 / 7)
    assert math.isnan(mask_accuracy(np.full((2, 4), -1), GT))
    assert overall_accuracy(GT, GT) == 1.0 and mask_accuracy(GT, GT) == 1.0


def test_iou_by_hand() -> None:
    # class 0: gt {00,01,10,11}; pred on V {00,01,03,11} -> I = 3, U = 5.
    # class 1: gt {02,03,12}; pred on V {02,12} (13 is a wall, ignored) -> I = 2, U = 3.
    ious = iou_per_class(PRED, GT, 3)
    np.testing.assert_allclose(ious[:2], [3 / 5, 2 / 3])
    assert math.isnan(ious[2])  # absent from the ground truth
    assert mean_iou(PRED, GT, 3) == pytest.approx((3 / 5 + 2 / 3) / 2)
    assert mean_iou(GT, GT, 3) == 1.0


def test_ece_and_nll_by_hand() -> None:
    gt = np.array([[0, 1, 0, 1]])
    probs = np.zeros((2, 1, 4))
    probs[:, 0, 0] = [0.9, 0.1]  # conf 0.9, right
    probs[:, 0, 1] = [0.9, 0.1]  # conf 0.9, wrong
    probs[:, 0, 2] = [0.6, 0.4]  # conf 0.6, right
    probs[:, 0, 3] = [0.5, 0.5]  # unexplored below
    explored = np.array([[True, True, True, False]])
    # bins of width 0.1: {0.9, 0.9}: acc 0.5 conf 0.9; {0.6}: acc 1 conf 0.6.
    expect = (2 / 3) * abs(0.5 - 0.9) + (1 / 3) * abs(1.0 - 0.6)
    assert expected_calibration_error(probs, gt, explored, n_bins=10) == pytest.approx(expect)
    nll = -(math.log(0.9) + math.log(0.1) + math.log(0.6)) / 3
    assert negative_log_likelihood(probs, gt, explored) == pytest.approx(nll)
    perfect = np.zeros((2, 1, 4))
    perfect[gt[0], 0, np.arange(4)] = 1.0
    assert expected_calibration_error(perfect, gt, np.ones((1, 4), bool)) == 0.0
    assert negative_log_likelihood(perfect, gt, np.ones((1, 4), bool)) == pytest.approx(0.0)


def test_evaluate_collects_everything() -> None:
    probs = np.zeros((3, 2, 4))
    probs[np.where(PRED >= 0, PRED, 2), np.arange(2)[:, None], np.arange(4)[None]] = 1.0
    res = evaluate(probs, PRED >= 0, GT, labels=("a", "b", "c"))
    assert isinstance(res, MapMetrics)
    assert res.mask_acc == pytest.approx(5 / 6) and res.ovr_acc == pytest.approx(5 / 7)
    assert res.per_class_iou == pytest.approx({"a": 3 / 5, "b": 2 / 3})
    assert res.num_gt_cells == 7 and res.num_explored_gt_cells == 6
    assert res.coverage == pytest.approx(6 / 7)
    assert res.nll > 0  # one confident mistake (clipped at eps)
    assert set(res.as_dict()) >= {"mask_acc", "ovr_acc", "miou", "ece", "nll"}


def test_bad_inputs_raise() -> None:
    with pytest.raises(MetricsError):
        mask_accuracy(PRED[:1], GT)
    with pytest.raises(MetricsError):
        overall_accuracy(PRED.astype(float), GT)
    with pytest.raises(MetricsError):
        iou_per_class(PRED - 2, GT, 2)
    bad = np.full((2, 2, 4), 0.7)
    with pytest.raises(MetricsError, match="sum to one"):
        negative_log_likelihood(bad, GT, PRED >= 0)
    with pytest.raises(MetricsError):
        expected_calibration_error(np.full((2, 2, 4), 0.5), GT, (PRED >= 0).astype(int))


def test_regrid_labels_on_a_shared_lattice() -> None:
    rng = np.random.default_rng(0)
    src = GridFrame(30, 40, 0.05, 1.0, 2.0)
    labels = rng.integers(-1, 14, (30, 40))
    dst = GridFrame.centered(201, 0.05)
    out = regrid_labels(labels, src, dst)
    rc = dst.world_to_cell(src.cell_to_world(np.argwhere(np.ones((30, 40)))))
    np.testing.assert_array_equal(out[rc[:, 0], rc[:, 1]], labels.ravel())
    assert (out >= 0).sum() == (labels >= 0).sum()  # everything else is fill
    back = regrid_labels(out, dst, src)
    np.testing.assert_array_equal(back, labels)
    # A destination partly outside the source gets fill there.
    shifted = GridFrame(30, 40, 0.05, 1.5, 2.0)
    part = regrid_labels(labels, src, shifted)
    np.testing.assert_array_equal(part[:, :30], labels[:, 10:])
    assert np.all(part[:, 30:] == -1)


def test_evaluate_map_against_a_house_grid() -> None:
    gmap = GlobalRegionMap(size=401)
    ego = np.zeros((16, 101, 101), np.float32)
    ego[1] = 1.0
    ego[2 + 6] = 1.0  # everything seen says "hallway"
    # Facing +y from the origin: covers x ∈ [-2.5, 2.5], y ∈ [0, 5].
    gmap.integrate(ego, np.array([0.0, 0.0, math.pi / 2]))
    house = GridFrame(200, 100, 0.05, -2.5, 4.95)  # y from 4.95 down to -5.0
    gt = np.full((200, 100), 6)
    gt[100:] = 1  # lower half (y < 0): bedroom, never seen
    res = evaluate_map(gmap, gt, house)
    assert res.mask_acc == 1.0
    assert res.ovr_acc == pytest.approx(0.5)
    assert res.per_class_iou["hallway"] == pytest.approx(1.0)  # seen exactly where it is
    assert res.per_class_iou["bedroom"] == 0.0
    assert res.nll == pytest.approx(0.0, abs=1e-6)


def test_ovr_acc_divides_by_the_navigable_area() -> None:
    # Navigable: 5 cells, one of them without a region (a doorway, gt -1) and one
    # unexplored; correct there: the three explored labelled cells other than the mistake.
    nav = np.array([[True, True, False, True], [True, False, False, True]])
    # N = {(0,0),(0,1),(0,3),(1,0),(1,3)}: (0,0) ok, (0,1) ok, (0,3) wrong (0 vs 1),
    # (1,0) unexplored, (1,3) gt -1 → 2 correct of 5.
    assert overall_accuracy(PRED, GT, nav) == pytest.approx(2 / 5)
    from evaluation.metrics import overall_accuracy_labelled

    assert overall_accuracy_labelled(PRED, GT) == pytest.approx(5 / 7)
    probs = np.zeros((2, 2, 4), np.float32)
    lab = np.where(PRED >= 0, PRED, 0)
    probs[0], probs[1] = lab == 0, lab == 1
    res = evaluate(probs, PRED >= 0, GT, labels=("a", "b"), navigable=nav)
    assert res.ovr_acc == pytest.approx(2 / 5)
    assert res.ovr_acc_labelled == pytest.approx(5 / 7)
    assert res.num_navigable_cells == 5
    with pytest.raises(MetricsError):
        overall_accuracy(PRED, GT, nav[:, :3])
