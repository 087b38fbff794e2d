"""Named sensor profiles: complete :class:`~localization.config.LocalizerConfig` settings.

Each profile is the measured-best setting for one kind of odometry source (imports no
gtsam, so a config can be built where the pose graph is not installed):

* ``exact`` — the reported motion is the true motion (the simulator's ``none`` preset). The
  scan can only add error to a perfect prior, so the prior is tight, loop closures are off
  and a step is not called degenerate merely because the prior is more informative than
  the scan: the pose graph then equals the reported chain to a fraction of a millimetre.
* ``biased_odometer`` — a pose sensor with a systematic per-step bias on top of the
  executed motion (the simulator's ``seed_noisy``: the seed's noisy pose sensor, LoCoBot
  actuation, Redwood depth in 2 × 2 blocks).
* ``commanded_motion`` — only the bare command is reported while actuation noise moves the
  robot (the simulator's ``actuation_only``: errors up to 0.23 m / 0.31 rad a step).

The tables that measured each choice are in ``docs/results/localization.md`` (section
named after the setting). ``LocalizerConfig.preset(name)`` builds one; this module holds
data only, so that the config imports it and nothing imports back.
"""

from __future__ import annotations

from typing import Any

from localization.errors import LocalizationConfigError

#: Planar backend shared by the profiles: the correlative search as a second start, the
#: matched-fraction fallback at 0.2 instead of 0.3, and the prior's own alignment as a rival
#: minimum that widens an ambiguous step's covariance (a turn in place that two basins
#: explain about equally, held-out house 2009). Table "Planar settings".
PLANAR_SETTING: dict[str, Any] = {
    "correlative": True,
    "min_fitness": 0.2,
    "prior_start": True,
    "ambiguity_ratio": 1.0,
}

#: Both noisy profiles: the closure information test against the odometry chain's drift,
#: not the current marginals, so an accepted closure does not make a revisit's other
#: closures redundant for good (a batch check that later removes it would lose the
#: revisit). Table "Information test".
GRAPH_SETTING: dict[str, bool] = {"info_from_chain": True}

# ------------------------------------------------------------------------- commanded motion
#: Closure gate / PCM drift scale for the planar steps, whose covariances already carry
#: ``cov_inflation`` × 4: with the library's 4 false closures survived GNC in outlier runs,
#: with 2 none did at the same clean ATE. Table "Drift scale".
PLANAR_DRIFT_SCALE = 2.0

#: Second-tier keyframes (one wall direction or few points) and partial closures along the
#: direction a one-wall registration fixes: a turn in place facing one wall is where the
#: bare command's heading errors enter. Table "Partial closures".
ACTUATION_LOOP_SETTING: dict[str, float] = {"partial_min_points": 60, "partial_ratio": 0.05}

#: Closures verified against the older keyframe merged with its ±3 neighbours: single
#: keyframes of a turn in place register at fitness 0.3–0.5 on the way back. Table "Submap".
ACTUATION_SUBMAP_SETTING: dict[str, int] = {"submap": 3}

#: A parked closure joins a batch check only within χ²(3, 99.9 %) of the odometry chain, so
#: two false closures cannot confirm each other through a short cycle. Table "Chain test".
ACTUATION_PARKED_SETTING: dict[str, float] = {"parked_chain_chi2": 16.266}

#: Scan-matched steps' heading variance × 0.25 in the graph: their heading σ is about ten
#: times their measured error, wide enough to admit a false closure. Table "Heading scale".
ACTUATION_HEADING_SETTING: dict[str, float] = {"step_heading_scale": 0.25}

#: A closure matching under 95 % of the scan is registered again from six starts around the
#: guess: a guess 0.2–0.3 rad off stops in a neighbouring minimum. Table "Restart".
ACTUATION_RESTART_SETTING: dict[str, float] = {"restart_below": 0.95}

#: Turn check: consecutive frames' wall directions measure a step's turn without the map; a
#: scan-to-map step that caught up the error of earlier frames gets its covariance widened
#: by its offset from a frame-to-frame registration (χ²(1) at 99.9 %). Table "Turn check".
ACTUATION_TURN_SETTING: dict[str, float] = {"turn_chi2": 10.83}

#: The bare command's per-step σ: the recordings' mean |error| is 4 cm, 4 cm, 0.075 rad a
#: step, up to 0.23 m / 0.31 rad. Table "Reported-motion prior".
ACTUATION_PRIOR_SETTING: dict[str, float] = {
    "prior_xy": 0.05,
    "prior_xy_per_m": 0.10,
    "prior_theta": 0.08,
    "prior_theta_per_rad": 0.20,
    "prior_theta_per_m": 0.05,
}

# -------------------------------------------------------------------------- biased odometer
#: Persistent map of every room instead of the last 20 keyframes, so the odometry
#: re-registers against a room's first map when it comes back. Table "Persistent map".
SEED_NOISY_MAP_SETTING: dict[str, float] = {"map_radius": 8.0}

