"""Small classifier and mapper checkpoints, edited and hand-crafted ones, for the hostile
checkpoint cases and the checkpoint mutation property."""

from __future__ import annotations

import io
import os
import pickle
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import torch

#: A classifier backbone small enough to build and load in milliseconds.
SMALL_BACKBONE = {"input_size": 32, "widths": [4, 4, 8, 8], "embed_dim": 8}
#: A mapper of the same spirit (tests/mapper/mapper_helpers.py's TINY, smaller).
TINY_MAPPER = {
    "image_size": 32,
    "map_size": 21,
    "trunk_widths": (4, 4, 8, 8),
    "topdown_widths": (4, 4, 8, 8),
    "lift_channels": 4,
}


@cache
def _bytes(kind: str) -> bytes:
    """The bytes of a small saved checkpoint of ``kind`` ("classifier" or "mapper"), built
    once per process with fixed seeds."""
    from semreg.classify.model import RegionClassifier
    from semreg.mapper.checkpoint import save_mapper_checkpoint
    from semreg.mapper.config import MapperConfig
    from semreg.mapper.model import RegionMapperNet

    torch.manual_seed(0)
    clf = RegionClassifier.build(backbone_config=dict(SMALL_BACKBONE), text_source="table", seed=0)
    buf = Path(os.environ.get("TMPDIR", "/tmp")) / f"semreg-small-{os.getpid()}-{kind}.pt"
    try:
        if kind == "classifier":
            clf.save(buf)
        else:
            net = RegionMapperNet(MapperConfig.build(**TINY_MAPPER), clf)
            save_mapper_checkpoint(buf, net)
        return buf.read_bytes()
    finally:
        buf.unlink(missing_ok=True)


def small_checkpoint(folder: Path, kind: str) -> Path:
    """A small valid checkpoint of ``kind`` written to ``folder``."""
    path = folder / f"{kind}.pt"
    path.write_bytes(_bytes(kind))
    return path


def load(kind: str, path: Path) -> Any:
    """The public loader of ``kind``: the classifier, or the mapper network."""
    if kind == "classifier":
        from semreg.classify.model import RegionClassifier

        return RegionClassifier.load(path)
    from semreg.mapper.checkpoint import load_mapper_checkpoint

    return load_mapper_checkpoint(path)[0]


def weights(kind: str, loaded: Any) -> dict[str, torch.Tensor]:
    """The weights a load gave (for comparing a load with the original's)."""
    return {k: v.detach().clone() for k, v in loaded.state_dict().items()}


def edited(folder: Path, kind: str, edit: Callable[[dict[str, Any]], Any]) -> Path:
    """A small checkpoint whose loaded dict went through ``edit`` (in place) and was saved
    again with ``torch.save``."""
    path = small_checkpoint(folder, kind)
    data = torch.load(path, map_location="cpu", weights_only=True)
    edit(data)
    torch.save(data, path)
    return path


def state_dict_of(kind: str, data: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The weights dict inside a loaded checkpoint dict."""
    return data["state_dict"]


# ------------------------------------------------------------------- hand-made archives
class _StorageRef:
    """Pickled as a persistent storage reference with a declared element count."""

    def __init__(self, key: str, numel: int) -> None:
        self.key, self.numel = key, numel


class _TensorRef:
    """Pickled as torch's tensor rebuild over a :class:`_StorageRef`."""

    def __init__(self, storage: _StorageRef, size: tuple[int, ...]) -> None:
        self.storage, self.size = storage, size

    def __reduce__(self) -> Any:
        stride = tuple(
            int(torch.tensor(self.size[i + 1 :]).prod()) if i + 1 < len(self.size) else 1
            for i in range(len(self.size))
        )
        return (
            torch._utils._rebuild_tensor_v2,
            (self.storage, 0, self.size, stride, False, OrderedDict()),
        )


class _Pickler(pickle.Pickler):
    def persistent_id(self, obj: Any) -> Any:
        if isinstance(obj, _StorageRef):
            return ("storage", torch.FloatStorage, obj.key, "cpu", obj.numel)
        return None


def crafted(path: Path, payload: dict[str, Any], records: dict[str, bytes]) -> Path:
    """Write a torch-style archive by hand: ``payload`` pickled (with :class:`_TensorRef`
    for tensors and any object for a pickle payload) and ``records`` as storage records."""
    buf = io.BytesIO()
    _Pickler(buf, protocol=2).dump(payload)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", buf.getvalue())
        z.writestr("archive/version", "3\n")
        for key, data in records.items():
            z.writestr(f"archive/data/{key}", data)
    return path


def header_of(folder: Path, kind: str) -> dict[str, Any]:
    """A small checkpoint's header and plain fields, without its tensors."""
    data = torch.load(small_checkpoint(folder, kind), map_location="cpu", weights_only=True)
    return {k: v for k, v in data.items() if not isinstance(v, dict | torch.Tensor)}


def huge_tensor_file(folder: Path, kind: str, numel: int, size: tuple[int, ...]) -> Path:
    """A checkpoint whose header is valid and whose one weight declares ``numel`` elements
    of storage (its record holds 16 bytes) viewed as ``size``."""
    payload: dict[str, Any] = header_of(folder, kind)
    storage = _StorageRef("0", numel)
    payload["state_dict"] = {"w": _TensorRef(storage, size)}
    if kind == "classifier":
        payload["text_features"] = _TensorRef(storage, (1,))
        payload["backbone_config"] = dict(SMALL_BACKBONE)
    else:
        payload["classifier"] = None
    return crafted(folder / f"{kind}-huge.pt", payload, {"0": bytes(16)})


class _Run:
    """A pickle payload: unpickling it would run ``os.system`` (touching a marker file)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> Any:
        return (os.system, (f"touch {self.marker}",))


def pickle_payload_file(folder: Path, kind: str) -> tuple[Path, Path]:
    """A checkpoint with a valid header whose ``meta_json`` is a pickle payload; returns
    (file, marker the payload would create)."""
    marker = folder / "payload-ran"
    payload: dict[str, Any] = header_of(folder, kind)
    payload["meta_json"] = _Run(marker)
    return crafted(folder / f"{kind}-payload.pt", payload, {}), marker
