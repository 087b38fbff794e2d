"""The catalogue of bad-input kinds tried against semreg's public API, each with the outcome
it must give; ``python tests/reliability/hostile_cases.py`` runs them all and writes
``docs/results/reliability.md``, and ``test_rel_table.py`` checks every outcome.

A case is a function that receives a scratch folder and does one hostile thing; the outcome
is the name of the exception class it raised (a typed semreg or localization error), or
``accepted`` for an input that is valid after all (e.g. depth with no return falls back).
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hostile_checkpoint_cases
import numpy as np
from reliability_helpers import STREAM, TinyClassifier, build_mapper, mapper_hash

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Case:
    """One bad-input kind: ``area`` / ``kind`` for the table, the ``run`` function and the
    ``expected`` outcome (an exception class name or ``accepted``); ``slow`` cases start a
    process (the CLI) and are run by the script, not by the table test."""

    area: str
    kind: str
    run: Callable[[Path], Any]
    expected: str
    slow: bool = False


CASES: list[Case] = []


def case(area: str, kind: str, expected: str, slow: bool = False) -> Callable[[Any], Any]:
    def register(fn: Callable[[Path], Any]) -> Callable[[Path], Any]:
        CASES.append(Case(area, kind, fn, expected, slow))
        return fn

    return register


# -------------------------------------------------------------------------- online steps
def _warm(mode: str = "pose_graph", **loc: Any) -> Any:
    m = build_mapper(mode, **loc)
    for obs in STREAM[:4]:
        m.step(obs)
    return m


def _bad_step(mode: str = "pose_graph", **loc: Any) -> Callable[..., Any]:
    """A step with some fields replaced; checks the state hash is unchanged after it."""

    def step(**fields: Any) -> Any:
        m = _warm(mode, **loc)
        before = mapper_hash(m)
        obs = {**STREAM[4], **fields}
        try:
            return m.step({k: v for k, v in obs.items() if v is not _DROP})
        finally:
            # a refused step that changed the state is a failure of the case itself
            if sys.exc_info()[0] is not None and mapper_hash(m) != before:
                raise AssertionError("refused step changed the state")

    return step


_DROP = object()
_step = _bad_step()

_D = STREAM[4]["depth"]
for _kind, _fields, _exp in [
    ("odometry glitch 15 m (pose graph)", {"odometry": np.array([15.0, 0, 0])}, "PipelineError"),
    ("odometry glitch 5e4 m (pose graph)", {"odometry": np.array([5e4, 0, 0])}, "PipelineError"),
    ("odometry turn 3 rad in one step", {"odometry": np.array([0, 0, 3.0])}, "PipelineError"),
    ("odometry NaN", {"odometry": np.array([np.nan, 0, 0])}, "PipelineError"),
    ("odometry inf", {"odometry": np.array([0, np.inf, 0])}, "PipelineError"),
    ("odometry of shape (2,)", {"odometry": np.zeros(2)}, "PipelineError"),
    ("odometry a string", {"odometry": "far"}, "PipelineError"),
    ("depth all NaN", {"depth": np.full_like(_D, np.nan)}, "PipelineError"),
    ("depth negative", {"depth": np.full_like(_D, -1.0)}, "PipelineError"),
    ("depth of another height", {"depth": _D[:-1]}, "PipelineError"),
    ("depth with 3 channels", {"depth": np.repeat(_D, 3, axis=2)}, "PipelineError"),
    ("depth a string", {"depth": "depth"}, "PipelineError"),
    ("depth float64", {"depth": _D.astype(np.float64)}, "accepted"),
    ("depth with no return (all zero)", {"depth": np.zeros_like(_D)}, "accepted"),
    ("rgb 2-D grey", {"rgb": np.zeros((48, 48), np.uint8)}, "PipelineError"),
    ("rgb float64", {"rgb": np.zeros((48, 48, 3))}, "PipelineError"),
    ("rgb of another size", {"rgb": np.zeros((8, 8, 3), np.uint8)}, "PipelineError"),
    ("rgb missing", {"rgb": _DROP}, "PipelineError"),
    ("action unknown", {"action": "jump", "odometry": None}, "PipelineError"),
]:
    case("online step", _kind, _exp)(lambda _p, f=_fields: _step(**f))


@case("online step", "empty observation dict", "PipelineError")
def _empty(_p: Path) -> Any:
    return _warm().step({})


@case("online step", "ground_truth mode without pose", "PipelineError")
def _gt_no_pose(_p: Path) -> Any:
    return _bad_step("ground_truth")(pose=_DROP)


@case("online step", "ground_truth pose NaN", "PipelineError")
def _gt_nan(_p: Path) -> Any:
    return _bad_step("ground_truth")(pose=np.array([np.nan, 0, 0]))


@case("online step", "ground_truth pose 5e4 m away", "MapError")
def _gt_far(_p: Path) -> Any:
    return _bad_step("ground_truth")(pose=np.array([5e4, 0, 0]))


@case("online step", "odometry 5e4 m with the bound raised (map refuses)", "MapError")
def _odo_far(_p: Path) -> Any:
    return _bad_step("odometry", max_step_m=1e6)(odometry=np.array([5e4, 0, 0]))


# ----------------------------------------------------------------------------- localiser
def _localizer() -> Any:
    return _warm().localizer


@case("Localizer.step", "odometry glitch 15 m", "PoseError")
def _loc_glitch(_p: Path) -> Any:
    return _localizer().step(_D, np.array([15.0, 0, 0]))


@case("Localizer.step", "depth NaN", "DepthError")
def _loc_nan(_p: Path) -> Any:
    return _localizer().step(np.full_like(_D, np.nan), STREAM[4]["odometry"])


@case("Localizer.step", "odometry NaN", "PoseError")
def _loc_odo_nan(_p: Path) -> Any:
    return _localizer().step(_D, np.array([np.nan, 0, 0]))


@case("Localizer.step", "depth of another size", "DepthError")
def _loc_shape(_p: Path) -> Any:
    return _localizer().step(np.zeros((10, 10), np.float32), STREAM[4]["odometry"])


# ------------------------------------------------------------------------------ map layer
def _ego() -> tuple[Any, Any]:
    m = build_mapper("pose_graph")
    m.step(STREAM[0])
    p = np.full(14, 1 / 14, np.float32)
    return m.global_map, m.ego_mapper(STREAM[1]["rgb"], STREAM[1]["depth"][..., 0], p)


for _kind, _edit, _kw in [
    ("integrate: ego map of another shape", lambda e: e[:, :50], {}),
    ("integrate: ego map with NaN", lambda e: np.where(e > 0.5, np.nan, e).astype("f4"), {}),
    ("integrate: regions not summing to one", lambda e: (e * 2).astype("f4"), {}),
    ("integrate: keyframe id 2**63", lambda e: e, {"keyframe_id": 2**63}),
    ("integrate: keyframe id -1", lambda e: e, {"keyframe_id": -1}),
    ("integrate: keyframe id already stored", lambda e: e, {"keyframe_id": 0}),
    ("integrate: keyframe id a float", lambda e: e, {"keyframe_id": 1.5}),
    ("integrate: pose NaN", lambda e: e, {"pose": np.array([np.nan, 0, 0])}),
    ("integrate: pose beyond 10 km", lambda e: e, {"pose": np.array([2e4, 0, 0])}),
]:

    def _integrate(_p: Path, edit: Any = _edit, kw: Any = _kw) -> Any:
        gmap, ego = _ego()
        pose = kw.get("pose", STREAM[1]["pose"])
        return gmap.integrate(edit(ego), pose, **{k: v for k, v in kw.items() if k != "pose"})

    case("map", _kind, "MapError")(_integrate)


# ------------------------------------------------------------------------------ map files
def _map_file(folder: Path) -> Path:
    m = build_mapper("pose_graph")
    m.step(STREAM[0])
    m.global_map.save(folder / "map.npz")
    return folder / "map.npz"


def _rewrite(path: Path, key: str, change: Callable[[Any], Any]) -> Path:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    if change is _DROP_ENTRY:
        del arrays[key]
    else:
        arrays[key] = change(arrays[key])
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())
    return path


def _DROP_ENTRY(a: Any) -> Any:  # a sentinel: drop the entry instead of changing it
    return a


def _meta(edit: Callable[[Any], Any]) -> Callable[[Any], Any]:
    return lambda arr: np.array(json.dumps(edit(json.loads(str(arr)))))


def _load_map(path: Path) -> Any:
    from semreg.maps import GlobalRegionMap

    return GlobalRegionMap.load(path)


for _kind, _key, _change in [
    ("meta a JSON list", "meta", lambda a: np.array("[1, 2]")),
    ("meta.size 10**7", "meta", _meta(lambda m: {**m, "size": 10**7})),
    ("meta.resolution a string", "meta", _meta(lambda m: {**m, "resolution": "5cm"})),
    ("meta.num_integrated negative", "meta", _meta(lambda m: {**m, "num_integrated": -3})),
    ("meta.fusion missing", "meta", _meta(lambda m: {k: v for k, v in m.items() if k != "fusion"})),
    ("meta.ego_size 10**9", "meta", _meta(lambda m: {**m, "ego_size": 10**9})),
    ("meta not JSON", "meta", lambda a: np.array("{oops")),
    ("meta entry missing", "meta", _DROP_ENTRY),
    ("format_version 99", "format_version", lambda a: np.array(99)),
    ("format_version a string", "format_version", lambda a: np.array("two")),
    ("another label set", "labels", lambda a: a[::-1]),
    ("labels a string scalar", "labels", lambda a: np.array("text")),
    (
        "resolution 10**400 (overflows a float)",
        "meta",
        _meta(lambda m: {**m, "resolution": 10**400}),
    ),
    ("tile keys of shape (N, 3)", "tiles__keys", lambda a: np.zeros((len(a), 3), np.int64)),
    ("keyframe poses NaN", "keyframes__poses", lambda a: np.full_like(a, np.nan)),
]:
    case("map file", _kind, "FormatError")(
        lambda p, k=_key, c=_change: _load_map(_rewrite(_map_file(p), k, c))
    )


@case("map file", "truncated to half", "FormatError")
def _map_trunc(p: Path) -> Any:
    f = _map_file(p)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    return _load_map(f)


@case("map file", "a text file", "FormatError")
def _map_text(p: Path) -> Any:
    (p / "t.npz").write_text("hello")
    return _load_map(p / "t.npz")


@case("map file", "empty file", "FormatError")
def _map_empty(p: Path) -> Any:
    (p / "e.npz").write_bytes(b"")
    return _load_map(p / "e.npz")


@case("map file", "missing file", "FormatError")
def _map_missing(p: Path) -> Any:
    return _load_map(p / "nothing.npz")


@case("map file", "array header declaring 10**14 elements", "FormatError")
def _map_header(p: Path) -> Any:
    from test_rel_files import _with_header

    f = _map_file(p)
    f.write_bytes(_with_header(f.read_bytes(), "tiles__keys", (10**7, 10**7)))
    return _load_map(f)


# ------------------------------------------------------------------------------ run files
def _run_file(folder: Path) -> Path:
    m = build_mapper("odometry")
    for obs in STREAM[:6]:
        m.step(obs)
    return Path(m.save(folder / "run.semreg"))


def _load_run(path: Path) -> Any:
    from semreg.online import OnlineRegionMapper

    return OnlineRegionMapper.load(path, classifier=TinyClassifier())


for _kind, _key, _change in [
    ("event without kind", "meta_json", _meta(
        lambda m: {**m, "events": [{"step": 1, "detail": "x", "num_keyframes": 0}]})),
    ("event of an unknown kind", "meta_json", _meta(
        lambda m: {**m, "events": [{"step": 1, "kind": "?", "detail": "", "num_keyframes": 0}]})),
    ("meta a JSON list", "meta_json", _meta(lambda m: [m])),
    ("num_steps 'many'", "meta_json", _meta(lambda m: {**m, "num_steps": "many"})),
    ("num_steps 10**12", "meta_json", _meta(lambda m: {**m, "num_steps": 10**12})),
    ("num_steps disagreeing with the trajectories", "meta_json",
     _meta(lambda m: {**m, "num_steps": 2})),
    ("timings negative", "meta_json", _meta(lambda m: {**m, "timings": {"map": -1.0}})),
    ("initial_pose of 2 numbers", "meta_json", _meta(lambda m: {**m, "initial_pose": [0, 0]})),
    ("estimate of shape (6, 2)", "traj_estimate", lambda a: np.zeros((6, 2))),
    ("estimate NaN", "traj_estimate", lambda a: np.full_like(a, np.nan)),
    ("estimate 5e4 m from the map", "traj_estimate", lambda a: a + 5e4),
    ("estimate as int64", "traj_estimate", lambda a: a.astype(np.int64)),
    ("format_version 2", "format_version", lambda a: np.array(2)),
    ("kind of another file", "kind", lambda a: np.array("something.else")),
    ("config_json not JSON", "config_json", lambda a: np.array("{")),
    ("config_json with a bad value", "config_json", lambda a: np.array(
        json.dumps({**json.loads(str(a)), "camera": {"width": -1}}))),
    ("embedded map bytes cut short", "map_file", lambda a: a[: len(a) // 2]),
    ("embedded map bytes as float", "map_file", lambda a: a.astype(np.float32)),
]:  # fmt: skip
    case("run file", _kind, "FormatError")(
        lambda p, k=_key, c=_change: _load_run(_rewrite(_run_file(p), k, c))
    )


@case("run file", "truncated to a third", "FormatError")
def _run_trunc(p: Path) -> Any:
    f = _run_file(p)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 3])
    return _load_run(f)


@case("run file", "bytes flipped in the middle", "FormatError")
def _run_flip(p: Path) -> Any:
    f = _run_file(p)
    b = bytearray(f.read_bytes())
    for i in range(len(b) // 2, len(b) // 2 + 16):
        b[i] ^= 0xFF
    f.write_bytes(bytes(b))
    return _load_run(f)


# --------------------------------------------------------------------------- g2o and TUM
def _g2o(p: Path, text: str) -> Any:
    from localization.io import read_pose_graph

    (p / "g.g2o").write_text(text)
    return read_pose_graph(p / "g.g2o")


def _tum(p: Path, text: str) -> Any:
    from localization.trajectory import read_tum

    (p / "t.tum").write_text(text)
    return read_tum(p / "t.tum")


_V = "VERTEX_SE2 0 0 0 0\n"
for _kind, _text in [
    ("vertex id beyond uint64", _V + f"VERTEX_SE2 {2**64 + 5} 1 0 0\n"),
    ("negative vertex id", _V + "VERTEX_SE2 -4 1 0 0\n"),
    ("non-finite value", _V + "VERTEX_SE2 1 nan 0 0\n"),
    ("3-D tag", "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n"),
    ("edge to an undefined vertex", _V + "EDGE_SE2 0 7 1 0 0 1 0 0 1 0 1\n"),
    ("non-positive information", _V + "VERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 -1 0 0 1 0 1\n"),
    ("empty file", ""),
]:
    case("g2o file", _kind, "LocalizationFormatError")(lambda p, t=_text: _g2o(p, t))

for _kind, _text in [
    ("non-numeric value", "0 0 0 0 0 0 0 1\n1 x 0 0 0 0 0 1\n"),
    ("row of 7 numbers", "0 0 0 0 0 0 1\n"),
    ("zero quaternion", "0 0 0 0 0 0 0 0\n"),
    ("NaN position", "0 nan 0 0 0 0 0 1\n"),
    ("another format_version", "# format_version: 9\n0 0 0 0 0 0 0 1\n"),
]:
    case("TUM file", _kind, "LocalizationFormatError")(lambda p, t=_text: _tum(p, t))


# ----------------------------------------------------------------- checkpoints and shards
hostile_checkpoint_cases.register(case)


# -------------------------------------------------------------------------------- configs
def _cfg(**sections: Any) -> Any:
    from semreg.online import OnlineConfig

    return OnlineConfig.build(**sections)


for _kind, _call, _exp in [
    ("LocalizerConfig noise prior_xy -0.02",
     lambda: __import__("localization").LocalizerConfig(noise={"prior_xy": -0.02}),
     "LocalizationConfigError"),
    ("LocalizerConfig limits max_step_m 0",
     lambda: __import__("localization").LocalizerConfig(limits={"max_step_m": 0}),
     "LocalizationConfigError"),
    ("OnlineConfig bad localiser noise option",
     lambda: _cfg(localization={"options": {"noise": {"prior_xy": -0.02}}}), "ConfigError"),
    ("OnlineConfig unknown localiser section",
     lambda: _cfg(localization={"options": {"nonsense": {}}}), "ConfigError"),
    ("OnlineConfig unknown sensor", lambda: _cfg(localization={"sensor": "lidar"}), "ConfigError"),
    ("OnlineConfig unknown fusion", lambda: _cfg(map={"fusion": "nonsense"}), "ConfigError"),
    ("OnlineConfig max_step_m NaN", lambda: _cfg(localization={"max_step_m": float("nan")}),
     "ConfigError"),
    ("OnlineConfig even ego map size", lambda: _cfg(ego={"map_size": 100}), "ConfigError"),
    ("CameraConfig(width=-3) built directly",
     lambda: __import__("semreg.online.config", fromlist=["x"]).CameraConfig(width=-3),
     "ConfigError"),
    ("OnlineConfig.from_json not JSON",
     lambda: __import__("semreg.online", fromlist=["x"]).OnlineConfig.from_json("{"),
     "ConfigError"),
]:  # fmt: skip
    case("config", _kind, _exp)(lambda _p, c=_call: c())


# ------------------------------------------------------------------------------------ CLI
def _cli(p: Path, *args: str) -> Any:
    out = p / "out"
    cmd = [sys.executable, "-m", "semreg.cli", "map", "--out", str(out), "--house-seed", "1"]
    res = subprocess.run([*cmd, *args], capture_output=True, text=True, cwd=ROOT, timeout=300)
    lines = res.stderr.strip().splitlines()
    if res.returncode == 2 and len(lines) == 1 and not out.exists():
        raise CliRefused(lines[0])
    raise AssertionError(f"exit {res.returncode}, stderr {res.stderr!r}, out {out.exists()}")


class CliRefused(Exception):
    """The CLI refused with exit 2, one stderr line and nothing on disk."""


for _args in [
    ("--fusion", "nonsense"),
    ("--noise", "loud"),
    ("--localization", "x"),
    ("--ego", "x"),
    ("--steps", "0"),
    ("--steps", "-5"),
    ("--house-seed", "abc"),
    ("--image-size", "big"),
]:
    case("CLI", f"semreg map {' '.join(_args)}", "CliRefused", slow=True)(
        lambda p, a=_args: _cli(p, *a)
    )


# ------------------------------------------------------------------------------ harness
def outcome(c: Case) -> str:
    """Run one case in a fresh scratch folder; the exception class name or ``accepted``."""
    with tempfile.TemporaryDirectory(prefix="hostile-") as tmp:
        try:
            c.run(Path(tmp))
        except AssertionError:
            raise
        except Exception as exc:
            return type(exc).__name__
        return "accepted"


def _compact_rows(results: list[tuple[str, str, str, str]]) -> list[str]:
    """Table rows; a kind tried on both checkpoint kinds with one outcome is one row."""
    both: dict[tuple[str, str, str], set[str]] = {}
    for area, kind, got, mark in results:
        if area.endswith(" checkpoint"):
            both.setdefault((kind, got, mark), set()).add(area)
    rows, done = [], set()
    for area, kind, got, mark in results:
        areas = both.get((kind, got, mark), set())
        if len(areas) > 1:
            if (kind, got, mark) in done:
                continue
            done.add((kind, got, mark))
            area = "classifier + mapper checkpoint"
        rows.append(f"| {area} | {kind} | `{got}`{mark} |")
    return rows


def main() -> None:
    """Run every case and write the table to ``docs/results/reliability.md``."""
    results, ok = [], 0
    for c in CASES:
        got = outcome(c)
        ok += got == c.expected
        mark = "" if got == c.expected else f" **expected {c.expected}**"
        results.append((c.area, c.kind, got, mark))
        print(results[-1], flush=True)
    rows = _compact_rows(results)
    areas: dict[str, list[int]] = {}
    for area, _kind, _got, mark in results:
        n = areas.setdefault(area, [0, 0])
        n[0] += 1
        n[1] += not mark
    summary = [f"| {a} | {n} | {good} |" for a, (n, good) in areas.items()]
    text = "\n".join(
        [
            "# Hostile input: bad-input kinds and outcomes",
            "",
            "Each row is one bad input tried against the public API (`python "
            "tests/reliability/hostile_cases.py` regenerates this file; "
            "`tests/reliability/test_rel_table.py` checks every non-CLI row). A refused step "
            "leaves the mapper's state hash unchanged; `CliRefused` means exit status 2, one "
            "line on stderr naming the flag and the value, and no output folder created.",
            "",
            f"{len(CASES)} kinds, {ok} with the required outcome.",
            "",
            "Beside them the property tests generate 380 cases a run (hypothesis): 4 × 40 "
            "mutations of saved map and run files (truncation, flipped bytes, meta fields "
            "dropped or retyped, arrays reshaped or retyped), each a `FormatError` or a correct "
            "load under 64 MiB of allocation; 60 mutations of a small classifier or mapper "
            "checkpoint (truncation, flipped or zeroed bytes, a copied run of bytes), each a "
            "`FormatError` or the original weights bit for bit; 100 bad observations, each a "
            "typed error with the state hash unchanged; and 60 bad localiser steps "
            "(implausible or non-finite motion, bad depth), each a `LocalizationError` with "
            "the localiser unchanged. Faults injected inside the localiser after its checks "
            "(`test_rel_rollback.py`: odometry registration, pose accumulation, iSAM2 update, "
            "keyframe store, marginals, closure verification, admission and GNC, in every "
            "mode and both backends) leave its state hash unchanged and the next steps equal "
            "to a run without the fault; every command's number options refuse a word and a "
            "value below their minimum in one line (`test_rel_cli.py`).",
            "",
            "| area | kinds | with the required outcome |",
            "| --- | --- | --- |",
            *summary,
            "",
            "| area | bad input | outcome (the required one unless marked) |",
            "| --- | --- | --- |",
            *rows,
            "",
        ]
    )
    (ROOT / "docs" / "results" / "reliability.md").write_text(text)
    print(f"{ok}/{len(CASES)} as required")


if __name__ == "__main__":
    main()
