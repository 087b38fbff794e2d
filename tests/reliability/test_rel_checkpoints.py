"""Checkpoint loaders never trust the file: random mutations of a small classifier or mapper
checkpoint give FormatError or the original weights, never another exception; the shipped
checkpoints load bit for bit as torch stores them."""

from __future__ import annotations

import tempfile
from pathlib import Path

import checkpoint_helpers as ck
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from semreg.errors import FormatError

_SETTINGS = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _reference(kind: str) -> dict[str, torch.Tensor]:
    with tempfile.TemporaryDirectory() as tmp:
        return ck.weights(kind, ck.load(kind, ck.small_checkpoint(Path(tmp), kind)))


_REFERENCE = {kind: _reference(kind) for kind in ("classifier", "mapper")}


def _outcome(kind: str, data: bytes) -> str:
    """'ok' (the original weights, bit for bit) or 'format'; anything else fails."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mutated.pt"
        path.write_bytes(data)
        try:
            loaded = ck.load(kind, path)
        except FormatError:
            return "format"
    got, want = ck.weights(kind, loaded), _REFERENCE[kind]
    assert got.keys() == want.keys()
    for name, w in want.items():
        assert torch.equal(got[name], w), f"a mutated file loaded other weights ({name})"
    return "ok"


@st.composite
def _mutation(draw: st.DrawFn) -> tuple[str, bytes]:
    kind = draw(st.sampled_from(["classifier", "mapper"]))
    data = bytearray(ck._bytes(kind))
    op = draw(st.sampled_from(["truncate", "flip", "flips", "zero", "splice"]))
    if op == "truncate":
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif op == "flip":
        at = draw(st.integers(0, len(data) - 1))
        data[at] ^= draw(st.integers(1, 255))
    elif op == "flips":
        for at in draw(st.lists(st.integers(0, len(data) - 1), min_size=2, max_size=8)):
            data[at] ^= 0xFF
    elif op == "zero":
        at = draw(st.integers(0, len(data) - 1))
        n = draw(st.integers(1, 4096))
        data[at : at + n] = bytes(len(data[at : at + n]))
    else:  # a run of bytes repeated elsewhere (a record header copied over another)
        a, b = draw(st.integers(0, len(data) - 64)), draw(st.integers(0, len(data) - 64))
        data[b : b + 64] = data[a : a + 64]
    return kind, bytes(data)


@_SETTINGS
@given(_mutation())
def test_mutated_checkpoint_is_refused_or_loads_the_original(m: tuple[str, bytes]) -> None:
    kind, data = m
    assert _outcome(kind, data) in ("format", "ok")


@pytest.mark.parametrize("kind", ["classifier", "mapper"])
def test_unmutated_small_checkpoint_loads(kind: str) -> None:
    assert _outcome(kind, ck._bytes(kind)) == "ok"


def test_shipped_checkpoints_load_bit_for_bit() -> None:
    from semreg.assets import __file__ as assets_init
    from semreg.classify.model import RegionClassifier
    from semreg.mapper.checkpoint import load_mapper_checkpoint

    assets = Path(assets_init).parent
    raw = torch.load(assets / "classifier_embedded.pt", map_location="cpu", weights_only=True)
    clf = RegionClassifier.load(assets / "classifier_embedded.pt")
    got = clf.backbone.state_dict()
    assert got.keys() == raw["state_dict"].keys()
    assert all(torch.equal(got[k], v) for k, v in raw["state_dict"].items())
    assert torch.equal(clf.text_raw, raw["text_features"].float())
    raw = torch.load(assets / "mapper_embedded.pt", map_location="cpu", weights_only=True)
    net, _ = load_mapper_checkpoint(assets / "mapper_embedded.pt")
    got = net.state_dict()
    for k, v in raw["state_dict"].items():  # stored float16, loaded float32: exact widening
        assert torch.equal(got[k], v.float() if v.is_floating_point() else v), k
