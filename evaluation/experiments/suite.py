"""The evaluation suite's experiments: Table V, the noise sweep and the fusion study.

Each is an :class:`~evaluation.runner.Experiment` (``make_experiment(name, **config)``) run by
:func:`evaluation.runner.run_experiment`; one run is one house × seed × setting and shares
one trajectory between every row and fusion (:mod:`evaluation.experiments.shared_episode`).

* ``table5`` — settings ``clean`` (clean sensors, the true pose), ``noisy_free`` (the
  ``noise`` preset, the ``localization`` mode, the explorer on the estimate) and
  ``noisy_paired`` (the same, replaying the clean run's actions); rows × fusions.
* ``noise`` — ``clean`` plus ``<component>-x<multiplier>-<controller>-<localization>-<drive>``
  for component ``actuation`` / ``depth`` / ``rgb`` / ``all``, multipliers, the three LoCoBot
  controllers (actuation and all only), localisation modes, drive ``free`` / ``paired``.
* ``fusion`` — settings ``classifier`` (the classifier as is) and ``flipping`` (an
  over-confident classifier flipping between labels, :func:`flipping_perturbation`), with
  every fusion variant on the same ego maps.

Aggregates (:mod:`evaluation.experiments.suite_summary`): per (setting, row, fusion) the mean
and 95 % t-interval over runs of each metric, and paired differences per house and seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from evaluation.experiments.shared_episode import (
    FUSIONS,
    LOCALIZATIONS,
    ROWS,
    Models,
    flipping_perturbation,
    run_shared_episode,
)
from evaluation.run_key import RunKey
from semreg.errors import ConfigError

__all__ = [
    "COMPONENTS",
    "CONTROLLERS",
    "EXPERIMENTS",
    "SuiteExperiment",
    "make_experiment",
    "noise_config",
    "parse_noise_setting",
]

EXPERIMENTS: tuple[str, ...] = ("table5", "noise", "fusion")
COMPONENTS: tuple[str, ...] = ("actuation", "depth", "rgb", "all")
CONTROLLERS: tuple[str, ...] = ("ilqr", "proportional", "movebase")
DRIVES: tuple[str, ...] = ("free", "paired")

_COMMON: dict[str, Any] = {
    "steps": 500,
    "image_size": 128,
    "mapper": "embedded",
    "scene": {},
}
_DEFAULTS: dict[str, dict[str, Any]] = {
    "table5": {
        **_COMMON,
        "rows": list(ROWS),
        "fusions": ["moving_average", "bayesian"],
        "noise": "seed_noisy",
        "localization": "pose_graph",
    },
    "noise": {
        **_COMMON,
        "rows": ["projection_soft"],
        "fusions": ["moving_average", "dirichlet"],
        "components": list(COMPONENTS),
        "multipliers": [0.5, 1.0, 2.0],
        "controllers": list(CONTROLLERS),
        "localizations": ["odometry", "filter", "icp", "pose_graph"],
        "drives": list(DRIVES),
    },
    "fusion": {
        **_COMMON,
        "rows": ["projection_soft", "neural"],
        "fusions": list(FUSIONS),
        "confidence": 0.9,
        "flip": 0.3,
    },
}


def _fmt_mult(m: float) -> str:
    return f"x{m:g}"


def noise_config(component: str, multiplier: float, controller: str = "ilqr") -> Any:
    """The simulator :class:`~semreg.sim.noise.NoiseConfig` of one sweep point.

    ``actuation``: LoCoBot ``controller`` actuation ×``multiplier``, odometry = the commanded
    motion; ``depth``: Redwood depth ×``multiplier``, exact odometry; ``rgb``: Gaussian RGB
    noise of intensity 0.2·``multiplier``, exact odometry; ``all``: all three plus the seed's
    noisy pose sensor ×``multiplier`` as odometry. Multiplier 0 is the clean sensor.
    """
    from semreg.sim.noise import NoiseConfig

    if component not in COMPONENTS:
        raise ConfigError(f"unknown noise component {component!r}; known: {list(COMPONENTS)}")
    if controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller {controller!r}; known: {list(CONTROLLERS)}")
    if not multiplier >= 0:
        raise ConfigError(f"noise multiplier must be >= 0, got {multiplier}")
    if multiplier == 0:
        return NoiseConfig(name="none")
    m = float(multiplier)
    act = {"kind": "locobot", "controller": controller, "noise_multiplier": m}
    depth = {"kind": "redwood", "noise_multiplier": m}
    rgb = {"kind": "gaussian", "intensity_constant": 0.2 * m}
    name = f"{component}-{_fmt_mult(m)}-{controller}"
    spec: dict[str, Any] = {
        "actuation": {"name": name, "actuation": act, "odometry": "commanded"},
        "depth": {"name": name, "depth": depth, "odometry": "true"},
        "rgb": {"name": name, "rgb": rgb, "odometry": "true"},
        "all": {
            "name": name,
            "actuation": act,
            "odometry": "sensor",
            "pose_sensor": {"kind": "noisy", "noise_multiplier": m},
            "depth": depth,
            "rgb": rgb,
        },
    }[component]
    return NoiseConfig.resolve(spec)


def parse_noise_setting(name: str) -> dict[str, Any]:
    """``<component>-x<multiplier>-<controller>-<localization>-<drive>`` → its parts
    (``clean`` → the clean reference); :class:`ConfigError` on anything else."""
    if name == "clean":
        return {
            "component": "none",
            "multiplier": 0.0,
            "controller": "ilqr",
            "localization": "ground_truth",
            "drive": "free",
        }
    parts = name.split("-")
    if len(parts) != 5 or not parts[1].startswith("x"):
        raise ConfigError(
            f"bad noise setting {name!r}; expected <component>-x<multiplier>-<controller>-"
            "<localization>-<drive>, e.g. all-x1-ilqr-pose_graph-paired"
        )
    comp, mult, ctrl, loc, drive = parts
    try:
        m = float(mult[1:])
    except ValueError as exc:
        raise ConfigError(f"bad noise multiplier in {name!r}") from exc
    if comp not in COMPONENTS or ctrl not in CONTROLLERS or drive not in DRIVES:
        raise ConfigError(f"bad noise setting {name!r}: unknown component/controller/drive")
    if loc not in LOCALIZATIONS:
        raise ConfigError(f"bad noise setting {name!r}: unknown localization {loc!r}")
    return {
        "component": comp,
        "multiplier": m,
        "controller": ctrl,
        "localization": loc,
        "drive": drive,
    }


def _check_list(name: str, values: Any, known: tuple[str, ...] | list[str]) -> list[str]:
    vals = [str(v) for v in values]
    bad = [v for v in vals if v not in known]
    if bad or not vals:
        raise ConfigError(f"unknown {name} {bad or '[]'}; known: {list(known)}")
    return vals


class SuiteExperiment:
    """One of :data:`EXPERIMENTS` with a validated JSON config (see the module docstring)."""

    def __init__(self, name: str, **overrides: Any) -> None:
        if name not in _DEFAULTS:
            raise ConfigError(f"unknown experiment {name!r}; known: {list(EXPERIMENTS)}")
        base = _DEFAULTS[name]
        extra = sorted(set(overrides) - set(base))
        if extra:
            raise ConfigError(f"unknown {name} options {extra}; known: {sorted(base)}")
        cfg = {**base, **{k: v for k, v in overrides.items() if v is not None}}
        if int(cfg["steps"]) < 1 or int(cfg["image_size"]) < 32:
            raise ConfigError(f"steps must be >= 1 and image_size >= 32, got {cfg['steps']}")
        cfg["steps"], cfg["image_size"] = int(cfg["steps"]), int(cfg["image_size"])
        cfg["rows"] = _check_list("rows", cfg["rows"], ROWS)
        cfg["fusions"] = _check_list("fusions", cfg["fusions"], list(FUSIONS))
        if name == "table5":
            from semreg.sim.noise import NoiseConfig

            NoiseConfig.resolve(cfg["noise"])  # NoiseError (a SemregError) on a bad preset
            _check_list("localization", [cfg["localization"]], LOCALIZATIONS)
        if name == "noise":
            cfg["components"] = _check_list("components", cfg["components"], COMPONENTS)
            cfg["controllers"] = _check_list("controllers", cfg["controllers"], CONTROLLERS)
            cfg["localizations"] = _check_list("localizations", cfg["localizations"], LOCALIZATIONS)
            cfg["drives"] = _check_list("drives", cfg["drives"], DRIVES)
            cfg["multipliers"] = [float(m) for m in cfg["multipliers"]]
            if any(not m >= 0 for m in cfg["multipliers"]):
                raise ConfigError(f"noise multipliers must be >= 0, got {cfg['multipliers']}")
        if name == "fusion":
            flipping_perturbation(float(cfg["confidence"]), float(cfg["flip"]))  # validates
        self.name = name
        self.config: dict[str, Any] = cfg

    # ------------------------------------------------------------------ settings
    def phases(self) -> list[list[str]]:
        """Setting names per phase (module docstring)."""
        c = self.config
        if self.name == "table5":
            return [["clean"], ["noisy_free", "noisy_paired"]]
        if self.name == "fusion":
            return [["classifier", "flipping"]]
        later = []
        for comp in c["components"]:
            ctrls = c["controllers"] if comp in ("actuation", "all") else c["controllers"][:1]
            for m in c["multipliers"]:
                for ctrl in ctrls:
                    for loc in c["localizations"]:
                        for drive in c["drives"]:
                            later.append(f"{comp}-{_fmt_mult(m)}-{ctrl}-{loc}-{drive}")
        return [["clean"], list(dict.fromkeys(later))]

    def inputs(self, key: RunKey, done: Mapping[RunKey, dict[str, Any]]) -> dict[str, Any]:
        """The clean run's actions for a paired run; nothing otherwise."""
        if key.setting.endswith("paired"):
            clean = done.get(RunKey("clean", key.house, key.seed))
            if clean is None:
                raise ConfigError(f"paired run {key.run_id} needs the clean run first")
            return {"actions": list(clean["actions"])}
        return {}

    def shared(self, folder: Path | None) -> dict[str, Any]:
        """The image-only scene head's weights (trained once, cached in the folder)."""
        if "scene_classifier" not in self.config["rows"]:
            return {}
        from evaluation.scene_classifier import SceneTrainConfig, load_or_train
        from semreg.classify.model import RegionClassifier

        tower = RegionClassifier.from_pretrained()
        cfg = SceneTrainConfig(**self.config["scene"])
        cache = None if folder is None else folder / "scene_classifier.npz"
        head = load_or_train(tower, cache, cfg)
        return {"scene_weight": head.weight.tolist(), "scene_bias": head.bias.tolist()}

    # ------------------------------------------------------------------ one run
    def models(self, shared: Mapping[str, Any], cache: dict[str, Any]) -> Models:
        """The run's models, built once per process (``cache``) and reused."""
        import numpy as np

        from evaluation.scene_classifier import SceneClassifier
        from semreg.classify.model import RegionClassifier

        if "classifier" not in cache:
            cache["classifier"] = RegionClassifier.from_pretrained()
        tower = cache["classifier"]
        f = int(tower.bb.pooled_dim)
        w = np.asarray(shared.get("scene_weight", np.zeros((14, f))), dtype=np.float32)
        b = np.asarray(shared.get("scene_bias", np.zeros(14)), dtype=np.float32)
        mkey = f"models:{self.config['mapper']}"
        if mkey not in cache:
            cache[mkey] = Models(tower, SceneClassifier(tower, w, b), str(self.config["mapper"]))
        models: Models = cache[mkey]
        models.scene = SceneClassifier(tower, w, b)
        return models

    def run(
        self,
        key: RunKey,
        inputs: Mapping[str, Any],
        shared: Mapping[str, Any],
        cache: dict[str, Any],
    ) -> dict[str, Any]:
        """Compute one run (module docstring); JSON-ready dict (``_maps`` = label grids)."""
        c = self.config
        common: dict[str, Any] = {
            "models": self.models(shared, cache),
            "steps": c["steps"],
            "image_size": c["image_size"],
            "seed": key.seed,
            "rows": c["rows"],
            "fusions": c["fusions"],
        }
        s = key.setting
        actions = inputs.get("actions")
        if self.name == "table5":
            if s == "clean":
                out = run_shared_episode(key.house, keep_maps=True, **common)
            else:
                out = run_shared_episode(
                    key.house,
                    noise=c["noise"],
                    localization=c["localization"],
                    actions=actions if s == "noisy_paired" else None,
                    **common,
                )
        elif self.name == "fusion":
            perturb = None
            if s == "flipping":
                perturb = flipping_perturbation(float(c["confidence"]), float(c["flip"]))
            elif s != "classifier":
                raise ConfigError(f"unknown fusion setting {s!r}")
            out = run_shared_episode(key.house, perturb=perturb, keep_maps=True, **common)
        else:
            p = parse_noise_setting(s)
            if p["component"] == "none":
                out = run_shared_episode(key.house, **common)
            else:
                out = run_shared_episode(
                    key.house,
                    noise=noise_config(p["component"], p["multiplier"], p["controller"]),
                    localization=p["localization"],
                    actions=actions if p["drive"] == "paired" else None,
                    **common,
                )
        maps = out.pop("maps", None)
        gt = out.pop("gt", None)
        if maps is not None:
            out["_maps"] = {**{k: v for k, v in maps.items()}, "_gt": gt}
        return out

    # ------------------------------------------------------------------ aggregate
    def summarize(self, runs: Mapping[RunKey, dict[str, Any]]) -> dict[str, Any]:
        """See :func:`evaluation.experiments.suite_summary.summarize`."""
        from evaluation.experiments.suite_summary import summarize

        settings = [s for p in self.phases() for s in p]
        describe = parse_noise_setting if self.name == "noise" else None
        return summarize(self.name, self.config, runs, settings, describe)

    def figures(
        self, folder: Path, runs: Mapping[RunKey, dict[str, Any]], summary: Mapping[str, Any]
    ) -> list[Path]:
        """See :func:`evaluation.experiments.suite_summary.figures`."""
        from evaluation.experiments.suite_summary import figures

        return figures(self.name, self.config, folder, runs, summary)


def make_experiment(name: str, **config: Any) -> SuiteExperiment:
    """The experiment ``name`` (``table5`` | ``noise`` | ``fusion``) with ``config``
    overrides of its defaults; :class:`ConfigError` on unknown names or values."""
    return SuiteExperiment(name, **config)
