"""The synthetic-episode ATE experiment runs end to end on a tiny setting."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from localization import Localizer, LocalizerConfig
from localization.geometry import se2_between, wrap_angle
from localization.odometry import MotionNoise, OdometryStep
from localization.trajectory import ate

if TYPE_CHECKING:
    from evaluation.experiments.localization_ate import Recording


def _spy_recordings(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """From now on, the house seed of every episode the experiment records, in order."""
    from evaluation.experiments import localization_ate as exp

    recorded: list[int] = []
    real = exp.record_episode

    def spy(preset: str, house_seed: int, steps: int, size: int) -> Recording:
        recorded.append(house_seed)
        return real(preset, house_seed, steps, size)

    monkeypatch.setattr(exp, "record_episode", spy)
    return recorded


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
    # the KISS-ICP comparator's setting is recorded (and part of the resume fingerprint)
    assert res.settings["comparator"]["seed_noisy"]["icp"]["backend"] == "kiss"
    assert res.settings["comparator"]["seed_noisy"]["noise"]["prior_theta"] == 0.01
    # graph_only: the same graph and odometry numbers (same draws), the rest not run
    fast = run_localization_ate(
        n_episodes=1,
        steps=40,
        presets=("seed_noisy",),
        outlier_fractions=(0.0, 0.3),
        image_size=48,
        graph_only=True,
    )
    g = fast.episodes[0]
    assert set(g.ate) == {"dead_reckoning", "icp_planar", "pose_graph", "pose_graph_out30"}
    for m in g.ate:
        assert g.ate[m] == e.ate[m], m
    assert g.injected == e.injected and g.false_kept == e.false_kept
    assert "pose_graph_out30" in fast.to_markdown()
    assert "comparator" not in fast.settings  # not run, so graph-only files stay valid
    # the policy turns when the view is blocked
    state: dict = {}
    near = np.full((16, 16), 0.3, np.float32)
    assert explore_action(near, False, np.random.default_rng(0), state) in ("left", "right")


def test_a_stopped_run_resumes_from_its_episode_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments import localization_ate as exp
    from semreg.errors import ConfigError, FormatError

    def run(image_size: int = 32, resume: bool = False) -> exp.LocalizationAteResult:
        return exp.run_localization_ate(
            n_episodes=2,
            steps=30,
            presets=("seed_noisy",),
            outlier_fractions=(0.0, 0.3),
            image_size=image_size,
            out_dir=tmp_path,
            graph_only=True,
            resume=resume,
        )

    full = run()
    files = sorted(p.name for p in (tmp_path / "episodes").iterdir())
    assert files == ["seed_noisy_000.json", "seed_noisy_001.json"]
    assert full.settings["numerics"]["numpy"] == np.__version__
    # a run stopped after episode 0: drop episode 1's file, resume; only episode 1 is recorded
    (tmp_path / "episodes" / "seed_noisy_001.json").unlink()
    recorded = _spy_recordings(monkeypatch)
    again = run(resume=True)
    # the calibration run (house CALIBRATION_HOUSE) comes first: its offsets are settings
    assert recorded == [exp.CALIBRATION_HOUSE, 1]
    assert [e.ate for e in again.episodes] == [e.ate for e in full.episodes]
    assert again.episodes[0].seconds == full.episodes[0].seconds  # taken, not re-run
    # refused before anything runs: no --resume, other settings, a broken file
    recorded.clear()
    with pytest.raises(ConfigError, match="resume"):
        run()
    assert recorded == []  # refused before the calibration run too
    with pytest.raises(ConfigError, match="other settings"):
        run(image_size=48, resume=True)
    # the settings hold the calibration run's offsets, so that one runs; no episode does
    assert set(recorded) <= {exp.CALIBRATION_HOUSE}
    recorded.clear()
    # the CLI says so in one line and exits with 2
    argv = ["--episodes", "2", "--steps", "30", "--presets", "seed_noisy", "--size", "32"]
    assert exp.main([*argv, "--graph-only", "--out", str(tmp_path)]) == 2
    (tmp_path / "episodes" / "seed_noisy_000.json").write_text("{")
    with pytest.raises(FormatError):
        run(resume=True)
    assert recorded == []


def test_the_kiss_icp_comparator_keeps_its_own_prior_and_is_the_one_run() -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments import localization_ate as exp
    from localization.geometry import se2_integrate

    graph = exp.default_experiment_config("seed_noisy")
    comp = exp.comparator_config(graph, "seed_noisy")
    assert comp.icp.backend == "kiss" and graph.icp.backend == "planar"
    # the planar step's widened heading prior stays out of KISS-ICP's correction gate
    assert graph.noise.prior_theta > comp.noise.prior_theta == 0.01
    assert comp.noise.prior_theta_per_rad == 0.1
    assert comp.noise.prior_xy == graph.noise.prior_xy
    assert comp.planar == graph.planar and comp.graph == graph.graph
    act = exp.default_experiment_config("actuation_only")
    assert exp.comparator_config(act, "actuation_only").noise == act.noise
    # run_episode runs the comparator it is given, not the graph's setting with KISS-ICP
    rec = exp.record_episode("seed_noisy", 3, 25, 32)
    odd = exp.with_overrides(comp, ["icp.voxel_size=0.3", "icp.heading_offsets=[]"])
    trajs = exp.run_episode(rec, graph, (0.0,), np.random.default_rng(0), comparator=odd)[0]
    for cfg, same in ((odd, True), (comp, False)):
        traj = se2_integrate(rec.poses[0], np.array([s.delta for s in _odometry(cfg, rec)[1:]]))
        assert np.array_equal(traj, trajs["icp_kiss"]) == same


def test_the_experiment_runs_kiss_icp_with_the_comparator_setting(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments import localization_ate as exp
    from localization.geometry import se2_integrate

    # a comparator setting far from the graph's, so a run that ignored it would differ
    def odd(config: LocalizerConfig, preset: str) -> LocalizerConfig:
        return exp.with_overrides(
            config.updated(icp={"backend": "kiss"}),
            ["icp.voxel_size=0.3", "icp.heading_offsets=[]"],
        )

    monkeypatch.setattr(exp, "comparator_config", odd)
    res = exp.run_localization_ate(
        n_episodes=1, steps=25, presets=("seed_noisy",), outlier_fractions=(0.0,), image_size=32
    )
    rec = exp.record_episode("seed_noisy", 0, 25, 32)
    for cfg, same in (
        (odd(exp.default_experiment_config(), "seed_noisy"), True),
        (exp.default_experiment_config().updated(icp={"backend": "kiss"}), False),
    ):
        kiss = se2_integrate(rec.poses[0], np.array([s.delta for s in _odometry(cfg, rec)[1:]]))
        assert (ate(kiss, rec.poses).rmse == res.episodes[0].ate["icp_kiss"]) == same
    assert res.settings["comparator"]["seed_noisy"]["icp"]["voxel_size"] == 0.3


def test_the_depth_block_setting_is_the_simulators() -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments import localization_ate as exp
    from semreg.sim.noise import depth_block

    for preset in ("seed_noisy", "actuation_only"):
        config = exp.default_experiment_config(preset)
        assert config.cloud.depth_block == depth_block(preset)
        # the comparator sees the same sensor
        assert exp.comparator_config(config, preset).cloud == config.cloud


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


def _commanded_motion_house(house: int) -> tuple[Recording, LocalizerConfig]:
    """The recorded ``actuation_only`` episode of ``house`` (500 steps, 128² depth) and the
    experiment's setting for it (the ``commanded_motion`` profile) in ``pose_graph`` mode."""
    pytest.importorskip("semreg.sim")
    from evaluation.experiments.localization_ate import (
        default_experiment_config,
        record_episode,
    )

    config = default_experiment_config("actuation_only").updated(mode="pose_graph")
    return record_episode("actuation_only", house, 500, 128), config


