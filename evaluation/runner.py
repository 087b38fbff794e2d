"""The evaluation suite's run engine: one atomic JSON per finished run, resumable, two executors.

A **run** is ``(experiment, house, seed, setting)``: one shared episode (or a few) whose
result is a JSON-ready dict. An :class:`Experiment` names its settings, groups them into
phases (a later phase may read an earlier phase's runs: the paired runs replay the clean
run's actions), computes one run from plain data, and aggregates finished runs.

The output folder::

    DIR/manifest.json      {format_version, experiment, config, config_hash}
    DIR/runs/<id>.json     one per finished run: {format_version, experiment, config_hash,
                           key: {house, seed, setting}, result}
    DIR/runs/<id>.maps.npz optional label grids for figures (written before its JSON)
    DIR/summary.{json,csv,md}, DIR/figures/*.png    regenerated from whatever runs exist

A folder holding another experiment or config is refused (even with ``resume``); one
holding this experiment's runs needs ``resume=True``; a folder with files but no manifest
is refused. A run file that does not parse, or whose key or hash disagree with its name and
the manifest, is reported (:attr:`RunReport.corrupt`) and recomputed. Because a run's JSON is
written atomically after it finished, a killed sweep loses at most the runs in flight and
duplicates none.

Executors: ``local`` (a process pool of ``workers`` processes; ``workers=1`` runs inline)
and ``ray`` (optional extra; ``address`` of a cluster, or a local instance), both calling the
same :func:`execute_run`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from evaluation.run_key import RunKey
from semreg._io import atomic_write_json
from semreg.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = [
    "EXECUTORS",
    "Experiment",
    "RunFolder",
    "RunFolderError",
    "RunKey",
    "RunReport",
    "config_hash",
    "execute_run",
    "resummarize",
    "run_experiment",
]

FORMAT_VERSION = 1
EXECUTORS: tuple[str, ...] = ("local", "ray")


class RunFolderError(ConfigError):
    """An output folder that belongs to another experiment or config, or holds runs that
    may not be overwritten."""


class Experiment(Protocol):
    """What the engine needs of an experiment (see :mod:`evaluation.experiments.suite`)."""

    name: str
    config: dict[str, Any]

    def phases(self) -> list[list[str]]:
        """Setting names per phase; a phase starts once the previous one finished."""
        ...

    def inputs(self, key: RunKey, done: Mapping[RunKey, dict[str, Any]]) -> dict[str, Any]:
        """Plain data a run needs from earlier runs (e.g. the clean run's actions)."""
        ...

    def shared(self, folder: Path | None) -> dict[str, Any]:
        """Plain data every run needs, prepared once by the caller (e.g. trained weights)."""
        ...

    def summarize(self, runs: Mapping[RunKey, dict[str, Any]]) -> dict[str, Any]:
        """Aggregate of finished runs: ``{"tables": {name: [rows]}, "markdown": str}``."""
        ...


def config_hash(experiment: str, config: Mapping[str, Any]) -> str:
    """SHA-256 (16 hex digits) of the experiment name and its canonical JSON config."""
    blob = json.dumps({"experiment": experiment, "config": config}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class RunReport:
    """What :func:`run_experiment` did: ``runs`` (every finished run's result by key),
    ``computed`` / ``reused`` keys, ``corrupt`` run files found (recomputed), ``summary``
    (the experiment's aggregate of ``runs``) and the ``folder``."""

    runs: dict[RunKey, dict[str, Any]]
    computed: list[RunKey] = field(default_factory=list)
    reused: list[RunKey] = field(default_factory=list)
    corrupt: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    folder: Path | None = None


class RunFolder:
    """An output folder checked against ``experiment``/``config`` (module docstring).

    Construction validates and creates nothing; :meth:`open` writes the manifest.
    """

    def __init__(
        self, path: str | Path, experiment: str, config: Mapping[str, Any], resume: bool
    ) -> None:
        self.path = Path(path)
        self.experiment = experiment
        self.config = json.loads(json.dumps(dict(config)))
        self.hash = config_hash(experiment, self.config)
        manifest = self.path / "manifest.json"
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path} is a file, not an output folder")
        if manifest.is_file():
            try:
                m = json.loads(manifest.read_text())
                theirs = (m["experiment"], m["config_hash"])
            except (json.JSONDecodeError, KeyError, TypeError) as exc:
                raise RunFolderError(f"{manifest} is unreadable ({exc})") from exc
            if theirs[0] != experiment:
                raise RunFolderError(
                    f"{self.path} holds experiment {theirs[0]!r}, not {experiment!r}"
                )
            if theirs[1] != self.hash:
                raise RunFolderError(
                    f"{self.path} holds {experiment!r} runs of another config (hash {theirs[1]}"
                    f", this one {self.hash}); use another --out"
                )
            if not resume and any(self.runs_dir.glob("*.json")):
                raise RunFolderError(f"{self.path} already holds runs; pass --resume")
        elif self.path.is_dir() and any(self.path.iterdir()):
            raise RunFolderError(f"{self.path} is not empty and holds no evaluation manifest")

    @property
    def runs_dir(self) -> Path:
        """``DIR/runs``."""
        return self.path / "runs"

    def open(self) -> RunFolder:
        """Create the folder and write the manifest (atomic)."""
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(
            self.path / "manifest.json",
            {
                "format_version": FORMAT_VERSION,
                "experiment": self.experiment,
                "config": self.config,
                "config_hash": self.hash,
            },
        )
        return self

    def run_path(self, key: RunKey) -> Path:
        """``DIR/runs/<id>.json``."""
        return self.runs_dir / f"{key.run_id}.json"

    def write(self, key: RunKey, result: Mapping[str, Any]) -> Path:
        """Write one finished run atomically."""
        p = self.run_path(key)
        atomic_write_json(
            p,
            {
                "format_version": FORMAT_VERSION,
                "experiment": self.experiment,
                "config_hash": self.hash,
                "key": key.as_dict(),
                "result": dict(result),
            },
        )
        return p

    def read(self, key: RunKey) -> dict[str, Any] | None:
        """The run's result, None when absent; raises :class:`RunFolderError` when the file
        is corrupt or belongs elsewhere."""
        p = self.run_path(key)
        if not p.is_file():
            return None
        try:
            d = json.loads(p.read_text())
            ok = (
                d["format_version"] == FORMAT_VERSION
                and d["experiment"] == self.experiment
                and d["config_hash"] == self.hash
                and d["key"] == key.as_dict()
                and isinstance(d["result"], dict)
            )
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise RunFolderError(f"run file {p.name} is corrupt ({type(exc).__name__})") from exc
        if not ok:
            raise RunFolderError(f"run file {p.name} does not match this folder's manifest")
        return dict(d["result"])

    def finished(self) -> dict[RunKey, dict[str, Any]]:
        """Every valid run file in the folder (corrupt ones skipped with a warning)."""
        out: dict[RunKey, dict[str, Any]] = {}
        for p in sorted(self.runs_dir.glob("*.json")):
            try:
                d = json.loads(p.read_text())
                key = RunKey(
                    str(d["key"]["setting"]), int(d["key"]["house"]), int(d["key"]["seed"])
                )
                res = self.read(key)
            except (RunFolderError, json.JSONDecodeError, KeyError, TypeError, OSError) as exc:
                log.warning("skipping %s: %s", p.name, exc)
                continue
            if res is not None and self.run_path(key) == p:
                out[key] = res
        return out


# ------------------------------------------------------------------------------ execution
_MODELS_CACHE: dict[str, Any] = {}


def execute_run(
    experiment: str,
    config: dict[str, Any],
    key: dict[str, Any],
    inputs: dict[str, Any],
    shared: dict[str, Any],
) -> dict[str, Any]:
    """Compute one run from plain data (what every executor calls; picklable arguments).

    The experiment is rebuilt from its name and config; its models are cached per process,
    so a worker loads them once for all its runs."""
    import torch

    from evaluation.experiments.suite import make_experiment

    # One thread per run: the executor parallelises over runs.
    torch.set_num_threads(1)
    exp = make_experiment(experiment, **config)
    return exp.run(RunKey(key["setting"], key["house"], key["seed"]), inputs, shared, _MODELS_CACHE)


def _phase_jobs(
    exp: Experiment,
    keys: Sequence[RunKey],
    done: Mapping[RunKey, dict[str, Any]],
    shared: dict[str, Any],
) -> list[tuple[RunKey, tuple[Any, ...]]]:
    return [(k, (exp.name, exp.config, k.as_dict(), exp.inputs(k, done), shared)) for k in keys]


def _run_local(
    jobs: list[tuple[RunKey, tuple[Any, ...]]],
    workers: int,
    on_done: Callable[[RunKey, dict[str, Any]], None],
) -> None:
    if workers <= 1:
        for key, args in jobs:
            on_done(key, execute_run(*args))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn: a fresh interpreter per worker, no torch/OpenMP state inherited by fork.
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(execute_run, *args): key for key, args in jobs}
        for fut in as_completed(futs):
            on_done(futs[fut], fut.result())


