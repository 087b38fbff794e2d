"""Read the structure of a ``torch.save`` file without building a tensor, so that a
checkpoint loader can validate a hostile file before it allocates anything.

A ``torch.save`` file is a zip archive of stored (uncompressed) records: ``<name>/data.pkl``,
the pickled object whose tensors are persistent references ``('storage', <dtype>Storage,
key, location, numel)`` rebuilt by ``torch._utils._rebuild_tensor_v2``, and one record
``<name>/data/<key>`` of raw bytes per storage. :func:`inspect_torch_file` checks the archive
(records inside the file, CRCs, sizes within bounds), unpickles ``data.pkl`` with a loader
that knows only plain data, ``OrderedDict`` and those two torch names (any other global,
e.g. a pickle payload, is refused), and returns the object with a :class:`TensorSpec` in
place of every tensor: dtype, shape, and a declared size checked against its record. Memory
used is bounded by the ``data.pkl`` record (at most ``MAX_PICKLE_BYTES``); nothing is read
from the storages but their CRCs, in 1 MiB chunks.
"""

from __future__ import annotations

import io
import math
import os
import pickle
import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from semreg.errors import FormatError

__all__ = ["MAX_CHECKPOINT_BYTES", "MAX_PICKLE_BYTES", "TensorSpec", "inspect_torch_file"]

#: Largest checkpoint accepted (bytes of all records): the shipped ones are 3-4 MB, an
#: open_clip ViT-B/16 image tower in float32 is 0.35 GB.
MAX_CHECKPOINT_BYTES = 2 * 1024**3
#: Largest ``data.pkl`` record: the shipped mapper's is 58 KB.
MAX_PICKLE_BYTES = 64 * 1024**2
#: Most records in one archive (the shipped mapper has 483).
MAX_RECORDS = 100_000

#: torch's storage class names (the pickled globals) → (dtype name, bytes per element).
_STORAGES = {
    "FloatStorage": ("float32", 4),
    "DoubleStorage": ("float64", 8),
    "HalfStorage": ("float16", 2),
    "BFloat16Storage": ("bfloat16", 2),
    "LongStorage": ("int64", 8),
    "IntStorage": ("int32", 4),
    "ShortStorage": ("int16", 2),
    "CharStorage": ("int8", 1),
    "ByteStorage": ("uint8", 1),
    "BoolStorage": ("bool", 1),
}


@dataclass(frozen=True)
class TensorSpec:
    """A tensor as the file declares it: ``dtype`` name (``"float32"`` …), ``shape``, its
    storage record ``key`` and that storage's element count (checked against the record)."""

    dtype: str
    shape: tuple[int, ...]
    key: str
    storage_numel: int

    @property
    def numel(self) -> int:
        return math.prod(self.shape)

    @property
    def is_floating_point(self) -> bool:
        return self.dtype in ("float32", "float64", "float16", "bfloat16")


@dataclass(frozen=True)
class _StorageType:
    dtype: str
    itemsize: int


@dataclass(frozen=True)
class _Storage:
    dtype: str
    key: str
    numel: int


