"""The experiment's Localizer settings: each noise preset's sensor profile, the KISS-ICP
comparator's setting, the earlier settings and command-line overrides (the stored odometer
calibration a run starts from is the runner's: it runs an episode)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from localization import LocalizerConfig
from localization.errors import LocalizationConfigError
from localization.presets import SIM_NOISE_SENSOR


def default_experiment_config(preset: str = "seed_noisy") -> LocalizerConfig:
    """The Localizer setting of noise ``preset``: the library's sensor profile
    (:data:`localization.presets.SIM_NOISE_SENSOR`: ``seed_noisy`` →
    ``biased_odometer``, ``actuation_only`` → ``commanded_motion``, ``none`` → ``exact``;
    docstrings of :mod:`localization.presets` say why each choice). The experiment also
    starts a ``biased_odometer`` run from a stored calibration
    (:func:`with_stored_calibration`); that belongs to the robot, not to the config.
    :class:`LocalizationConfigError` for a preset without a profile."""
    sensor = SIM_NOISE_SENSOR.get(preset)
    if sensor is None:
        raise LocalizationConfigError(
            f"no localization profile for noise preset {preset!r}; "
            f"expected one of {sorted(SIM_NOISE_SENSOR)}"
        )
    return LocalizerConfig.preset(sensor)


#: The KISS-ICP comparator's reported-motion prior per preset, where it is not the graph
#: setting's: under ``seed_noisy`` the library's default σ, with which every full table's
#: KISS-ICP column was measured. :data:`SEED_NOISY_PRIOR_SETTING` is chosen for the planar
#: MAP step; on KISS-ICP it widens the correction gate (the registration's χ² against the
#: prior), which then passes registrations that lost track (house 1019: KISS-ICP 0.274 →
#: 5.343 m; over the 200 ``seed_noisy`` episodes 0.263 → 0.376 m mean).
KISS_COMPARATOR_NOISE: dict[str, dict[str, float]] = {
    "seed_noisy": {"prior_theta": 0.01, "prior_theta_per_rad": 0.1},
}


#: The KISS-ICP comparator's calibration: the library's online calibration only, without the
#: planar setting's pooled classes and stored calibration. With both, over the first 17
#: ``seed_noisy`` episodes, KISS-ICP's mean ATE went 0.138 -> 0.209 m (house 2: 0.114 ->
#: 0.619 m) while the planar odometry's went 0.059 -> 0.045 m; the comparator keeps the
#: calibration every earlier table measured it with (docs/results).
KISS_COMPARATOR_CALIBRATION: dict[str, Any] = {
    "initial_offsets": None,
    "initial_sigma": None,
    "pool_classes": False,
}


def comparator_config(config: LocalizerConfig, preset: str) -> LocalizerConfig:
    """The setting of the comparator odometry the graph does not use: ``config`` with the
    other backend (KISS-ICP for a planar graph, planar for a KISS-ICP one) and, for KISS-ICP,
    the preset's :data:`KISS_COMPARATOR_NOISE` over its ``noise`` section, so a prior
    tuned for the planar step does not change the comparator (issue's (b)), and
    :data:`KISS_COMPARATOR_CALIBRATION` over its ``calibration`` section."""
    other = "kiss" if config.icp.backend != "kiss" else "planar"
    cfg = config.updated(icp={"backend": other})
    if other != "kiss":
        return cfg
    cfg = cfg.updated(calibration=KISS_COMPARATOR_CALIBRATION)
    noise = KISS_COMPARATOR_NOISE.get(preset)
    return cfg.updated(noise=noise) if noise else cfg


def earlier_settings(config: LocalizerConfig) -> LocalizerConfig:
    """``config`` as the graph ran before the pairwise-consistency check, the information
    test and the wider closure covariance were added (for the before/after table)."""
    d = config.model_dump()
    d["graph"] = {**d["graph"], "pcm_chi2": None, "min_drift_ratio": 0.0}
    d["loop"] = {**d["loop"], "sigma_xy": 0.04, "sigma_theta": 0.025}
    return LocalizerConfig(**d)


def with_overrides(config: LocalizerConfig, overrides: Sequence[str]) -> LocalizerConfig:
    """``config`` with ``SECTION.KEY=VALUE`` overrides (VALUE parsed as JSON, e.g.
    ``planar.anchors=3``, ``loop.sigma_xy=0.03``); raises :class:`ValueError` for a malformed
    item and :class:`~localization.errors.LocalizationConfigError` for an unknown key or bad
    value."""
    d = config.model_dump()
    for item in overrides:
        key, sep, raw = item.partition("=")
        section, dot, name = key.partition(".")
        if not (sep and dot and section and name):
            raise ValueError(f"override {item!r} is not SECTION.KEY=VALUE")
        if not isinstance(d.get(section), dict):
            raise LocalizationConfigError(f"override {item!r}: no config section {section!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ValueError(f"override {item!r}: VALUE is not JSON ({exc})") from exc
        d[section] = {**d[section], name: value}
    return LocalizerConfig(**d)
