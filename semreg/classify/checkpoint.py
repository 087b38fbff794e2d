"""Versioned, atomic classifier checkpoints.

A checkpoint is one ``torch.save`` file holding only plain data and tensors (it loads with
``weights_only=True``)::

    format            "semreg.classify"
    format_version    CHECKPOINT_VERSION
    labels            the label tuple (semreg.labels.LABELS order)
    prompts           one prompt per label
    text_source       "minilm" | "table" | "openclip"
    text_features     (C, T) float32 pre-projection prompt features (no text model needed)
    backbone          registered backbone name; backbone_config: its plain-data arguments
    state_dict        the backbone's parameters and buffers
    tau               training temperature; predict_tau: temperature of predict_proba
    appearance_version  semreg.sim.APPEARANCE_VERSION of the training data (or None)
    meta_json         JSON string: training config, variant, metrics

Readers never trust the file: the archive, every tensor's declared shape and size, the
header and the weights' shapes are checked before a tensor is read (:func:`load_checkpoint`).
They refuse another format/version, another label set, missing, misshapen or NaN/inf
weights, a backbone that is not registered or does not build from its config, and any
pickled object but plain data and tensors (FormatError).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from semreg._io import atomic_path
from semreg._torch_file import TensorSpec, inspect_torch_file
from semreg.errors import ClassifierError, FormatError
from semreg.labels import LABELS

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "check_backbone_config",
    "check_finite",
    "check_header",
    "check_weights",
    "current_appearance_version",
    "load_checkpoint",
    "save_checkpoint",
    "validate_payload",
]

CHECKPOINT_FORMAT = "semreg.classify"
CHECKPOINT_VERSION = 1
_REQUIRED = (
    "labels",
    "prompts",
    "text_source",
    "text_features",
    "backbone",
    "backbone_config",
    "state_dict",
    "tau",
    "predict_tau",
    "appearance_version",
    "meta_json",
)


def current_appearance_version() -> str | None:
    """``str(semreg.sim.APPEARANCE_VERSION)`` if the simulator is importable, else None."""
    try:
        import semreg.sim as sim
    except Exception:
        return None
    value = getattr(sim, "APPEARANCE_VERSION", None)
    return None if value is None else str(value)


def stamped(payload: dict[str, Any]) -> dict[str, Any]:
    """``payload`` with the format fields; ClassifierError if a field is missing."""
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise ClassifierError(f"checkpoint payload lacks {missing}")
    return {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, **payload}


def save_checkpoint(path: str | os.PathLike[str], payload: dict[str, Any]) -> Path:
    """Write ``payload`` (the keys listed in the module docstring, without format fields)
    atomically to ``path``; returns the path."""
    data = stamped(payload)
    dest = Path(path)
    with atomic_path(dest) as tmp:
        torch.save(data, tmp)
    return dest


def load_checkpoint(
    path: str | os.PathLike[str], expect_backbone: str | None = None
) -> dict[str, Any]:
    """Read and validate a checkpoint; returns its dict (meta_json decoded into ``meta``).

    The file is never trusted: its archive and every tensor's declared dtype, shape and
    size are checked, and the header, label set, text features and the backbone config
    (integers bounded by :data:`MAX_CONFIG_INT`) are validated, before any tensor is read
    (:mod:`semreg._torch_file`); after reading, every floating weight must be finite.
    :meth:`RegionClassifier.from_payload` then compares every weight's name, shape and
    dtype with the backbone before loading it.

    Raises FormatError naming the file and the field for a missing/corrupt file, another
    format or version, another label set, missing or misshapen weights, NaN/inf weights or
    a pickled object that is not plain data; ClassifierError when ``expect_backbone`` is
    given and differs.
    """
    p = Path(path)
    if not p.is_file():
        raise FormatError(f"classifier checkpoint {p} does not exist")
    validate_payload(inspect_torch_file(p, "classifier"), str(p), expect_backbone)
    data = _torch_load(p, "classifier")
    check_finite(data, str(p))
    return validate_payload(data, str(p), expect_backbone)


def _torch_load(p: Path, kind: str) -> Any:
    """``torch.load`` of a file :func:`inspect_torch_file` has checked."""
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise FormatError(f"{p} is not a readable {kind} checkpoint: {exc}") from exc


def check_finite(data: Any, source: str, where: str = "") -> None:
    """FormatError naming the first floating tensor in ``data`` (nested dicts, lists) that
    holds NaN or inf."""
    if isinstance(data, torch.Tensor):
        if data.is_floating_point() and not _finite(data):
            raise FormatError(f"{source}: tensor {where or '(top level)'} holds NaN or inf")
    elif isinstance(data, dict):
        for k, v in data.items():
            check_finite(v, source, f"{where}.{k}" if where else str(k))
    elif isinstance(data, list | tuple):
        for i, v in enumerate(data):
            check_finite(v, source, f"{where}[{i}]")


def _finite(t: torch.Tensor) -> bool:
    # numpy's isfinite is 60x faster than torch's on CPU float16 (the shipped weights);
    # bfloat16 has no numpy type
    if t.dtype == torch.bfloat16:
        return bool(torch.isfinite(t.float()).all())
    return bool(np.isfinite(t.detach().cpu().numpy()).all())


def shape_of(x: Any) -> tuple[tuple[int, ...], str] | None:
    """(shape, dtype name) of a tensor or a :class:`TensorSpec`; None for anything else."""
    if isinstance(x, TensorSpec):
        return x.shape, x.dtype
    if isinstance(x, torch.Tensor):
        return tuple(x.shape), str(x.dtype).removeprefix("torch.")
    return None


def check_weights(
    expected: dict[str, torch.Tensor],
    given: Any,
    source: str,
    field: str = "state_dict",
    allow_half: bool = False,
) -> None:
    """``given`` (a checkpoint's weights: tensors or :class:`TensorSpec`) must hold exactly
    the names of ``expected`` (a module's ``state_dict``, e.g. built on the meta device)
    with the same shapes and dtypes (float16 for float32 where ``allow_half``: shipped
    weights may be halved); FormatError naming the field and the first difference."""
    if not isinstance(given, dict) or not all(isinstance(k, str) for k in given):
        raise FormatError(f"{source}: {field} is not a dict of named tensors")
    missing = sorted(set(expected) - set(given))
    extra = sorted(set(given) - set(expected))
    if missing or extra:
        raise FormatError(
            f"{source}: weights do not fit the config: {field} misses {missing[:5]}, "
            f"has unexpected {extra[:5]}"
        )
    for name, ref in expected.items():
        got = shape_of(given[name])
        if got is None:
            raise FormatError(f"{source}: {field}.{name} is not a tensor")
        want = (tuple(ref.shape), str(ref.dtype).removeprefix("torch."))
        ok_dtype = got[1] == want[1] or (allow_half and (got[1], want[1]) == ("float16", "float32"))
        if got[0] != want[0] or not ok_dtype:
            raise FormatError(
                f"{source}: weights do not fit the config: {field}.{name} is {got[1]} "
                f"{got[0]}, the config needs {want[1]} {want[0]}"
            )


#: Largest integer a backbone config may hold (a width, a size): larger ones would make the
#: loader build a network of a size no checkpoint of ours needs before a weight is compared.
MAX_CONFIG_INT = 8192


def check_backbone_config(data: dict[str, Any], source: str) -> None:
    """``backbone`` a name and ``backbone_config`` a dict of plain data whose integers are
    at most :data:`MAX_CONFIG_INT`; FormatError naming the field otherwise."""
    if not isinstance(data["backbone"], str) or not isinstance(data["backbone_config"], dict):
        raise FormatError(f"{source}: backbone must be a name and backbone_config a dict")

    def walk(v: Any, where: str) -> None:
        if isinstance(v, bool) or v is None or isinstance(v, str | float):
            return
        if isinstance(v, int):
            if abs(v) > MAX_CONFIG_INT:
                raise FormatError(
                    f"{source}: backbone_config.{where} = {v} is beyond {MAX_CONFIG_INT}"
                )
            return
        if isinstance(v, list | tuple):
            for i, x in enumerate(v):
                walk(x, f"{where}[{i}]")
            return
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{where}.{k}" if where else str(k))
            return
        raise FormatError(f"{source}: backbone_config.{where} is a {type(v).__name__}")

    walk(data["backbone_config"], "")


def check_header(
    data: Any, source: str, kind: str, fmt: str, version: int, required: tuple[str, ...]
) -> None:
    """The checks every semreg checkpoint shares: a dict of format ``fmt`` and
    ``format_version`` ``version``, holding the ``required`` fields and semreg's label set;
    FormatError naming ``source`` and the ``kind`` of checkpoint otherwise."""
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise FormatError(f"{source} is not a semreg {kind} checkpoint")
    if data.get("format_version") != version:
        raise FormatError(
            f"{source} has {kind} checkpoint format_version {data.get('format_version')!r}; "
            f"this semreg reads {version}"
        )
    missing = [k for k in required if k not in data]
    if missing:
        raise FormatError(f"{source} lacks {kind} checkpoint fields {missing}")
    labels = data["labels"]
    if not isinstance(labels, list | tuple) or not all(isinstance(x, str) for x in labels):
        raise FormatError(f"{source}: labels must be a list of names, got {type(labels).__name__}")
    if tuple(labels) != LABELS:
        raise FormatError(
            f"{source} was trained for labels {tuple(data['labels'])}, not semreg's {LABELS}"
        )


def validate_payload(
    data: Any, source: str = "checkpoint", expect_backbone: str | None = None
) -> dict[str, Any]:
    """Check a checkpoint dict (format, version, fields, label set, text features) as read
    from ``source`` and return it with ``meta_json`` decoded into ``meta``; the errors of
    :func:`load_checkpoint`."""
    p = source
    check_header(data, p, "classifier", CHECKPOINT_FORMAT, CHECKPOINT_VERSION, _REQUIRED)
    if expect_backbone is not None and data["backbone"] != expect_backbone:
        raise ClassifierError(
            f"{p} holds backbone {data['backbone']!r}, expected {expect_backbone!r}"
        )
    feats = shape_of(data["text_features"])
    if feats is None or len(feats[0]) != 2 or feats[0][0] != len(LABELS):
        raise FormatError(f"{p} has malformed text_features")
    prompts = data["prompts"]
    if not isinstance(prompts, list | tuple) or not all(isinstance(x, str) for x in prompts):
        raise FormatError(f"{p}: prompts must be a list of strings")
    for name in ("tau", "predict_tau"):
        v = data[name]
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not (math.isfinite(v) and v > 0)
        ):
            raise FormatError(f"{p}: {name} must be a finite number > 0, got {v!r}")
    if not isinstance(data["text_source"], str):
        raise FormatError(f"{p}: text_source must be a string")
    check_backbone_config(data, p)
    sd = data["state_dict"]
    if not isinstance(sd, dict) or not all(shape_of(v) is not None for v in sd.values()):
        raise FormatError(f"{p}: state_dict is not a dict of named tensors")
    try:
        meta = json.loads(data["meta_json"])
    except (TypeError, json.JSONDecodeError, RecursionError) as exc:
        raise FormatError(f"{p} has malformed meta_json") from exc
    if not isinstance(meta, dict):
        raise FormatError(f"{p}: meta_json must hold a JSON object")
    data["meta"] = meta
    return data