class _SkeletonUnpickler(pickle.Unpickler):
    """Unpickles a torch ``data.pkl`` into plain data and :class:`TensorSpec`."""

    def __init__(self, data: bytes, source: str, sizes: dict[str, int]) -> None:
        super().__init__(io.BytesIO(data))
        self.source = source
        self.sizes = sizes  # storage key → its record's size in bytes

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) == ("collections", "OrderedDict"):
            return OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return self._rebuild
        if module == "torch" and name in _STORAGES:
            return _StorageType(*_STORAGES[name])
        raise FormatError(
            f"{self.source} pickles {module}.{name}; a checkpoint holds only tensors and "
            "plain data (refused before anything is run)"
        )

    def persistent_load(self, pid: Any) -> _Storage:
        ok = (
            isinstance(pid, tuple)
            and len(pid) == 5
            and pid[0] == "storage"
            and isinstance(pid[1], _StorageType)
            and isinstance(pid[2], str)
            and isinstance(pid[4], int)
            and pid[4] >= 0
        )
        if not ok:
            raise FormatError(f"{self.source} has a malformed tensor storage reference")
        stype, key, numel = pid[1], pid[2], pid[4]
        if key not in self.sizes:
            raise FormatError(f"{self.source} has no record for tensor storage {key!r}")
        if numel * stype.itemsize != self.sizes[key]:
            raise FormatError(
                f"{self.source}: tensor storage {key!r} declares {numel} {stype.dtype} "
                f"elements ({numel * stype.itemsize} bytes) but its record holds "
                f"{self.sizes[key]} bytes"
            )
        return _Storage(stype.dtype, key, numel)

    def _rebuild(self, storage: Any, offset: Any, size: Any, stride: Any, *rest: Any) -> Any:
        ints = (int,)
        ok = (
            isinstance(storage, _Storage)
            and isinstance(offset, ints)
            and offset >= 0
            and isinstance(size, tuple)
            and isinstance(stride, tuple)
            and len(size) == len(stride) <= 16
            and all(isinstance(v, ints) and v >= 0 for v in (*size, *stride))
        )
        if not ok:
            raise FormatError(f"{self.source} has a malformed tensor (size/stride/offset)")
        shape = tuple(int(s) for s in size)
        if math.prod(shape) > 0:
            last = offset + sum((s - 1) * st for s, st in zip(shape, stride, strict=True))
            if last >= storage.numel:
                raise FormatError(
                    f"{self.source}: a tensor of shape {shape} reaches element {last} of a "
                    f"storage of {storage.numel}"
                )
        return TensorSpec(storage.dtype, shape, storage.key, storage.numel)


def _check_crc(z: zipfile.ZipFile, info: zipfile.ZipInfo) -> None:
    with z.open(info) as f:  # zipfile checks the CRC when the record is read to its end
        while f.read(1 << 20):
            pass


def inspect_torch_file(
    path: str | os.PathLike[str], kind: str, max_bytes: int = MAX_CHECKPOINT_BYTES
) -> Any:
    """The object of a ``torch.save`` file with :class:`TensorSpec` for its tensors, read
    without allocating more than its ``data.pkl`` record. :class:`FormatError` naming the
    file (and the ``kind`` of checkpoint) for anything but a well-formed archive within
    ``max_bytes``: not a zip, truncated, a record's CRC wrong, compressed or overlapping
    records, a storage whose declared size differs from its record, a pickled global other
    than torch's tensor rebuild (e.g. a pickle payload)."""
    p = Path(path)
    source = f"{kind} checkpoint {p}"
    try:
        length = p.stat().st_size
        with zipfile.ZipFile(p) as z:
            infos = z.infolist()
            if len(infos) > MAX_RECORDS:
                raise FormatError(f"{source} has {len(infos)} records (> {MAX_RECORDS})")
            total = 0
            for info in infos:
                if info.compress_type != zipfile.ZIP_STORED:
                    raise FormatError(f"{source}: record {info.filename} is compressed")
                if info.header_offset + info.file_size > length:
                    raise FormatError(
                        f"{source}: record {info.filename} declares {info.file_size} bytes "
                        "past the end of the file"
                    )
                total += info.file_size
            if total > max_bytes:
                raise FormatError(f"{source} holds {total} bytes (> {max_bytes})")
            pkl = [i for i in infos if i.filename.endswith("/data.pkl")]
            if len(pkl) != 1:
                raise FormatError(f"{source} is not a torch.save archive (no data.pkl)")
            prefix = pkl[0].filename[: -len("data.pkl")]
            if pkl[0].file_size > MAX_PICKLE_BYTES:
                raise FormatError(
                    f"{source}: data.pkl is {pkl[0].file_size} bytes (> {MAX_PICKLE_BYTES})"
                )
            for info in infos:
                _check_crc(z, info)
            sizes = {
                i.filename[len(prefix) + len("data/") :]: i.file_size
                for i in infos
                if i.filename.startswith(prefix + "data/")
            }
            data = z.read(pkl[0])
    except FormatError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError) as exc:
        raise FormatError(f"{source} is not a readable torch archive: {exc}") from exc
    try:
        return _SkeletonUnpickler(data, source, sizes).load()
    except FormatError:
        raise
    except Exception as exc:  # any malformed pickle stream: the unpickler runs nothing
        raise FormatError(f"{source} has a malformed data.pkl: {exc}") from exc
