"""The synthetic-episode ATE experiment runs end to end on a tiny setting."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from localization import Localizer, LocalizerConfig
from localization.geometry import se2_between, wrap_angle
from localization.graph import LoopClosureRecord
from localization.odometry import MotionNoise, OdometryStep
from localization.pipeline import make_loop_params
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
            exp._with_backend(config, "kiss"), ["icp.voxel_size=0.3", "icp.heading_offsets=[]"]
        )

    monkeypatch.setattr(exp, "comparator_config", odd)
    res = exp.run_localization_ate(
        n_episodes=1, steps=25, presets=("seed_noisy",), outlier_fractions=(0.0,), image_size=32
    )
    rec = exp.record_episode("seed_noisy", 0, 25, 32)
    for cfg, same in (
        (odd(exp.default_experiment_config(), "seed_noisy"), True),
        (exp._with_backend(exp.default_experiment_config(), "kiss"), False),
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


def _recorded(
    house: int,
    chain_info: bool = True,
    eighteenth: bool = True,
    nineteenth: bool = True,
    twentieth: bool = True,
) -> tuple[Recording, LocalizerConfig]:
    """The recorded ``actuation_only`` episode of ``house`` (500 steps, 128² depth) and the
    experiment's configuration of it in ``pose_graph`` mode. ``chain_info=False``: with the
    information test on the marginals, as before the fifteenth session; the episodes of the
    mechanisms measured before it were chosen under that test, and the chain test repairs
    some of them by itself (house 3009 without parked closures and chain guesses: 0.087 m,
    its clean ATE, instead of > 3×; house 2009 without rival minima 0.215 m instead of
    > 1 m), which would hide what the older mechanism does. ``eighteenth=False``: without
    the eighteenth session's submap verification, parked-closure chain test and steps'
    heading scale (``ACTUATION_SUBMAP_SETTING``, ``ACTUATION_PARKED_SETTING``,
    ``ACTUATION_HEADING_SETTING``), for the same reason: they change the episodes these
    mechanisms were measured on (5006 without partial closures 0.115 m instead of > 0.4 m
    with the submap; 4006's 30 % run within 1.2× without the second chance; under the
    heading scale the 3009 and 2009 runs no longer go the way their tests describe); it
    implies ``nineteenth=False``: without the restarted closure registration
    (``ACTUATION_RESTART_SETTING``), which changes the closures of every episode; and
    either implies ``twentieth=False``: without the planar odometry's turn check
    (``ACTUATION_TURN_SETTING``), which widens the steps it flags (house 2009's step 145
    among them, with the rival minima off)."""
    pytest.importorskip("semreg.sim")
    from evaluation.experiments.localization_ate import (
        _with_mode,
        default_experiment_config,
        record_episode,
        with_overrides,
    )

    config = _with_mode(default_experiment_config("actuation_only"), "pose_graph")
    assert config.graph.info_from_chain  # the experiment's setting
    if not chain_info:
        config = with_overrides(config, ["graph.info_from_chain=false"])
    if not eighteenth:
        config = with_overrides(
            config,
            ["loop.submap=0", "graph.parked_chain_chi2=null", "graph.step_heading_scale=1.0"],
        )
    if not (eighteenth and nineteenth):
        config = with_overrides(config, ["loop.restart_below=0"])
    if not (eighteenth and nineteenth and twentieth):
        config = with_overrides(config, ["planar.turn_chi2=0"])
    return record_episode("actuation_only", house, 500, 128), config


def _odometry(config: LocalizerConfig, rec: Recording) -> list[OdometryStep]:
    """Every odometry step of ``rec`` with ``config``'s backend."""
    from evaluation.experiments.localization_ate import make_odometry

    odo = make_odometry(config, rec.camera)
    return [odo.step(d, rec.odometry[k] if k else np.zeros(3)) for k, d in enumerate(rec.depth)]