def _run_ray(
    jobs: list[tuple[RunKey, tuple[Any, ...]]],
    workers: int,
    address: str | None,
    on_done: Callable[[RunKey, dict[str, Any]], None],
) -> None:
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(
            "the ray executor needs the 'ray' extra: pip install 'semreg[ray]'"
        ) from exc
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:
            # A local instance: its workers import this checkout, as the driver does.
            # Ray starts its workers niced by default; on a machine shared with other jobs a
            # local instance's runs would then starve behind them.
            os.environ.setdefault("RAY_worker_niceness", "0")
            root = str(Path(__file__).resolve().parents[1])
            path = os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]).strip(os.pathsep)
            ray.init(
                num_cpus=max(1, workers),
                include_dashboard=False,
                log_to_driver=False,
                runtime_env={"env_vars": {"PYTHONPATH": path, "OMP_NUM_THREADS": "1"}},
            )
        started = True
    try:
        # No silent retries: a run that raises is an error to report, not to repeat.
        remote = ray.remote(num_cpus=1, max_retries=0)(execute_run)
        refs = {remote.remote(*args): key for key, args in jobs}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                on_done(refs[r], ray.get(r))
    finally:
        if started:
            ray.shutdown()


def run_experiment(
    exp: Experiment,
    houses: Sequence[int],
    seeds: Sequence[int] = (0,),
    *,
    out: str | Path | None = None,
    resume: bool = False,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    settings: Iterable[str] | None = None,
    progress: bool = True,
) -> RunReport:
    """Run every ``(setting, house, seed)`` of ``exp`` not yet finished in ``out``.

    ``settings`` restricts the run to some setting names (others in the folder stay); the
    summary is rebuilt from every finished run in the folder. Raises :class:`ConfigError`
    / :class:`RunFolderError` before anything is written.
    """
    if executor not in EXECUTORS:
        raise ConfigError(f"unknown executor {executor!r}; known: {list(EXECUTORS)}")
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if not houses or not seeds:
        raise ConfigError("at least one house and one seed are needed")
    phases = exp.phases()
    known = [s for p in phases for s in p]
    chosen = set(known if settings is None else settings)
    bad = sorted(chosen - set(known))
    if bad:
        raise ConfigError(f"unknown settings {bad}; known: {known}")
    folder = RunFolder(out, exp.name, exp.config, resume) if out is not None else None
    if folder is not None:
        folder.open()
    report = RunReport(runs={}, folder=None if folder is None else folder.path)
    done = report.runs
    if folder is not None:
        done.update(folder.finished())
    shared = exp.shared(None if folder is None else folder.path)
    bar = None
    todo_all: list[list[RunKey]] = []
    for phase in phases:
        # A setting needed by a later chosen phase (paired runs need the clean ones) runs too.
        keys = [RunKey(s, int(h), int(sd)) for s in phase for h in houses for sd in seeds]
        todo_all.append(keys)
    needed = _with_dependencies(exp, todo_all, chosen)
    total = sum(len(k) for k in needed)
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"{exp.name} runs", dynamic_ncols=True)
    for keys in needed:
        todo = []
        for k in keys:
            if k in done and folder is not None:
                try:
                    folder.read(k)
                    report.reused.append(k)
                    if bar is not None:
                        bar.update(1)
                    continue
                except RunFolderError as exc:
                    report.corrupt.append(str(exc))
                    del done[k]
            elif folder is not None and folder.run_path(k).exists():
                report.corrupt.append(f"run file {folder.run_path(k).name} is corrupt")
                log.warning("recomputing %s: its run file is corrupt", k.run_id)
            todo.append(k)

        def on_done(key: RunKey, result: dict[str, Any]) -> None:
            maps = result.pop("_maps", None)
            if folder is not None:
                if maps is not None:
                    from semreg._io import atomic_savez

                    atomic_savez(folder.runs_dir / f"{key.run_id}.maps.npz", **maps)
                folder.write(key, result)
            done[key] = result
            report.computed.append(key)
            if bar is not None:
                bar.update(1)

        jobs = _phase_jobs(exp, todo, done, shared)
        if executor == "ray":
            _run_ray(jobs, workers, address, on_done)
        else:
            _run_local(jobs, workers, on_done)
    if bar is not None:
        bar.close()
    report.summary = exp.summarize(done)
    if folder is not None:
        write_summary(exp, folder.path, done, report.summary)
    return report


