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

Readers refuse another format/version (FormatError) and another label set (LabelError via
FormatError); a backbone name that is not registered is a ClassifierError.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from semreg._io import atomic_path
from semreg.errors import ClassifierError, FormatError
from semreg.labels import LABELS

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "check_header",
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

    Raises FormatError for a missing/corrupt file, another format or version, or another
    label set; ClassifierError when ``expect_backbone`` is given and differs.
    """
    p = Path(path)
    if not p.is_file():
        raise FormatError(f"classifier checkpoint {p} does not exist")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise FormatError(f"{p} is not a readable classifier checkpoint: {exc}") from exc
    return validate_payload(data, str(p), expect_backbone)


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
    if tuple(data["labels"]) != LABELS:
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
    feats = data["text_features"]
    if not isinstance(feats, torch.Tensor) or feats.ndim != 2 or feats.shape[0] != len(LABELS):
        raise FormatError(f"{p} has malformed text_features")
    try:
        data["meta"] = json.loads(data["meta_json"])
    except (TypeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{p} has malformed meta_json") from exc
    return data