#: Wall-direction heading (σ 0.5°, the per-frame error against the truth) on a right-angle
#: grid that is the mean of the first 30 frames' directions: one frame's direction is off by
#: 0.5–0.6° rms and would hold for the whole run. Table "Wall directions".
SEED_NOISY_WALL_SETTING: dict[str, float] = {"wall_sigma": 0.0087, "wall_grid_frames": 30}

#: Redwood depth reads every pixel from the first pixel of its 2 × 2 block; back-projecting
#: along that pixel's ray removes a one-pixel ghost that biased steps and wall directions.
#: Table "Depth blocks".
SEED_NOISY_CLOUD_SETTING: dict[str, int] = {"depth_block": 2}

#: Closure gate / PCM drift scale with the persistent map: the map-anchored odometry's error
#: between two views of a room stays at centimetres however far apart they are, and wider
#: gates let in closures worse than the odometry. Table "Drift scale".
SEED_NOISY_DRIFT_SCALE = 0.1

#: Prior before the calibration has samples: the sensor over-reports every turn by
#: 0.0157 rad with one sign, which the default σ treats as independent noise. Table
#: "Reported-motion prior".
SEED_NOISY_PRIOR_SETTING: dict[str, float] = {"prior_theta": 0.03, "prior_theta_per_rad": 0.3}

#: A calibration class short of samples takes the other class's offset: the small classes
#: fill slowly and are drawn towards the uncorrected report. Table "Calibration".
SEED_NOISY_CALIBRATION_SETTING: dict[str, Any] = {"pool_classes": True}

# ------------------------------------------------------------------------------------ exact
#: Per-step σ of a perfect odometer (1 mm, 0.5 mrad): tight enough that a scan-matched step
#: stays on the reported motion, loose enough to keep the MAP step well conditioned.
EXACT_PRIOR_SETTING: dict[str, float] = {
    "prior_xy": 1e-3,
    "prior_xy_per_m": 0.0,
    "prior_theta": 5e-4,
    "prior_theta_per_rad": 0.0,
    "prior_theta_per_m": 0.0,
}

#: Information (1/m², σ 5 cm) below which a scan direction counts as unconstrained under
#: the exact prior (``PlanarParams.partial_info``).
EXACT_PARTIAL_INFO = 400.0


#: Every profile by name: the :class:`~localization.config.LocalizerConfig` sections it sets
#: (the rest keep the library defaults). Build one with ``LocalizerConfig.preset(name)``.
PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    # perfect odometry: the scan cannot improve on it, so it may only agree
    "exact": {
        "icp": {"backend": "planar"},
        "planar": {**PLANAR_SETTING, "partial_info": EXACT_PARTIAL_INFO},
        "calibration": {"enabled": False},
        "noise": EXACT_PRIOR_SETTING,
        "loop": {"enabled": False},
    },
    # a pose sensor with a per-step bias: online calibration, persistent map, walls
    "biased_odometer": {
        "icp": {"backend": "planar"},
        "cloud": SEED_NOISY_CLOUD_SETTING,
        "planar": {**PLANAR_SETTING, **SEED_NOISY_MAP_SETTING, **SEED_NOISY_WALL_SETTING},
        "calibration": {"enabled": True, **SEED_NOISY_CALIBRATION_SETTING},
        "graph": {"drift_scale": SEED_NOISY_DRIFT_SCALE, **GRAPH_SETTING},
        "noise": SEED_NOISY_PRIOR_SETTING,
    },
    # bare commands under actuation noise: wide prior, no calibration (it hurt here),
    # partial / submap / restarted closures, chain test, heading scale, turn check
    "commanded_motion": {
        "icp": {"backend": "planar"},
        "planar": {**PLANAR_SETTING, **ACTUATION_TURN_SETTING},
        "calibration": {"enabled": False},
        "graph": {
            "drift_scale": PLANAR_DRIFT_SCALE,
            **GRAPH_SETTING,
            **ACTUATION_PARKED_SETTING,
            **ACTUATION_HEADING_SETTING,
        },
        "loop": {**ACTUATION_LOOP_SETTING, **ACTUATION_SUBMAP_SETTING, **ACTUATION_RESTART_SETTING},
        "noise": ACTUATION_PRIOR_SETTING,
    },
}

#: The profile matching each of the simulator's noise presets (``semreg.sim.noise.PRESETS``).
SIM_NOISE_SENSOR: dict[str, str] = {
    "none": "exact",
    "seed_noisy": "biased_odometer",
    "actuation_only": "commanded_motion",
}


def resolve(name: str) -> str:
    """The profile key of ``name`` (case-insensitive, ``-`` = ``_``); raises
    :class:`LocalizationConfigError` for an unknown name."""
    if not isinstance(name, str):
        raise LocalizationConfigError(f"preset name must be a str, got {name!r}")
    key = name.strip().lower().replace("-", "_")
    if key not in PROFILES:
        raise LocalizationConfigError(
            f"unknown localization preset {name!r}; expected one of {sorted(PROFILES)}"
        )
    return key
