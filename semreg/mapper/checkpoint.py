"""Versioned, atomic mapper checkpoints (one ``torch.save`` file, ``weights_only`` loadable).

Fields::

    format             "semreg.mapper"
    format_version     MAPPER_CHECKPOINT_VERSION
    labels             the label tuple the region channels follow
    appearance_version semreg.sim.APPEARANCE_VERSION of the training data (or None)
    config_json        the MapperConfig (JSON)
    state_dict         the network's weights, classifier tower excluded (float16 or float32)
    classifier         the injected classifier's own checkpoint payload (its weights as the
                       mapper used them: frozen = as shipped, finetuned = as trained), or None
    meta_json          JSON: training config, dataset, history, metrics

A checkpoint is self-contained: the mapper never needs the classifier file it was trained
with. Readers never trust the file: the archive and every tensor's declared shape and size
(:mod:`semreg._torch_file`), the header and the config (its sizes bounded) are checked
before any tensor is read; floating weights must be finite, and each weight's name, shape
and dtype must match the network built from the config before it is copied in. They refuse
another format or version, another label set, a config that does not validate, weights
that do not fit the config, NaN/inf weights, pickled objects other than plain data and
tensors, and an appearance version other than the simulator's (``check_appearance``), each
with :class:`~semreg.errors.FormatError`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from semreg._io import atomic_path
from semreg._torch_file import inspect_torch_file
from semreg.classify.checkpoint import (
    check_finite,
    check_header,
    check_weights,
    current_appearance_version,
    shape_of,
    stamped,
    validate_payload,
)
from semreg.errors import FormatError, MapperError
from semreg.labels import LABELS
from semreg.mapper.config import MapperConfig
from semreg.mapper.model import RegionMapperNet

__all__ = [
    "MAPPER_CHECKPOINT_FORMAT",
    "MAPPER_CHECKPOINT_VERSION",
    "load_mapper_checkpoint",
    "save_mapper_checkpoint",
]

MAPPER_CHECKPOINT_FORMAT = "semreg.mapper"
MAPPER_CHECKPOINT_VERSION = 1
_REQUIRED = ("labels", "appearance_version", "config_json", "state_dict", "classifier", "meta_json")
_CLASSIFIER_PREFIX = "classifier."
#: Bounds on the config fields that size the network (the shipped mapper: 128² images,
#: 101² maps, widths up to 96), so that a hostile config cannot make the loader build a
#: network of gigabytes before its weights are compared.
_MAX_SIZE = {"map_size": 1001, "width": 4096, "lift_channels": 4096, "num_classes": 256}


def _size_fields(config: MapperConfig) -> dict[str, int]:
    return {
        "map_size": config.map_size,
        "width": max(*config.trunk_widths, *config.topdown_widths),
        "lift_channels": config.lift_channels,
        "num_classes": config.num_classes,
    }


def save_mapper_checkpoint(
    path: str | os.PathLike[str],
    net: RegionMapperNet,
    meta: dict[str, Any] | None = None,
    half: bool = False,
    appearance_version: str | None = None,
) -> Path:
    """Write ``net`` atomically to ``path``; ``half`` stores floating weights as float16
    (the shipped checkpoint: half the bytes, outputs within float16 rounding)."""
    state = {
        k: v.detach().clone()
        for k, v in net.state_dict().items()
        if not k.startswith(_CLASSIFIER_PREFIX)
    }
    clf_payload = None
    if net.classifier is not None:
        clf_payload = stamped(net.classifier.payload())  # type: ignore[operator]
    if half:
        state = _halved(state)
        if clf_payload is not None:
            clf_payload["state_dict"] = _halved(clf_payload["state_dict"])
    appearance = (
        appearance_version if appearance_version is not None else (current_appearance_version())
    )
    data = {
        "format": MAPPER_CHECKPOINT_FORMAT,
        "format_version": MAPPER_CHECKPOINT_VERSION,
        "labels": list(LABELS),
        "appearance_version": appearance,
        "config_json": net.config.model_dump_json(),
        "state_dict": state,
        "classifier": clf_payload,
        "meta_json": json.dumps(meta or {}, sort_keys=True, default=str),
    }
    dest = Path(path)
    with atomic_path(dest) as tmp:
        torch.save(data, tmp)
    return dest


def _halved(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.half() if v.is_floating_point() else v for k, v in state.items()}


def load_mapper_checkpoint(
    path: str | os.PathLike[str], check_appearance: bool = True
) -> tuple[RegionMapperNet, dict[str, Any]]:
    """Read a checkpoint → (network in eval mode, float32 on CPU; meta dict)."""
    p = Path(path)
    if not p.is_file():
        raise FormatError(f"mapper checkpoint {p} does not exist")
    # the whole file is validated on its skeleton (no tensor read) before torch.load
    _validate(inspect_torch_file(p, "mapper"), p, check_appearance)
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise FormatError(f"{p} is not a readable mapper checkpoint: {exc}") from exc
    check_finite(data, str(p))
    config, payload, meta = _validate(data, p, check_appearance)
    classifier = None
    if payload is not None:
        from semreg.classify.model import RegionClassifier

        classifier = RegionClassifier.from_payload(payload, source=f"{p} (embedded classifier)")
    try:
        net = RegionMapperNet(config, classifier)
    except MapperError as exc:
        raise FormatError(f"{p}: {exc}") from exc
    expected = {k: v for k, v in net.state_dict().items() if not k.startswith(_CLASSIFIER_PREFIX)}
    check_weights(expected, data["state_dict"], str(p), allow_half=True)
    state = {k: v.float() if v.is_floating_point() else v for k, v in data["state_dict"].items()}
    if classifier is not None:
        state.update({_CLASSIFIER_PREFIX + k: v for k, v in net.classifier.state_dict().items()})  # type: ignore[union-attr]
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise FormatError(f"{p}: weights do not fit the mapper config: {exc}") from exc
    return net.eval(), meta


def _validate(
    data: Any, p: Path, check_appearance: bool
) -> tuple[MapperConfig, dict[str, Any] | None, dict[str, Any]]:
    """Every check of a mapper checkpoint that needs no weight values and no network, on
    the loaded file or on its skeleton (:class:`~semreg._torch_file.TensorSpec` for
    tensors): header, labels, appearance, config, embedded classifier, meta. Returns
    (config, classifier payload, meta)."""
    check_header(
        data, str(p), "mapper", MAPPER_CHECKPOINT_FORMAT, MAPPER_CHECKPOINT_VERSION, _REQUIRED
    )
    here = current_appearance_version()
    theirs = data["appearance_version"]
    if theirs is not None and not isinstance(theirs, str | int):
        raise FormatError(f"{p}: appearance_version must be a string or None")
    if check_appearance and here is not None and theirs is not None and str(theirs) != here:
        raise FormatError(
            f"{p} was trained on simulator appearance {theirs}, this simulator renders "
            f"appearance {here}; retrain the mapper (docs/mapper.md)"
        )
    if not isinstance(data["config_json"], str):
        raise FormatError(f"{p}: config_json must be a JSON string")
    try:
        config = MapperConfig.model_validate_json(data["config_json"])
    except Exception as exc:
        raise FormatError(f"{p} has an invalid mapper config: {exc}") from exc
    # the network is built from the config before its weights are compared: bound its size
    for name, value in _size_fields(config).items():
        if value > _MAX_SIZE[name]:
            raise FormatError(f"{p}: config {name} = {value} is beyond {_MAX_SIZE[name]}")
    if config.num_classes != len(LABELS):
        raise FormatError(f"{p} has {config.num_classes} region channels, not {len(LABELS)}")
    payload = None
    if data["classifier"] is not None:
        payload = validate_payload(data["classifier"], f"{p} (embedded classifier)")
    elif config.injects:
        raise FormatError(f"{p} injects classifier features but carries no classifier")
    if not isinstance(data["meta_json"], str):
        raise FormatError(f"{p}: meta_json must be a JSON string")
    try:
        meta = json.loads(data["meta_json"])
    except (json.JSONDecodeError, RecursionError) as exc:
        raise FormatError(f"{p} has malformed meta_json") from exc
    if not isinstance(meta, dict):
        raise FormatError(f"{p}: meta_json must hold a JSON object")
    sd = data["state_dict"]
    if not isinstance(sd, dict) or not all(shape_of(v) is not None for v in sd.values()):
        raise FormatError(f"{p}: state_dict is not a dict of named tensors")
    return config, payload, meta