def _outlier_run(
    rec: Recording, config: LocalizerConfig, house: int, fractions: list[float], fraction: float
) -> tuple[float, float]:
    """The experiment's graph-only episode of ``rec`` with its own draws for ``house`` (rng
    ``[seed, episode, 99]``) and false closures at ``fractions``: the clean graph's ATE and
    the ``fraction`` run's ATE over it. Asserts that run keeps no false closure."""
    from evaluation.experiments.localization_ate import run_episode

    seed, episode = divmod(house, 1000)
    trajs, _, kept, _, _ = run_episode(
        rec, config, fractions, np.random.default_rng([seed, episode, 99]), graph_only=True
    )
    key = f"pose_graph_out{round(fraction * 100)}"
    assert kept[key] == 0, kept
    clean = ate(trajs["pose_graph"], rec.poses).rmse
    return clean, float(ate(trajs[key], rec.poses).rmse / clean)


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


@pytest.mark.slow
def test_a_false_closure_that_bends_the_estimate_is_outvoted_later() -> None:
    """Held-out house 3009 (``actuation_only``): a false closure 128 → 430 arrives before any
    closure spans that stretch, so the gates let it in, and it bends the estimate until the
    true closures of the revisit are no longer found from it. Candidates and guesses from
    the odometry chain find them again; the gate turns them away against the bent estimate,
    they wait in the parked pool, and the batch check prefers them to the false one."""
    rec, current = _recorded(3009, chain_info=False, eighteenth=False)
    # without the partial closures, which changed the estimate the false closure meets
    d = current.model_dump()
    d["loop"] = {**d["loop"], "partial_min_points": 0, "partial_ratio": 0.0}
    base = LocalizerConfig(**d)
    steps = _odometry(base, rec)
    gt = rec.poses
    # the 30 % run's draw in that episode (run_episode, seed 3, episode 9): 0.93 m / 0.65 rad
    # from the true relative pose
    z_false = np.array([0.3838814346310239, -0.024557041177947516, -0.5401657232552484])
    err = se2_between(se2_between(gt[128], gt[430]), z_false)
    assert np.hypot(err[0], err[1]) > 0.9 and abs(err[2]) > 0.6
    cov = make_loop_params(base).covariance()

    def run(
        config: LocalizerConfig, inject: bool, admitted: bool = True
    ) -> tuple[float, bool | None]:
        fid: list[int | None] = []

        def add_false(k: int, loc: Localizer) -> None:
            if inject and k == 430:
                dec, _ = loc.add_loop_closure(128, 430, z_false, cov)
                # without partial closures the gates cannot tell it from a true closure here
                assert dec.accepted == admitted, dec.reason
                fid.append(dec.closure_id)

        loc = _replay(config, rec, steps, add_false)
        assert loc.graph is not None
        kept = None if not fid or fid[0] is None else loc.graph.loop_closures[fid[0]].active
        return ate(loc.trajectory(), gt).rmse, kept

    clean, _ = run(base, inject=False)
    with_false, kept = run(base, inject=True)
    assert not kept and with_false <= 1.2 * clean, (clean, with_false)
    d = base.model_dump()
    d["graph"]["max_parked"] = 0
    d["loop"]["chain_guess"] = False
    old, old_kept = run(LocalizerConfig(**d), inject=True)
    assert old_kept and old > 3 * clean, (clean, old)
    # the current setting: its partial closures hold the estimate, the χ² gate parks the
    # false closure on arrival, and the batch check leaves it out
    now_clean, _ = run(current, inject=False)
    now_false, now_kept = run(current, inject=True, admitted=False)
    assert now_kept is False and now_false <= 1.2 * now_clean, (now_clean, now_false)