def _odometry(config: LocalizerConfig, rec: Recording) -> list[OdometryStep]:
    """Every odometry step of ``rec`` with ``config``'s backend."""
    from evaluation.experiments.localization_ate import make_odometry

    odo = make_odometry(config, rec.camera)
    return [odo.step(d, rec.odometry[k] if k else np.zeros(3)) for k, d in enumerate(rec.depth)]


def _replay(
    config: LocalizerConfig,
    rec: Recording,
    steps: list[OdometryStep],
    after_step: Callable[[int, Localizer], None] | None = None,
) -> Localizer:
    """The localiser fed ``steps`` (``after_step(k, localizer)`` after each), then the batch
    check, as the experiment runs it."""
    loc = Localizer(config, rec.camera, rec.poses[0])
    for k, step in enumerate(steps):
        loc.step_odometry(step, rec.odometry[k] if k else np.zeros(3))
        if after_step is not None:
            after_step(k, loc)
    loc.verify_loop_closures()
    return loc


def _closures_within_their_covariance(loc: Localizer, gt: np.ndarray) -> None:
    """Every active closure of ``loc`` lies within χ²(3, 99.9 %) of the truth ``gt``."""
    assert loc.graph is not None
    for c in loc.graph.loop_closures:
        if c.active:
            e = se2_between(c.measured, se2_between(gt[c.i], gt[c.j]))
            e[2] = float(wrap_angle(e[2]))
            assert e @ np.linalg.solve(c.covariance, e) < 16.27, (c.i, c.j, e)


