"""The checkpoint and dataset-shard cases of the hostile-input table (:mod:`hostile_cases`
registers them, in its order, through :func:`register`): byte-level damage, edited fields
and hostile payloads against the classifier and mapper checkpoint loaders, and shard
metadata that declares sizes it does not hold."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import checkpoint_helpers as ck
import numpy as np
import torch


def _ckpt(p: Path) -> Any:
    from semreg.classify.checkpoint import load_checkpoint

    (p / "c.pt").write_bytes(b"PK\x03\x04garbage")
    return load_checkpoint(p / "c.pt")


def _ckpt_bytes(edit: Callable[[bytes], bytes]) -> Callable[[Path, str], Any]:
    def run(p: Path, kind: str) -> Any:
        path = ck.small_checkpoint(p, kind)
        path.write_bytes(edit(path.read_bytes()))
        return ck.load(kind, path)

    return run


def _flip_in(record: str) -> Callable[[bytes], bytes]:
    """Flip one byte in the middle of the first record whose name ends with ``record``."""

    def edit(data: bytes) -> bytes:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            info = next(i for i in z.infolist() if i.filename.endswith(record))
        # the record's bytes start after its local header (30 bytes, name, extra field)
        head = data[info.header_offset : info.header_offset + 30]
        start = info.header_offset + 30 + int.from_bytes(head[26:28], "little")
        start += int.from_bytes(head[28:30], "little")
        at = start + info.file_size // 2
        return data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1 :]

    return edit


def _recompressed(data: bytes) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as z, zipfile.ZipFile(out, "w") as w:
        for info in z.infolist():
            w.writestr(info.filename, z.read(info), compress_type=zipfile.ZIP_DEFLATED)
    return out.getvalue()


def _first_weight(data: dict[str, Any]) -> str:
    return next(k for k, v in data["state_dict"].items() if v.is_floating_point() and v.ndim > 1)


def _set_weight(value: float) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        w = data["state_dict"][_first_weight(data)]
        w.view(-1)[0] = value

    return edit


def _field(name: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        data[name] = value

    return edit


def _drop_field(name: str) -> Callable[[dict[str, Any]], None]:
    return lambda data: data.pop(name)


def _drop_weight(data: dict[str, Any]) -> None:
    data["state_dict"].pop(_first_weight(data))


def _extra_weight(data: dict[str, Any]) -> None:
    data["state_dict"]["surplus.weight"] = torch.zeros(3)


def _reshaped_weight(data: dict[str, Any]) -> None:
    k = _first_weight(data)
    data["state_dict"][k] = data["state_dict"][k].reshape(-1)


def _float64_weight(data: dict[str, Any]) -> None:
    k = _first_weight(data)
    data["state_dict"][k] = data["state_dict"][k].double()


def _ckpt_edit(edit: Callable[[dict[str, Any]], Any]) -> Callable[[Path, str], Any]:
    return lambda p, kind: ck.load(kind, ck.edited(p, kind, edit))


def _ckpt_payload(p: Path, kind: str) -> Any:
    path, marker = ck.pickle_payload_file(p, kind)
    try:
        return ck.load(kind, path)
    finally:
        if marker.exists():  # the payload ran: a failure whatever was raised
            raise AssertionError("the pickle payload ran")


_CKPT_CASES: list[tuple[str, Callable[[Path, str], Any], str]] = [
    ("unchanged (control)", lambda p, kind: ck.load(kind, ck.small_checkpoint(p, kind)),
     "accepted"),
    ("truncated to half", _ckpt_bytes(lambda b: b[: len(b) // 2]), "FormatError"),
    ("truncated by one byte", _ckpt_bytes(lambda b: b[:-1]), "FormatError"),
    ("empty file", _ckpt_bytes(lambda b: b""), "FormatError"),
    ("not a zip (text)", _ckpt_bytes(lambda b: b"hello, not a checkpoint\n" * 40), "FormatError"),
    ("flipped byte in a weight record", _ckpt_bytes(_flip_in("data/0")), "FormatError"),
    ("flipped byte in data.pkl", _ckpt_bytes(_flip_in("data.pkl")), "FormatError"),
    ("records deflate-compressed", _ckpt_bytes(_recompressed), "FormatError"),
    ("format name of another kind", _ckpt_edit(_field("format", "semreg.other")), "FormatError"),
    ("format_version 99", _ckpt_edit(_field("format_version", 99)), "FormatError"),
    ("format_version a string", _ckpt_edit(_field("format_version", "1")), "FormatError"),
    ("labels reversed", _ckpt_edit(lambda d: d["labels"].reverse()), "FormatError"),
    ("labels an int", _ckpt_edit(_field("labels", 14)), "FormatError"),
    ("state_dict missing", _ckpt_edit(_drop_field("state_dict")), "FormatError"),
    ("state_dict a list", _ckpt_edit(_field("state_dict", [1, 2])), "FormatError"),
    ("a weight missing", _ckpt_edit(_drop_weight), "FormatError"),
    ("an unexpected weight", _ckpt_edit(_extra_weight), "FormatError"),
    ("a weight reshaped", _ckpt_edit(_reshaped_weight), "FormatError"),
    ("a weight float64", _ckpt_edit(_float64_weight), "FormatError"),
    ("a weight NaN", _ckpt_edit(_set_weight(float("nan"))), "FormatError"),
    ("a weight inf", _ckpt_edit(_set_weight(float("inf"))), "FormatError"),
    ("meta_json not JSON", _ckpt_edit(_field("meta_json", "{")), "FormatError"),
    ("meta_json a JSON list", _ckpt_edit(_field("meta_json", "[]")), "FormatError"),
    ("storage declaring 10**12 elements",
     lambda p, kind: ck.load(kind, ck.huge_tensor_file(p, kind, 10**12, (10**6, 10**6))),
     "FormatError"),
    ("tensor of 10**12 elements over a 4-element storage",
     lambda p, kind: ck.load(kind, ck.huge_tensor_file(p, kind, 4, (10**6, 10**6))),
     "FormatError"),
    ("pickle payload (os.system) in a field", _ckpt_payload, "FormatError"),
]  # fmt: skip

_CLF_CASES: list[tuple[str, Callable[[dict[str, Any]], Any]]] = [
    ("backbone not registered", _field("backbone", "resnet9000")),
    ("backbone_config width 10**9",
     _field("backbone_config", {"input_size": 32, "widths": [10**9, 4, 8, 8], "embed_dim": 8})),
    ("backbone_config a string", _field("backbone_config", "big")),
    ("text_features of 13 rows", lambda d: d.update(text_features=d["text_features"][:13])),
    ("tau negative", _field("tau", -1.0)),
    ("prompts an int", _field("prompts", 3)),
]  # fmt: skip


def _mapper_config(**change: Any) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        data["config_json"] = json.dumps({**json.loads(data["config_json"]), **change})

    return edit


_MAPPER_CASES: list[tuple[str, Callable[[dict[str, Any]], Any]]] = [
    ("config_json not JSON", _field("config_json", "{")),
    ("config map_size 10**6 + 1 (valid, beyond the bound)", _mapper_config(map_size=10**6 + 1)),
    ("config widths 10**6", _mapper_config(trunk_widths=[10**6, 4, 8, 8])),
    ("config of another image size", _mapper_config(image_size=64, trunk_widths=[8, 4, 8, 8])),
    ("injects features, classifier None", _field("classifier", None)),
    ("embedded classifier of another format", lambda d: d["classifier"].update(format="x")),
    ("embedded classifier weight missing",
     lambda d: d["classifier"]["state_dict"].pop(next(iter(d["classifier"]["state_dict"])))),
    ("appearance_version of another simulator", _field("appearance_version", "0-other")),
]  # fmt: skip


def _shard_spec(p: Path) -> Any:
    from semreg.data.shards import FIELD_DTYPES, META_NAME, SHARD_FORMAT_VERSION, open_shard

    meta = {"format_version": SHARD_FORMAT_VERSION, "count": 1,
            "fields": dict.fromkeys(FIELD_DTYPES, "x")}  # fmt: skip
    (p / META_NAME).write_text(json.dumps(meta))
    return open_shard(p)


def _shard_count(p: Path) -> Any:
    from semreg.data.shards import FIELD_DTYPES, META_NAME, SHARD_FORMAT_VERSION, open_shard

    fields = {k: {"dtype": v, "shape": [10**12], "crc32": 0} for k, v in FIELD_DTYPES.items()}
    meta = {"format_version": SHARD_FORMAT_VERSION, "count": 10**12, "fields": fields}
    (p / META_NAME).write_text(json.dumps(meta))
    for name in FIELD_DTYPES:
        np.save(p / f"{name}.npy", np.zeros(1, np.uint8))
    return open_shard(p, mmap=False)


def register(case: Callable[..., Callable[[Any], Any]]) -> None:
    """Register the checkpoint and dataset-shard cases with ``case`` (the table's order)."""
    case("classifier checkpoint", "zip magic then garbage", "FormatError")(_ckpt)
    for kind, run, exp in _CKPT_CASES:
        for which in ("classifier", "mapper"):
            case(f"{which} checkpoint", kind, exp)(lambda p, r=run, w=which: r(p, w))
    for kind, edit in _CLF_CASES:
        case("classifier checkpoint", kind, "FormatError")(
            lambda p, e=edit: ck.load("classifier", ck.edited(p, "classifier", e))
        )
    for kind, edit in _MAPPER_CASES:
        case("mapper checkpoint", kind, "FormatError")(
            lambda p, e=edit: ck.load("mapper", ck.edited(p, "mapper", e))
        )
    case("dataset shard", "meta.fields spec a string", "FormatError")(_shard_spec)
    case("dataset shard", "meta declaring 10**12 items", "FormatError")(_shard_count)