@pytest.mark.slow
def test_an_ambiguous_turn_stays_uncertain_until_a_closure_resolves_it() -> None:
    """Held-out house 2009 (``actuation_only``), step 145: a turn in place (commanded
    0.175 rad, executed 0.292) that two basins of the scan match explain; the lower-cost
    basin is 0.35 rad wrong. The alignment from the prior finds the true one as a rival,
    the step's covariance covers it, and the revisit's closures then correct the heading
    instead of being gated out. The estimate of every step is the same with and without."""
    rec, base = _recorded(2009, chain_info=False, eighteenth=False)
    gt = rec.poses
    assert base.planar.prior_start and base.planar.ambiguity_ratio > 0
    d = base.model_dump()
    d["planar"]["ambiguity_ratio"] = 0.0
    off = LocalizerConfig(**d)

    def run(config: LocalizerConfig) -> tuple[list[OdometryStep], float]:
        steps = _odometry(config, rec)
        return steps, ate(_replay(config, rec, steps).trajectory(), gt).rmse

    with_rivals, graph_on = run(base)
    without, graph_off = run(off)
    for a, b in zip(with_rivals, without, strict=True):
        np.testing.assert_array_equal(a.delta, b.delta)
    s = with_rivals[145]
    err = se2_between(se2_between(gt[144], gt[145]), s.delta)
    assert abs(err[2]) > 0.3  # the odometry's choice is the wrong basin
    # a rival sits on the truth: its offset undoes the heading error
    assert any(abs(float(dr[2]) + float(err[2])) < 0.02 for dr, _ in s.health.rivals)
    assert np.sqrt(s.covariance[2, 2]) > 0.3 > 10 * np.sqrt(without[145].covariance[2, 2])
    assert graph_off > 1.0 and graph_on < 0.2, (graph_on, graph_off)
    # the turn check (twentieth session) flags the same step without the rivals: the two
    # frames' wall directions measure the executed turn
    turn = LocalizerConfig(**{**d, "planar": {**d["planar"], "turn_chi2": 10.83}})
    checked = _odometry(turn, rec)[145]
    assert checked.health.turn_offset is not None
    assert abs(float(checked.health.turn_offset[2]) - float(err[2])) < 0.03
    assert np.sqrt(checked.covariance[2, 2]) > 0.3


@pytest.mark.slow
def test_partial_closures_recover_the_heading_of_a_turn_facing_one_wall() -> None:
    """House 5006 (``actuation_only``): a turn in place facing one wall (steps 46–51) picks up
    0.06 rad of heading error that no well-spread keyframe sees again; every later pose
    inherits it. Keyframes of that wall become eligible, their closures are kept as partial
    ones (the along-wall translation widened), and the graph takes the heading back."""
    from localization.presets import ACTUATION_LOOP_SETTING

    rec, base = _recorded(5006, eighteenth=False)
    gt = rec.poses
    assert base.loop.partial_ratio == ACTUATION_LOOP_SETTING["partial_ratio"] > 0
    d = base.model_dump()
    d["loop"] = {
        **d["loop"],
        **{k: getattr(LocalizerConfig().loop, k) for k in ACTUATION_LOOP_SETTING},
    }
    off = LocalizerConfig(**d)
    assert off.loop.partial_ratio == 0
    steps = _odometry(base, rec)  # the loop settings do not touch the odometry
    turn = sum(
        float(wrap_angle(s.delta[2] - se2_between(gt[k - 1], gt[k])[2]))
        for k, s in enumerate(steps[46:52], start=46)
    )
    assert turn > 0.05  # the heading error the rest of the run inherits

    on, without = _replay(base, rec, steps), _replay(off, rec, steps)
    graph_on, graph_off = ate(on.trajectory(), gt).rmse, ate(without.trajectory(), gt).rmse
    assert graph_off > 0.4 and graph_on < 0.15, (graph_on, graph_off)
    assert on.graph is not None
    active = [c for c in on.graph.loop_closures if c.active]
    plain = LocalizerConfig().loop
    partial = [c for c in active if np.trace(c.covariance[:2, :2]) > 2 * plain.sigma_xy**2 + 1]
    assert partial
    # no closure is off by more than its covariance says; a partial one is off along its
    # widened direction, never across it nor in heading
    for c in active:
        e = se2_between(c.measured, se2_between(gt[c.i], gt[c.j]))
        e[2] = float(wrap_angle(e[2]))
        assert e @ np.linalg.solve(c.covariance, e) < 16.27, (c.i, c.j, e)
    for c in partial:
        e = se2_between(c.measured, se2_between(gt[c.i], gt[c.j]))
        _, vec = np.linalg.eigh(c.covariance[:2, :2])
        across = vec[:, 0]  # the direction the closure keeps its plain σ in
        assert abs(across @ e[:2]) < 0.05 and abs(float(wrap_angle(e[2]))) < 0.03, (c.i, c.j, e)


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


