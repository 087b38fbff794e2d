"""Showcase, CLI, ground-truth files and the benchmark's quick mode."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from semreg.errors import FormatError, SimError
from semreg.sim import generate_house
from semreg.sim.cli import app
from semreg.sim.ground_truth import (
    load_ground_truth,
    region_map_rgb,
    save_ground_truth,
    save_region_map_png,
)
from semreg.sim.showcase import run_showcase

ROOT = Path(__file__).resolve().parents[2]


def test_run_showcase_writes_everything(tmp_path: Path) -> None:
    res = run_showcase(3, tmp_path, steps=12, n_views=4, width=48, height=40)
    for p in (res.region_map_png, res.views_png, res.ground_truth_npz, res.stats_json):
        assert p.exists() and p.stat().st_size > 0
    with Image.open(res.views_png) as im:
        assert im.size[0] > im.size[1]  # a strip: wider than tall
    stats = json.loads(res.stats_json.read_text())
    assert stats["house"]["seed"] == 3 and stats["walk"]["steps"] == 12
    assert res.trajectory.shape == (13, 3)
    assert stats["walk"]["collisions"] == 0  # the tour checks the way ahead before moving
    shares = stats["walk"]["labels_seen_pixel_share"]
    assert shares and abs(sum(shares.values()) - 1.0) < 0.01


def test_showcase_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(SimError, match="steps"):
        run_showcase(0, tmp_path, steps=0)
    with pytest.raises(SimError, match="n_views"):
        run_showcase(0, tmp_path, steps=3, n_views=9)
    with pytest.raises(SimError, match="seed"):
        run_showcase(-1, tmp_path, steps=3, n_views=2)


def test_cli_show(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "show"
    res = runner.invoke(
        app,
        ["show", "--seed", "2", "--out", str(out), "--steps", "6", "--views", "3", "--size", "32"],
    )
    assert res.exit_code == 0, res.output
    assert (out / "house_2_regions.png").exists() and (out / "house_2_views.png").exists()
    assert "rooms" in res.output
    bad = runner.invoke(app, ["show", "--seed", "-4", "--out", str(out)])
    assert bad.exit_code == 2 and "seed" in bad.output.lower()
    bad = runner.invoke(app, ["show", "--seed", "abc"])
    assert bad.exit_code == 2
    bad = runner.invoke(app, ["show", "--steps", "2", "--views", "5", "--out", str(out)])
    assert bad.exit_code == 2 and "views" in bad.output
    f = tmp_path / "file"
    f.write_text("x")
    bad = runner.invoke(app, ["show", "--out", str(f), "--steps", "2", "--views", "2"])
    assert bad.exit_code == 2 and "not a folder" in bad.output


def test_ground_truth_roundtrip(tmp_path: Path) -> None:
    h = generate_house(4)
    p = save_ground_truth(h, tmp_path / "gt.npz")
    z = load_ground_truth(p)
    np.testing.assert_array_equal(z["region_grid"], h.region_grid)
    np.testing.assert_array_equal(z["navigable_grid"], h.navigable_grid)
    rows, cols, res, x0, y0 = z["frame"]
    assert (x0, y0) == (h.frame.x0, h.frame.y0)
    assert (int(rows), int(cols)) == h.frame.shape and res == h.frame.resolution
    img = region_map_rgb(h)
    assert img.shape == (*h.frame.shape, 3) and (img[h.wall_grid] == 0).all()
    bad = tmp_path / "bad.npz"
    np.savez(bad, meta=np.array(json.dumps({"format_version": 99})))
    with pytest.raises(FormatError, match="format"):
        load_ground_truth(bad)


def test_benchmark_quick(capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("bench_render", ROOT / "benchmarks/render.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_render"] = mod
    spec.loader.exec_module(mod)
    rows = mod.main(["--quick"])
    names = [r[0] for r in rows]
    assert any("224x224" in n for n in names) and any("128x128" in n for n in names)
    assert all(r[1] > 0 for r in rows)
    assert "FPS" in capsys.readouterr().out


def test_cue_probe_smoke() -> None:
    from semreg.sim.cue_probe import probe

    r = probe(0.0, train_houses=2, test_houses=1, views=6, size=24, epochs=1)
    assert 0.0 <= r.accuracy <= 1.0 and 0.0 <= r.majority_rate <= 1.0
    assert r.n_train > 0 and r.n_test > 0
    with pytest.raises(SimError, match="ambiguity"):
        probe(1.5)


def test_cli_bad_arguments_name_the_problem(tmp_path: Path) -> None:
    runner = CliRunner()
    out = str(tmp_path / "o")
    cases = [
        (["show", "--seed", "abc"], "--seed"),
        (["show", "--seed", "1.5"], "--seed"),
        (["show", "--size", "5", "--out", out], "--size"),
        (["show", "--steps", "0", "--out", out], "--steps"),
        (["show", "--ambiguity", "2", "--out", out], "--ambiguity"),
        (["show", "--noise", "bogus", "--out", out], "unknown noise preset"),
        (["show", "--bogus-flag"], "--bogus-flag"),
    ]
    for args, needle in cases:
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert needle in res.output, (args, res.output)
        assert "Traceback" not in res.output
        assert res.exception is None or isinstance(res.exception, SystemExit), args
    assert not (tmp_path / "o").exists()  # nothing written for a refused command


def test_entry_point_bad_argument_is_a_message_not_a_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`semreg sim show --seed abc` through the installed entry point (semreg.cli.main)."""
    from semreg.cli import main

    monkeypatch.setattr(sys, "argv", ["semreg", "sim", "show", "--seed", "abc"])
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr()
    assert exc.value.code == 2
    assert "--seed" in err.err + err.out and "Traceback" not in err.err + err.out


def test_region_map_png_and_bad_trajectory(tmp_path: Path) -> None:
    h = generate_house(4)
    p = save_region_map_png(h, tmp_path / "map.png", trajectory=np.zeros((3, 3)))
    with Image.open(p) as im:
        assert im.size[0] > 100 and im.size[1] > 100
    for bad in (np.zeros((3, 2)), np.full((2, 3), np.nan), "abc"):
        dest = tmp_path / "bad.png"
        with pytest.raises(SimError, match="trajectory"):
            save_region_map_png(h, dest, trajectory=bad)  # type: ignore[arg-type]
        assert not dest.exists()
