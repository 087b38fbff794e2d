"""Output folders of a run (``semreg demo``, ``semreg map``, ``semreg map-bag``): the
manifest that marks a folder as holding a run, the refusal to write over anything else, and
the torch thread count a run uses."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from semreg.errors import PipelineError

#: The manifest of a run folder: ``kind``, ``format_version`` and the ``files`` the run wrote.
MANIFEST = "run.json"


def prepare_out_dir(out_dir: str | Path, overwrite: bool = False) -> Path:
    """Create ``out_dir`` or check it may be written: an existing run (``run.json``) or any
    other content raises :class:`PipelineError` unless ``overwrite``; with ``overwrite`` the
    files of the previous run (as listed in its manifest) are removed, nothing else."""
    import json

    d = Path(out_dir)
    if d.exists() and not d.is_dir():
        raise PipelineError(f"output path {d} exists and is not a folder")
    if d.is_dir():
        manifest = d / MANIFEST
        content = [p for p in d.iterdir() if not p.name.startswith(".")]
        if content and not overwrite:
            what = "a previous run" if manifest.exists() else f"{len(content)} other entries"
            raise PipelineError(
                f"output folder {d} already holds {what}; pass --overwrite (overwrite=True) "
                "to replace it, or choose another folder"
            )
        if overwrite and manifest.exists():
            try:
                listed = json.loads(manifest.read_text()).get("files", [])
            except (OSError, ValueError):
                listed = []
            for name in listed:
                p = d / str(name)
                if p.is_file() and p.parent == d:
                    p.unlink()
            manifest.unlink()
    d.mkdir(parents=True, exist_ok=True)
    return d


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)`` (restored afterwards; None = leave).

    One image per step is too small a workload for intra-op threads: on 2 shared cores one
    thread classified a 128² view in ~7 ms, while two threads competing with the other stages
    (and other processes) took 200–350 ms per view (measured).
    """
    if n is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(before)