@pytest.mark.slow
def test_true_closures_an_early_batch_check_rejects_get_a_second_chance() -> None:
    """House 4006 (``actuation_only``, 30 % false closures, all of them parked): the parked
    closures schedule a batch check at step 234, where GNC, started from the odometry chain,
    rejects two exact closures (12 → 216, 0 → 222) that carry a 1 m correction. Without a
    second chance the removal is final and the run ends over 1.2× its clean ATE; with
    ``repark_removed`` (the experiment's setting) the final check re-admits them."""
    from evaluation.experiments.localization_ate import _false_closure

    rec, config = _recorded(4006, chain_info=False, eighteenth=False)
    assert config.graph.repark_removed
    off = LocalizerConfig(
        **{**config.model_dump(), "graph": {**config.graph.model_dump(), "repark_removed": False}}
    )
    steps = _odometry(config, rec)
    clean = {name: _replay(c, rec, steps) for name, c in (("on", config), ("off", off))}
    ate_clean = {name: ate(loc.trajectory(), rec.poses).rmse for name, loc in clean.items()}
    assert clean["on"].graph is not None
    n_true = sum(c.active for c in clean["on"].graph.loop_closures)
    n_false = round(0.3 / 0.7 * n_true)
    gap = config.loop.min_gap
    at = set(np.random.default_rng([4, 6, 5001]).choice(np.arange(gap, 500), n_false, False))
    lc_cov = make_loop_params(config).covariance()

    def injected(c: LocalizerConfig) -> tuple[float, int]:
        rng = np.random.default_rng([4, 6, 7001])
        ids: list[int] = []

        def inject(k: int, loc: Localizer) -> None:
            if k in at:
                assert loc.graph is not None
                j, z = _false_closure(rng, loc.graph.estimate(), rec.poses, k, gap)
                dec, _ = loc.add_loop_closure(j, k, z, lc_cov)
                if dec.closure_id is not None:
                    ids.append(dec.closure_id)

        loc = _replay(c, rec, steps, inject)
        assert loc.graph is not None
        return ate(loc.trajectory(), rec.poses).rmse, sum(
            loc.graph.loop_closures[i].active for i in ids
        )

    (with_on, kept_on), (with_off, kept_off) = injected(config), injected(off)
    assert kept_on == kept_off == 0  # no false closure is kept either way: the loss is true ones
    assert with_off > 1.2 * ate_clean["off"], (with_off, ate_clean)
    assert with_on <= 1.2 * ate_clean["on"], (with_on, ate_clean)


@pytest.mark.slow
def test_submap_verification_closes_the_loop_a_turn_facing_one_wall_leaves_open() -> None:
    """House 3001 (``actuation_only``): the robot turns in place facing one wall over steps
    36–48, every registration is partial, and the bare commands move the estimate about
    0.5 m along the wall; every later pose inherits it. The first 36 steps' keyframes each
    see one or two walls, and registered alone against the revisit (steps 168–177) they
    reach a fitness of 0.3–0.5, under the 0.6 a closure needs, so without the submap no
    closure ties the revisit to the start. Merged with their ±3 neighbours they do.
    Without the restarted registration of the nineteenth session: restarted, the single
    keyframes reach the start as well (0.058 m without the submap)."""
    from evaluation.experiments.localization_ate import with_overrides

    rec, config = _recorded(3001, nineteenth=False)
    assert config.loop.submap == 3
    off = with_overrides(config, ["loop.submap=0"])
    steps = _odometry(config, rec)
    gt = rec.poses
    on_loc, off_loc = _replay(config, rec, steps), _replay(off, rec, steps)
    on, without = ate(on_loc.trajectory(), gt).rmse, ate(off_loc.trajectory(), gt).rmse
    assert without > 0.4 and on < 0.15, (on, without)

    def start_to_revisit(loc: Localizer) -> list[LoopClosureRecord]:
        assert loc.graph is not None
        return [c for c in loc.graph.loop_closures if c.active and c.i < 36 and c.j >= 100]

    assert not start_to_revisit(off_loc)
    ties = start_to_revisit(on_loc)
    assert ties
    for c in ties:  # each within its covariance of the truth
        e = se2_between(c.measured, se2_between(gt[c.i], gt[c.j]))
        e[2] = float(wrap_angle(e[2]))
        assert e @ np.linalg.solve(c.covariance, e) < 16.27, (c.i, c.j, e)