def _with_dependencies(
    exp: Experiment, phases: list[list[RunKey]], chosen: set[str]
) -> list[list[RunKey]]:
    """Keep the chosen settings' keys, plus every earlier phase's keys when a later chosen
    phase exists (earlier phases feed later ones)."""
    out = []
    last = max((i for i, p in enumerate(phases) if any(k.setting in chosen for k in p)), default=-1)
    for i, keys in enumerate(phases):
        if i < last:
            out.append(keys)
        else:
            out.append([k for k in keys if k.setting in chosen])
    del exp
    return out


def write_summary(
    exp: Experiment, folder: Path, runs: Mapping[RunKey, dict[str, Any]], summary: Mapping[str, Any]
) -> None:
    """Write ``summary.json``, one ``summary_<table>.csv`` per table, ``summary.md`` and the
    experiment's figures (``figures/``) from ``summary`` (the aggregate of ``runs``)."""
    import csv
    import io

    from semreg._io import atomic_write_bytes

    atomic_write_json(folder / "summary.json", {"runs": len(runs), **dict(summary)})
    for name, rows in summary.get("tables", {}).items():
        if not rows:
            continue
        buf = io.StringIO()
        cols = list(rows[0])
        w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c) for c in cols})
        atomic_write_bytes(folder / f"summary_{name}.csv", buf.getvalue().encode())
    atomic_write_bytes(folder / "summary.md", (str(summary.get("markdown", "")) + "\n").encode())
    figures = getattr(exp, "figures", None)
    if figures is not None:
        try:
            figures(folder, runs, summary)
        except Exception as exc:  # a figure must never cost the tables
            log.warning("figures failed: %s", exc)


def resummarize(out: str | Path) -> dict[str, Any]:
    """Rebuild a run folder's summary files and figures from its run files alone (the
    experiment and config come from its manifest); returns the summary."""
    from evaluation.experiments.suite import make_experiment

    folder = Path(out)
    manifest = folder / "manifest.json"
    if not manifest.is_file():
        raise RunFolderError(f"{folder} holds no evaluation manifest")
    try:
        m = json.loads(manifest.read_text())
        exp = make_experiment(str(m["experiment"]), **dict(m["config"]))
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise RunFolderError(f"{manifest} is unreadable ({exc})") from exc
    rf = RunFolder(folder, exp.name, exp.config, resume=True)
    runs = rf.finished()
    summary = exp.summarize(runs)
    write_summary(exp, folder, runs, summary)
    return summary