# End-to-end regressions on recorded houses, with tolerances far from the tables' values so
# that another BLAS kernel (which moves single steps) does not fail them.


@pytest.mark.slow
def test_a_turn_facing_one_wall_is_closed_by_partial_closures() -> None:
    """House 5006: a turn in place facing one wall takes in a heading error every later pose
    inherits; partial closures to that wall's keyframes take it back (docs/results,
    "Partial closures")."""
    rec, config = _commanded_motion_house(5006)
    gt = rec.poses
    steps = _odometry(config, rec)
    loc = _replay(config, rec, steps)
    from evaluation.experiments.localization_ate import with_overrides

    graph = ate(loc.trajectory(), gt).rmse
    chain = _replay(with_overrides(config, ["loop.enabled=false"]), rec, steps)
    odometry = ate(chain.trajectory(), gt).rmse
    assert graph < 0.15 and graph < odometry, (graph, odometry)
    _closures_within_their_covariance(loc, gt)


@pytest.mark.slow
def test_a_submap_ties_the_revisit_of_a_one_wall_start() -> None:
    """House 3001: the first steps' keyframes each see one or two walls; merged with their
    neighbours (``loop.submap``) they tie the revisit to the start (docs/results,
    "Submap")."""
    rec, config = _commanded_motion_house(3001)
    gt = rec.poses
    loc = _replay(config, rec, _odometry(config, rec))
    assert ate(loc.trajectory(), gt).rmse < 0.15
    assert loc.graph is not None
    assert any(c.active and c.i < 36 and c.j >= 100 for c in loc.graph.loop_closures)
    _closures_within_their_covariance(loc, gt)


@pytest.mark.slow
def test_injected_false_closures_do_not_move_the_graph() -> None:
    """House 8000 with the experiment's own 10 % false closures: none is kept and the ATE
    stays within 1.5x the clean graph's (docs/results, "Chain test")."""
    from evaluation.experiments.localization_ate import run_episode

    rec, config = _commanded_motion_house(8000)
    trajs, _, kept, _, _ = run_episode(
        rec, config, [0.1], np.random.default_rng([8, 0, 99]), graph_only=True
    )
    assert kept["pose_graph_out10"] == 0, kept
    clean = ate(trajs["pose_graph"], rec.poses).rmse
    assert clean < 0.15
    assert ate(trajs["pose_graph_out10"], rec.poses).rmse < 1.5 * clean


def test_overrides_set_config_fields_and_reject_bad_items() -> None:
    from evaluation.experiments.localization_ate import (
        default_experiment_config,
        with_overrides,
    )
    from localization.errors import LocalizationConfigError

    base = default_experiment_config("actuation_only")
    cfg = with_overrides(
        base, ["planar.anchors=3", "planar.anchor_split=false", "loop.sigma_xy=0.03"]
    )
    assert cfg.planar.anchors == 3 and cfg.planar.anchor_split is False
    assert cfg.loop.sigma_xy == 0.03 and cfg.planar.correlative == base.planar.correlative
    assert base.planar.anchors == 0  # the input is not modified
    for bad in ("planar.anchors", "anchors=3", "planar.=3", "planar.anchors=three"):
        with pytest.raises(ValueError, match="override"):
            with_overrides(base, [bad])
    for bad in ("nosuch.anchors=3", "planar.nosuch=3", "planar.anchors=-1"):
        with pytest.raises(LocalizationConfigError):
            with_overrides(base, [bad])