@pytest.mark.slow
def test_parked_false_closures_far_from_the_chain_cannot_outvote_a_true_one() -> None:
    """House 8000 (``actuation_only``, the experiment's 10 % draw): two injected false
    closures, 1 → 22 and 11 → 33, are parked by the χ² gate, confirm each other through a
    short cycle and, being two, outvote the true closure 2 → 36 at a batch check; its
    removal is final and the run ends at the graph's ATE without that closure, over 1.2×
    the clean one. With ``parked_chain_chi2`` (the experiment's setting) a parked closure
    far from the odometry chain takes no part in the check."""
    from evaluation.experiments.localization_ate import _false_closure, with_overrides

    rec, config = _recorded(8000)
    assert config.graph.parked_chain_chi2 is not None
    off = with_overrides(config, ["graph.parked_chain_chi2=null"])
    steps = _odometry(config, rec)
    gt = rec.poses
    gap = config.loop.min_gap
    lc_cov = make_loop_params(config).covariance()
    out = {}
    for name, c in (("on", config), ("off", off)):
        clean = _replay(c, rec, steps)
        assert clean.graph is not None
        n_true = sum(r.active for r in clean.graph.loop_closures)
        rng = np.random.default_rng([8, 0, 99])  # run_episode's draw for seed 8, episode 0
        n_false = max(1, round(0.1 / 0.9 * n_true))
        at = set(rng.choice(np.arange(gap, len(gt)), min(n_false, len(gt) - gap), False).tolist())
        ids: list[int] = []

        def inject(
            k: int,
            loc: Localizer,
            rng: np.random.Generator = rng,
            at: set[int] = at,
            ids: list[int] = ids,
        ) -> None:
            if k in at:
                assert loc.graph is not None
                j, z = _false_closure(rng, loc.graph.estimate(), gt, k, gap)
                dec, _ = loc.add_loop_closure(j, k, z, lc_cov)
                if dec.closure_id is not None:
                    ids.append(dec.closure_id)

        loc = _replay(c, rec, steps, inject)
        assert loc.graph is not None
        active = {(r.i, r.j) for r in loc.graph.loop_closures if r.active}
        kept = sum(loc.graph.loop_closures[i].active for i in ids)
        out[name] = (ate(clean.trajectory(), gt).rmse, ate(loc.trajectory(), gt).rmse, active, kept)
    clean_on, with_on, active_on, kept_on = out["on"]
    clean_off, with_off, active_off, _ = out["off"]
    assert (2, 36) in active_on and (2, 36) not in active_off
    assert with_off > 1.2 * clean_off, (with_off, clean_off)
    assert kept_on == 0 and with_on <= 1.2 * clean_on, (with_on, clean_on)


