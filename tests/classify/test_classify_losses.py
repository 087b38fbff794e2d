"""Losses: MSCL against a direct loop over the issue's formula, gradients, degenerate batches."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from semreg.classify.losses import clip_pair_loss, infonce_loss, mscl_loss, supcon_loss
from semreg.errors import ClassifierError


def _unit(n: int, e: int, seed: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(n, e, generator=g, dtype=dtype), dim=1)


def _loop_mscl(img: torch.Tensor, y: list[int], text: torch.Tensor, tau: float) -> float:
    """L = Σ_i −log(1/|B(i)| Σ_{b∈B(i)} exp(φ_i·φ_b/τ) / Σ_{a∈A(i)} exp(φ_i·φ_a/τ)),
    written as plain loops over the N images + K de-duplicated texts."""
    classes = sorted(set(y))
    feats = [img[i] for i in range(len(y))] + [text[c] for c in classes]
    labels = list(y) + classes
    total = 0.0
    for i in range(len(feats)):
        a_set = [a for a in range(len(feats)) if a != i]
        b_set = [b for b in a_set if labels[b] == labels[i]]
        if not b_set:
            continue
        den = sum(math.exp(float(feats[i] @ feats[a]) / tau) for a in a_set)
        num = sum(math.exp(float(feats[i] @ feats[b]) / tau) for b in b_set) / len(b_set)
        total += -math.log(num / den)
    return total


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("tau", [0.07, 0.1, 0.5])
def test_mscl_matches_loop_formula(seed: int, tau: float) -> None:
    g = torch.Generator().manual_seed(100 + seed)
    n, c, e = 9, 6, 5
    y = torch.randint(0, c, (n,), generator=g)
    img, text = _unit(n, e, seed), _unit(c, e, seed + 50)
    got = mscl_loss(img, y, text, tau=tau, reduction="sum")
    want = _loop_mscl(img, y.tolist(), text, tau)
    assert float(got) == pytest.approx(want, rel=1e-10, abs=1e-10)
    k = len(set(y.tolist()))
    mean = mscl_loss(img, y, text, tau=tau, reduction="mean")
    # in MSCL every anchor has a positive (its label's text / that text's images)
    assert float(mean) == pytest.approx(want / (n + k), rel=1e-10)


def test_mscl_gradcheck() -> None:
    img = _unit(5, 3, 3).requires_grad_(True)
    text = _unit(4, 3, 4).requires_grad_(True)
    y = torch.tensor([0, 2, 2, 1, 0])
    assert torch.autograd.gradcheck(lambda a, b: mscl_loss(a, y, b, tau=0.3), (img, text))
    a, b = _unit(4, 3, 5).requires_grad_(True), _unit(4, 3, 6).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda u, v: clip_pair_loss(u, v, tau=0.3), (a, b))


def test_single_label_batch_is_finite_with_gradient() -> None:
    img = _unit(6, 4, 7, torch.float32).requires_grad_(True)
    text = _unit(14, 4, 8, torch.float32)
    y = torch.full((6,), 3)
    loss = mscl_loss(img, y, text, tau=0.1)
    loss.backward()
    assert torch.isfinite(loss) and img.grad is not None and torch.isfinite(img.grad).all()
    # every other anchor is a positive, so each of the 7 anchors scores −log(1/|B(i)|) = log 6
    assert loss.item() == pytest.approx(math.log(6), rel=1e-5)
    # plain SupCon on one anchor or all-unique labels: no positive at all → 0, not NaN
    z = supcon_loss(img[:1], y[:1], tau=0.1).item()
    u = supcon_loss(img, torch.arange(6), tau=0.1).item()
    assert z == 0.0 and u == 0.0


def test_all_unique_batch_is_finite() -> None:
    img = _unit(6, 4, 9, torch.float32).requires_grad_(True)
    text = _unit(14, 4, 10, torch.float32).requires_grad_(True)
    y = torch.arange(6)
    for fn in (mscl_loss, infonce_loss):
        loss = fn(img, y, text, tau=0.05)
        loss.backward()
        assert torch.isfinite(loss) and loss.item() > 0
        assert img.grad is not None and torch.isfinite(img.grad).all()


def test_infonce_symmetric_and_lower_when_aligned() -> None:
    a, b = _unit(7, 6, 11), _unit(7, 6, 12)
    assert float(clip_pair_loss(a, b, 0.1)) == pytest.approx(float(clip_pair_loss(b, a, 0.1)))
    # pairs that coincide score lower than random pairs
    assert float(clip_pair_loss(a, a, 0.1)) < float(clip_pair_loss(a, b, 0.1))
    text = _unit(14, 6, 13)
    y = torch.tensor([0, 1, 2, 3, 4, 5, 6])
    assert float(infonce_loss(a, y, text, 0.1)) == pytest.approx(
        float(clip_pair_loss(a, text[y], 0.1))
    )


def test_losses_reject_bad_input() -> None:
    img, text = _unit(4, 3, 1), _unit(14, 3, 2)
    y = torch.tensor([0, 1, 2, 3])
    with pytest.raises(ClassifierError):
        mscl_loss(img[:0], y[:0], text)
    with pytest.raises(ClassifierError):
        mscl_loss(img, y, text, tau=0.0)
    with pytest.raises(ClassifierError):
        mscl_loss(img, torch.tensor([0, 1, 2, 14]), text)
    with pytest.raises(ClassifierError):
        mscl_loss(img, y[:3], text)
    with pytest.raises(ClassifierError):
        mscl_loss(img, y, _unit(14, 5, 3))
    with pytest.raises(ClassifierError):
        infonce_loss(img, y.float(), text)
    with pytest.raises(ClassifierError):
        supcon_loss(img, y, reduction="max")