def test_the_experiment_starts_the_calibration_from_a_calibration_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pytest.importorskip("semreg.sim")
    from evaluation.experiments import localization_ate as exp
    from localization.pipeline import make_odometry

    cfg = exp.default_experiment_config("seed_noisy")
    assert cfg.calibration.enabled and cfg.calibration.pool_classes
    assert cfg.calibration.initial_offsets is None and cfg.calibration.initial_sigma is None
    stored = exp.stored_calibration(cfg, "seed_noisy", 100, 48)
    assert stored is not None
    offs, sigma = stored.offsets, stored.sigma
    assert offs[1] == pytest.approx(0.025, abs=0.005)  # the simulator's odometer: 2.5 cm
    assert offs[3] == pytest.approx(0.0157, abs=0.004)  # and 0.0157 rad
    # the calibrated prior's σ, far below the uncalibrated prior's of a 0.25 m step
    unc = np.sqrt(np.diag(MotionNoise(**cfg.noise.model_dump()).prior_covariance((0.25, 0, 0))))
    assert sigma[0] < unc[0] and sigma[1] < unc[2]
    warm = exp.with_stored_calibration(cfg, "seed_noisy", 100, 48)
    assert warm.calibration.initial_offsets == offs
    assert warm.calibration.initial_sigma == sigma
    # the first step of an episode already takes the stored offsets
    rec = exp.record_episode("seed_noisy", 4, 3, 48)
    odo, fresh = make_odometry(warm, rec.camera), make_odometry(cfg, rec.camera)
    for o in (odo, fresh):
        o.step(rec.depth[0], np.zeros(3))
    s_warm, s_fresh = (o.step(rec.depth[1], rec.odometry[1]) for o in (odo, fresh))
    np.testing.assert_array_equal(s_fresh.prior, rec.odometry[1])
    assert s_warm.prior is not None
    rho = np.hypot(*rec.odometry[1][:2])
    assert np.hypot(*s_warm.prior[:2]) == pytest.approx(rho - (offs[1] if rho >= 0.05 else offs[0]))
    # and the stored σ: the first step's prior covariance is the calibration run's
    assert odo.calibration is not None and not odo.calibration.calibrated
    want = np.diag([sigma[0] ** 2, sigma[0] ** 2, sigma[1] ** 2])
    assert s_warm.prior_covariance is not None and s_fresh.prior_covariance is not None
    np.testing.assert_allclose(s_warm.prior_covariance, want)
    assert not np.allclose(s_fresh.prior_covariance, want)  # the report's σ without it
    # no run where there is nothing to calibrate or the offsets are already given
    runs = _spy_recordings(monkeypatch)
    act = exp.default_experiment_config("actuation_only")
    assert exp.with_stored_calibration(act, "actuation_only", 100, 48) is act
    assert exp.with_stored_calibration(warm, "seed_noisy", 100, 48) is warm
    given_sigma = cfg.updated(calibration={"initial_sigma": [0.004, 0.002]})
    assert exp.with_stored_calibration(given_sigma, "seed_noisy", 100, 48) is given_sigma
    kiss = cfg.updated(icp={"backend": "kiss"})  # measured worse with it: left alone
    assert exp.with_stored_calibration(kiss, "seed_noisy", 100, 48) is kiss
    assert runs == []
    # the run records the offsets (part of the resume fingerprint); the comparator gets them
    res = exp.run_localization_ate(
        n_episodes=1, steps=100, presets=("seed_noisy",), outlier_fractions=(0.0,), image_size=48
    )
    assert runs == [exp.CALIBRATION_HOUSE, 0]
    assert res.settings["calibration_house"] == {"seed_noisy": exp.CALIBRATION_HOUSE}
    assert res.settings["config"]["seed_noisy"]["calibration"]["initial_offsets"] == list(offs)
    assert res.settings["config"]["seed_noisy"]["calibration"]["initial_sigma"] == list(sigma)
    # the KISS-ICP comparator keeps the library's calibration (the stored one hurt it)
    comp = res.settings["comparator"]["seed_noisy"]["calibration"]
    assert comp["enabled"] and comp["initial_offsets"] is None and not comp["pool_classes"]
    assert comp["initial_sigma"] is None
    cold = exp.run_localization_ate(
        n_episodes=1,
        steps=100,
        presets=("seed_noisy",),
        outlier_fractions=(0.0,),
        image_size=48,
        graph_only=True,
        warm_start=False,
    )
    assert cold.settings["config"]["seed_noisy"]["calibration"]["initial_offsets"] is None
    assert cold.settings["config"]["seed_noisy"]["calibration"]["initial_sigma"] is None
    assert "calibration_house" not in cold.settings