@pytest.mark.slow
def test_a_false_closure_within_the_claimed_heading_drift_needs_realistic_step_headings() -> None:
    """House 13 (``actuation_only``): the experiment's 30 % draw injects 5 → 76, 0.40 m /
    0.18 rad off, before any true closure spans steps 5–76. The planar steps there claim
    0.14 rad of heading drift where the chain has 0.010 rad (their heading σ is ten times
    their error), so the gate accepts it, no true closure contradicts it, and it turns the
    rest of the run. With the steps' heading variance × 0.25 in the graph
    (``step_heading_scale``, the experiment's setting) it still passes the gate on arrival,
    but a later batch check removes it and the run ends at its clean ATE."""
    from evaluation.experiments.localization_ate import with_overrides

    rec, config = _recorded(13)
    assert config.graph.step_heading_scale < 1
    off = with_overrides(config, ["graph.step_heading_scale=1.0"])
    steps = _odometry(config, rec)
    gt = rec.poses
    # the draw of run_episode (seed 0, episode 13, 30 %), injected at its step
    z_false = np.array([0.7296111788379487, -0.48100621472634447, -0.044259771062520215])
    err = se2_between(se2_between(gt[5], gt[76]), z_false)
    assert np.hypot(err[0], err[1]) > 0.4 and abs(err[2]) > 0.15
    cov = make_loop_params(config).covariance()
    out = {}
    for name, c in (("on", config), ("off", off)):
        ids: list[int | None] = []

        def add_false(k: int, loc: Localizer, ids: list[int | None] = ids) -> None:
            if k == 76:
                dec, _ = loc.add_loop_closure(5, 76, z_false, cov)
                ids.append(dec.closure_id if dec.accepted else None)

        clean = ate(_replay(c, rec, steps).trajectory(), gt).rmse
        loc = _replay(c, rec, steps, add_false)
        assert loc.graph is not None
        kept = ids[0] is not None and loc.graph.loop_closures[ids[0]].active
        out[name] = (clean, ate(loc.trajectory(), gt).rmse, ids[0] is not None, kept)
    clean_off, with_off, accepted_off, kept_off = out["off"]
    assert accepted_off and kept_off and with_off > 2 * clean_off, out["off"]
    clean_on, with_on, accepted_on, kept_on = out["on"]
    assert accepted_on and not kept_on and with_on <= 1.2 * clean_on, out["on"]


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
    given_sigma = exp._with_section(cfg, "calibration", {"initial_sigma": [0.004, 0.002]})
    assert exp.with_stored_calibration(given_sigma, "seed_noisy", 100, 48) is given_sigma
    kiss = exp._with_backend(cfg, "kiss")  # measured worse with it: left alone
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


def _tight_and_wrong(loc: Localizer, gt: np.ndarray) -> set[tuple[int, int]]:
    """Closures the graph was given (active, parked or removed) whose measurement is over
    χ²(3, 99.9 %) from the true relative pose under their own covariance."""
    assert loc.graph is not None
    out = set()
    for c in loc.graph.loop_closures:
        e = se2_between(se2_between(gt[c.i], gt[c.j]), c.measured)
        e[2] = float(wrap_angle(e[2]))
        if e @ np.linalg.solve(c.covariance, e) > 16.27:
            out.add((c.i, c.j))
    return out


@pytest.mark.slow
def test_restarted_registration_leaves_the_neighbouring_minimum_of_a_turned_guess() -> None:
    """House 4006 (``actuation_only``): when the robot is back at the start, the graph's
    guesses for 12/13 → 201 and 10/11 → 213 are 0.2–0.3 rad off, and their registrations
    stop in a neighbouring minimum about 0.5 m from the truth, at fitness 0.62–0.78 with an
    rmse under 3 mm: verified, with σ 8 cm (seven closures of the run are that far off,
    one with the restart).
    In the 30 % run GNC keeps them over the true closures of the same revisit (2.61× the
    clean graph, under the eighteenth session's code, which also scaled the heading
    variance of the steps on the reported motion). Restarted from around the guess
    (``loop={"restart_below": 0.95}``, the experiment's setting), those of the revisit are
    within their covariance of the truth, the clean graph is better by more than a
    centimetre and the 30 % run is at its clean ATE."""
    from evaluation.experiments.localization_ate import with_overrides

    rec, config = _recorded(4006)
    assert config.loop.restart_below > 0
    off = with_overrides(config, ["loop.restart_below=0"])
    gt = rec.poses
    steps = _odometry(config, rec)  # the loop settings do not touch the odometry
    wrong_off = _tight_and_wrong(_replay(off, rec, steps), gt)
    wrong_on = _tight_and_wrong(_replay(config, rec, steps), gt)

    # which of keyframes 10-13 close onto 201 / 213 wrongly depends on the graph's guesses
    # (the turn check's widened steps move them): the revisit's window, not exact pairs
    def revisit(pairs: set[tuple[int, int]]) -> set[tuple[int, int]]:
        return {(i, j) for i, j in pairs if i < 20 and 195 < j < 220}

    assert {(12, 201), (13, 201)} <= wrong_off and len(revisit(wrong_off)) >= 3, wrong_off
    assert not revisit(wrong_on), wrong_on
    # 1 against 7 under the nineteenth session's code
    assert len(wrong_on) < len(wrong_off), (wrong_on, wrong_off)
    res = {
        name: _outlier_run(rec, c, 4006, [0.1, 0.3], 0.3)
        for name, c in (("on", config), ("off", off))
    }
    assert res["on"][0] < res["off"][0] - 0.01 and res["on"][1] <= 1.2, res


