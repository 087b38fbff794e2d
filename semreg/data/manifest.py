"""The dataset manifest: identity (format and generator versions, extraction config), the seed
ranges of every split, its shards and item counts per label.

Layout of a dataset folder::

    DIR/manifest.json
    DIR/train/house_0000000/{rgb,depth,...}.npy + meta.json
    DIR/val/house_0001000/...

The manifest is the index: it lists every committed shard of every split with its item count.
It is rewritten atomically after each shard, so it never lists a shard that is not there; a
shard committed just before an interruption is picked up by the next build's scan.
"""

from __future__ import annotations

import enum
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from semreg._io import atomic_write_json
from semreg.data.shards import read_shard_meta, shard_name
from semreg.errors import DataError, FormatError
from semreg.labels import LABELS, NUM_CLASSES

FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
KIND = "semreg-observation-map-dataset"
#: Fraction of train items in the derived train-val split.
TRAIN_VAL_FRACTION = 0.05


class Split(str, enum.Enum):
    """Dataset splits. ``train`` and ``val`` are built from disjoint house-seed ranges;
    ``train-val`` is derived: a fixed ≈5 % subset of the train items."""

    TRAIN = "train"
    VAL = "val"
    TRAIN_VAL = "train-val"

    @classmethod
    def resolve(cls, value: Split | str) -> Split:
        """Map a name (``train``, ``val``, ``train-val``/``train_val``) to the Enum."""
        if isinstance(value, Split):
            return value
        key = str(value).strip().lower().replace("_", "-")
        try:
            return cls(key)
        except ValueError:
            raise DataError(
                f"unknown split {value!r}; expected one of {[s.value for s in cls]}"
            ) from None

    @property
    def stored(self) -> Split:
        """The split whose shards hold this split's items."""
        return Split.TRAIN if self is Split.TRAIN_VAL else self


BUILDABLE = (Split.TRAIN, Split.VAL)


def config_hash(config: dict[str, Any]) -> str:
    """Stable short hash of a JSON-able config dict."""
    blob = json.dumps(config, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def merge_ranges(ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Sort and merge half-open [start, stop) integer ranges."""
    out: list[tuple[int, int]] = []
    for s, e in sorted(ranges):
        if out and s <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], e))
        else:
            out.append((s, e))
    return out


def ranges_overlap(a: list[tuple[int, int]], b: list[tuple[int, int]]) -> bool:
    """True when any range of ``a`` intersects any range of ``b`` (half-open)."""
    return any(s1 < e2 and s2 < e1 for s1, e1 in a for s2, e2 in b)


@dataclass
class SplitInfo:
    """One stored split: house-seed ranges ([start, stop)), shards {house seed: item count},
    per-label item counts (label name -> count), build seconds."""

    seed_ranges: list[tuple[int, int]] = field(default_factory=list)
    shards: dict[int, int] = field(default_factory=dict)
    per_label: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LABELS, 0))
    seconds: float = 0.0
    steps: int = 0

    @property
    def items(self) -> int:
        return sum(self.shards.values())

    @property
    def houses(self) -> int:
        return len(self.shards)

    def to_json(self) -> dict[str, Any]:
        return {
            "seed_ranges": [list(r) for r in self.seed_ranges],
            "shards": {shard_name(k): v for k, v in sorted(self.shards.items())},
            "per_label": self.per_label,
            "items": self.items,
            "houses": self.houses,
            "seconds": round(self.seconds, 3),
            "steps": self.steps,
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> SplitInfo:
        try:
            return cls(
                seed_ranges=[(int(s), int(e)) for s, e in obj["seed_ranges"]],
                shards={int(k.split("_")[1]): int(v) for k, v in obj["shards"].items()},
                per_label={str(k): int(v) for k, v in obj["per_label"].items()},
                seconds=float(obj.get("seconds", 0.0)),
                steps=int(obj.get("steps", 0)),
            )
        except (KeyError, ValueError, TypeError, IndexError, AttributeError) as exc:
            raise FormatError(f"malformed split entry in manifest: {exc}") from None


@dataclass
class Manifest:
    """In-memory manifest (see module docstring)."""

    config: dict[str, Any]
    versions: dict[str, str]
    splits: dict[str, SplitInfo] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION

    @property
    def config_hash(self) -> str:
        return config_hash(self.config)

    def split(self, split: Split | str) -> SplitInfo:
        """The stored info of ``split`` (train-val → train); DataError if never built."""
        s = Split.resolve(split).stored
        if s.value not in self.splits:
            raise DataError(f"split {s.value!r} has not been built (have {sorted(self.splits)})")
        return self.splits[s.value]

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": KIND,
            "format_version": self.format_version,
            "labels": list(LABELS),
            "num_classes": NUM_CLASSES,
            "versions": self.versions,
            "config": self.config,
            "config_hash": self.config_hash,
            "train_val_fraction": TRAIN_VAL_FRACTION,
            "splits": {k: v.to_json() for k, v in sorted(self.splits.items())},
        }


def manifest_path(root: Path) -> Path:
    return Path(root) / MANIFEST_NAME


def load_manifest(root: str | Path) -> Manifest:
    """Read ``root/manifest.json``.

    Raises:
        DataError: no manifest in ``root``.
        FormatError: unreadable, of another kind, format version or label set.
    """
    path = manifest_path(Path(root))
    if not path.is_file():
        raise DataError(f"{root} holds no dataset ({MANIFEST_NAME} missing)")
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise FormatError(f"manifest {path} is unreadable: {exc}") from None
    if not isinstance(obj, dict) or obj.get("kind") != KIND:
        raise FormatError(f"{path} is not a semreg dataset manifest")
    if obj.get("format_version") != FORMAT_VERSION:
        raise FormatError(
            f"dataset {root} has format_version {obj.get('format_version')!r}; this version of "
            f"semreg reads {FORMAT_VERSION}"
        )
    if tuple(obj.get("labels", ())) != LABELS:
        raise FormatError(f"dataset {root} was built with another label set")
    try:
        splits = {k: SplitInfo.from_json(v) for k, v in obj["splits"].items()}
        return Manifest(config=obj["config"], versions=dict(obj["versions"]), splits=splits)
    except (KeyError, TypeError, AttributeError) as exc:
        raise FormatError(f"manifest {path} is malformed: {exc}") from None


def save_manifest(root: str | Path, manifest: Manifest) -> None:
    """Write the manifest atomically."""
    atomic_write_json(manifest_path(Path(root)), manifest.to_json())


def scan_split(root: str | Path, split: Split | str, info: SplitInfo) -> SplitInfo:
    """Add to ``info`` every committed shard under ``root/<split>`` it does not list yet
    (reading their metas); returns ``info``."""
    s = Split.resolve(split).stored
    d = Path(root) / s.value
    if not d.is_dir():
        return info
    for p in sorted(d.glob("house_*")):
        if not p.is_dir():
            continue
        try:
            seed = int(p.name.split("_")[1])
        except (IndexError, ValueError):
            raise FormatError(f"unexpected folder {p} in dataset split {s.value}") from None
        if seed in info.shards:
            continue
        meta = read_shard_meta(p)
        add_shard(info, seed, meta)
    return info


def add_shard(info: SplitInfo, seed: int, meta: dict[str, Any]) -> None:
    """Account a committed shard's meta into ``info``."""
    info.shards[seed] = int(meta["count"])
    for name, n in meta.get("per_label", {}).items():
        info.per_label[name] = info.per_label.get(name, 0) + int(n)
    info.seconds += float(meta.get("seconds", 0.0))
    info.steps += int(meta.get("steps", 0))
