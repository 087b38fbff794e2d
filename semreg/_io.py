"""Atomic file writes shared by every writer in semreg (maps, datasets, checkpoints).

A writer never leaves a half-written file behind: it writes to a temporary file in the
destination's folder, flushes it to disk and renames it into place (atomic on POSIX).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        # mkstemp creates 0600; give the file the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, dest)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def atomic_savez(path: str | os.PathLike[str], compress: bool = True, **arrays: Any) -> None:
    """``numpy.savez`` (compressed by default) to ``path`` atomically; ``path`` is used as is
    (no ``.npz`` suffix appended)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            if compress:
                np.savez_compressed(fh, **arrays)
            else:
                np.savez(fh, **arrays)


#: Largest array a loader reads from an ``.npz`` entry (bytes, decompressed): a header that
#: declares more is refused before anything is allocated.
MAX_ENTRY_BYTES = 4 * 1024**3


def load_npz_checked(
    path: str | os.PathLike[str], max_entry_bytes: int = MAX_ENTRY_BYTES
) -> dict[str, np.ndarray]:
    """Read every array of an ``.npz`` file without trusting it (``allow_pickle=False``).

    Each entry's ``.npy`` header is read first and its declared shape and dtype are checked
    against the entry's actual decompressed size and ``max_entry_bytes``, so a corrupt or
    hostile header cannot make numpy allocate from its numbers. Object dtypes are refused.

    Raises:
        FormatError: unreadable, not a zip archive, a non-``.npy`` entry, an unreadable or
            inconsistent header, a truncated or corrupt entry (CRC), or an entry too large.
            The message names the file and the entry.
    """
    from semreg.errors import FormatError

    p = Path(path)
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(p) as zf:
            for info in zf.infolist():
                name = info.filename
                if not name.endswith(".npy"):
                    raise FormatError(f"{p}: entry {name!r} is not an array")
                if info.file_size > max_entry_bytes:
                    raise FormatError(f"{p}: entry {name!r} is {info.file_size} bytes")
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version in ((2, 0), (3, 0)):
                        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:  # pragma: no cover - read_magic refuses other versions
                        raise FormatError(f"{p}: entry {name!r} has .npy version {version}")
                    if dtype.hasobject:
                        raise FormatError(f"{p}: entry {name!r} holds Python objects")
                    count = 1
                    for n in shape:
                        count *= int(n)
                    if count * dtype.itemsize > info.file_size:
                        raise FormatError(
                            f"{p}: entry {name!r} declares {shape} {dtype} but holds "
                            f"{info.file_size} bytes"
                        )
                    data = fh.read()
                arr = np.frombuffer(data, dtype=dtype, count=count).reshape(
                    shape, order="F" if fortran else "C"
                )
                out[name[: -len(".npy")]] = arr.copy()
    except FormatError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
        raise FormatError(f"cannot read {p}: {type(exc).__name__}: {exc}") from exc
    except Exception as exc:  # zlib.error, struct.error, …: any other failure is a corrupt file
        raise FormatError(f"{p} is corrupt: {type(exc).__name__}: {exc}") from exc
    return out