@pytest.mark.slow
def test_a_step_on_the_reported_turn_keeps_its_heading_variance_in_the_graph(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """House 4017 (``actuation_only``): at step 393 the scan match would correct the
    reported turn by 0.35 rad, over the odometry's bound, so the step falls back to the
    reported motion, 0.347 rad off at a heading σ of 0.115 (3σ). Heading-scaled like a
    scan-matched step (σ 0.058, 6σ) the chain claims a heading it does not have: in the
    10 % run a batch check scheduled by parked false closures removes the true 276 → 441
    that carries the correction, and the run ends about 9× its clean ATE. The steps on the
    reported motion keep their variance (the experiment's setting) and the run is at 1.00×.
    The scaled variant is the earlier code's ``Localizer._heading_scaled``, patched in."""
    import math

    from localization import pipeline
    from localization.odometry import SOURCE_PRIOR

    rec, config = _recorded(4017)
    gt = rec.poses
    steps = _odometry(config, rec)
    s393 = steps[393]
    err = wrap_angle(se2_between(se2_between(gt[392], gt[393]), s393.delta)[2])
    assert s393.source == SOURCE_PRIOR and abs(err) > 2.5 * math.sqrt(s393.covariance[2, 2])

    on = _outlier_run(rec, config, 4017, [0.1], 0.1)[1]

    def every_step_scaled(self: Localizer, cov: np.ndarray, source: str) -> np.ndarray:
        f = self.config.graph.step_heading_scale
        s = np.array([1.0, 1.0, math.sqrt(f)])
        return np.asarray(cov * np.outer(s, s), dtype=np.float64)

    monkeypatch.setattr(pipeline.Localizer, "_heading_scaled", every_step_scaled)
    scaled = _outlier_run(rec, config, 4017, [0.1], 0.1)[1]
    assert scaled > 2 and on <= 1.2, (scaled, on)


@pytest.mark.slow
def test_a_step_that_catches_up_earlier_frames_is_widened_by_the_turn_check() -> None:
    """House 5011 (``actuation_only``): step 387 falls back to the reported turn, 0.22 rad
    off (the scan match's correction was over the gate), and the window map takes that
    frame and the next two at its heading; at step 390 the registration snaps back to the
    older keyframes. The odometry's pose is right again, but as a motion from 389 the step
    is 0.21 rad off at σθ 0.027 (7.6σ), so every true closure that sees 387–389 contradicts
    it: in the 30 % run batch checks remove the partial closures 377–379 → 399 and the run
    ends 1.77× its clean ATE (nineteenth session). The wall directions of frames 389 and
    390 measure the turn itself; the turn check (the experiment's ``planar.turn_chi2``)
    widens the step by its offset from a frame-to-frame registration, which is the step's
    error to 2 cm; the clean graph improves and the 30 % run is at its clean ATE."""
    import math

    from evaluation.experiments.localization_ate import with_overrides

    rec, config = _recorded(5011)
    assert config.planar.turn_chi2 > 0
    off = with_overrides(config, ["planar.turn_chi2=0"])
    gt = rec.poses
    steps = _odometry(config, rec)
    s = steps[390]
    err = se2_between(se2_between(gt[389], gt[390]), s.delta)
    err[2] = float(wrap_angle(err[2]))
    assert abs(err[2]) > 0.15 and s.health.turn_offset is not None
    np.testing.assert_allclose(s.health.turn_offset, err, atol=0.03)
    assert abs(err[2]) < 1.5 * math.sqrt(s.covariance[2, 2])
    # rare: three of the 474 checked steps are widened (390, and 401 / 421 alike)
    assert sum(st.health.turn_offset is not None for st in steps) <= 5
    res = {
        name: _outlier_run(rec, c, 5011, [0.1, 0.3], 0.3)
        for name, c in (("on", config), ("off", off))
    }
    assert res["off"][1] > 1.5 and res["on"][1] <= 1.2, res
    assert res["on"][0] < res["off"][0] - 0.02, res
