"""The synthetic-episode ATE experiment runs end to end on a tiny setting."""

from __future__ import annotations

import numpy as np
import pytest


def test_tiny_localization_ate_run() -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments.localization_ate import explore_action, run_localization_ate

    res = run_localization_ate(
        n_episodes=1, steps=40, presets=("seed_noisy",), outlier_fractions=(0.0, 0.3), image_size=48
    )
    assert len(res.episodes) == 1
    e = res.episodes[0]
    assert set(e.ate) == {
        "dead_reckoning",
        "icp_kiss",
        "icp_planar",
        "filter",
        "pose_graph",
        "pose_graph_out30",
    }
    assert e.backend == "planar"
    assert all(np.isfinite(v) and v >= 0 for v in e.ate.values())
    assert e.injected["pose_graph_out30"] >= 1
    assert "seed_noisy" in res.to_markdown()
    assert res.to_json()["format_version"] == 1
    # the policy turns when the view is blocked
    state: dict = {}
    near = np.full((16, 16), 0.3, np.float32)
    assert explore_action(near, False, np.random.default_rng(0), state) in ("left", "right")


def test_actuation_only_uses_the_planar_backend() -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments.localization_ate import (
        default_experiment_config,
        run_localization_ate,
    )

    assert default_experiment_config("actuation_only").icp.backend == "planar"
    res = run_localization_ate(
        n_episodes=1, steps=30, presets=("actuation_only",), outlier_fractions=(0.0,), image_size=32
    )
    row = res.summary()[0]
    assert row["backend"] == "planar" and "icp_planar" in res.to_markdown()


def test_bad_settings_raise() -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments.localization_ate import run_localization_ate
    from semreg.errors import ConfigError

    with pytest.raises(ConfigError):
        run_localization_ate(n_episodes=0)
    with pytest.raises(ConfigError):
        run_localization_ate(n_episodes=1, outlier_fractions=(1.0,))


def test_before_settings_switch_the_new_checks_off() -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments.localization_ate import (
        default_experiment_config,
        earlier_settings,
        run_localization_ate,
    )

    cur = default_experiment_config("seed_noisy")
    old = earlier_settings(cur)
    assert cur.graph.pcm_chi2 is not None and cur.graph.min_drift_ratio > 0
    assert old.graph.pcm_chi2 is None and old.graph.min_drift_ratio == 0
    assert old.loop.sigma_xy < cur.loop.sigma_xy and old.noise == cur.noise
    res = run_localization_ate(
        n_episodes=1,
        steps=30,
        presets=("seed_noisy",),
        outlier_fractions=(0.0,),
        image_size=32,
        configs={"seed_noisy": old},
    )
    assert res.settings["config"]["seed_noisy"]["graph"]["pcm_chi2"] is None
