"""LoCoBot actuation noise after habitat-sim's ``pyrobot_noisy_controls``.

The tables are PyRobot's LoCoBot / LoCoBot-Lite measurements as habitat-sim ships them: per
controller (ILQR, Proportional, Movebase) and per motion type (linear = a forward move,
rotational = a turn), a Gaussian on the **translation** noise (along the motion, perpendicular
to it) and one on the **rotation** noise. Each entry is ``(means, variances)``: the second list
is a variance, the standard deviation is its square root. Translations are metres, rotations
radians, the noise is absolute per action (it does not scale with the step length).

How habitat-sim applies it, and how we mirror it in base-frame ``(dx, dy, dtheta)``:

1. Sample the translation noise ``(n_par, n_perp)`` and the rotation noise ``n_rot``, each
   component a normal truncated to ``mean ± 3σ``. For a forward move ``n_par`` is also bounded
   below by ``−0.95·0.25 m`` (the robot always moves forwards); for a turn ``n_rot`` is bounded
   below by ``−0.95·|10°|`` (the robot always turns the commanded way; with the ILQR table this
   bound is tighter than −3σ and really truncates).
2. Scale all noise by ``noise_multiplier`` (after truncation, as habitat does).
3. Multiply the translation noise by ``sign(translate_amount + 1e-8)`` (+1 for forward and for
   turns, whose translate amount is 0) and the rotation noise by ``sign(rotate_amount + 1e-8)``
   (+1 for forward and left, −1 for right): left and right turns mirror each other's *rotation*
   noise so both overshoot on average; the translation noise of a turn is not mirrored.
4. Translate by ``(translate_amount + n_par)`` along the agent's forward axis and ``n_perp``
   along its +X axis, which in habitat's agent frame (−Z forward, +X right, +Y up) points to
   the **right**; then rotate by ``rotate_amount + n_rot`` about +Y (counter-clockwise seen from
   above, i.e. positive = left).

Translation first, then rotation, both in the frame at the start of the action, is exactly our
delta convention (``pose_next = se2_compose(pose, delta)``), so::

    dx     = commanded_dx + s_t · n_par
    dy     = −s_t · n_perp                 (habitat's +X is our −y)
    dtheta = commanded_dtheta + s_r · n_rot

With the LoCoBot ILQR table a forward move therefore overshoots by 1.4 cm, drifts 0.9 cm to
the right and turns 0.008 rad to the left on average.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from semreg.errors import NoiseError
from semreg.sim.actions import Action
from semreg.sim.noise_common import (
    FloatArray,
    Resolvable,
    check_action,
    check_rng,
    check_scalar,
)
from semreg.sim.noise_common import truncated_normal as _truncnorm

#: Truncation of every component, in standard deviations (habitat: "always truncate to 3 σ").
TRUNCATION_SIGMAS = 3.0
#: Fraction of the commanded amount the noise may remove at most (habitat: −0.95·|amount|).
MIN_MOTION_FRACTION = 0.95
#: Sign offset habitat adds before taking the sign, so that a zero amount counts as positive.
_SIGN_EPS = 1e-8


class Controller(Resolvable):
    """LoCoBot controller."""

    ILQR = "ilqr"
    PROPORTIONAL = "proportional"
    MOVEBASE = "movebase"


class Robot(Resolvable):
    """Robot of the PyRobot noise tables."""

    LOCOBOT = "locobot"
    LOCOBOT_LITE = "locobot-lite"


class MotionNoiseTable(NamedTuple):
    """Noise of one motion type: translation (parallel, perpendicular) and rotation.

    Means and **variances**; metres for translation, radians for rotation.
    """

    translation_mean: tuple[float, float]
    translation_var: tuple[float, float]
    rotation_mean: float
    rotation_var: float


class ControllerNoiseTable(NamedTuple):
    """Noise of one controller: during a forward move (linear) and during a turn (rotational)."""

    linear: MotionNoiseTable
    rotational: MotionNoiseTable


def _t(tm: tuple[float, float], tv: tuple[float, float], rm: float, rv: float) -> MotionNoiseTable:
    return MotionNoiseTable(tm, tv, rm, rv)


#: PyRobot's measured actuation noise as listed in habitat-sim
#: (``habitat_sim/agent/controls/pyrobot_noisy_controls.py``, ``pyrobot_noise_models``).
LOCOBOT_NOISE_TABLES: dict[Robot, dict[Controller, ControllerNoiseTable]] = {
    Robot.LOCOBOT: {
        Controller.ILQR: ControllerNoiseTable(
            linear=_t((0.014, 0.009), (0.006, 0.005), 0.008, 0.004),
            rotational=_t((0.003, 0.003), (0.002, 0.003), 0.023, 0.012),
        ),
        Controller.PROPORTIONAL: ControllerNoiseTable(
            linear=_t((0.017, 0.042), (0.007, 0.023), 0.031, 0.026),
            rotational=_t((0.001, 0.005), (0.001, 0.004), 0.043, 0.017),
        ),
        Controller.MOVEBASE: ControllerNoiseTable(
            linear=_t((0.074, 0.036), (0.019, 0.033), 0.189, 0.038),
            rotational=_t((0.002, 0.003), (0.0, 0.002), 0.219, 0.019),
        ),
    },
    Robot.LOCOBOT_LITE: {
        Controller.ILQR: ControllerNoiseTable(
            linear=_t((0.142, 0.023), (0.008, 0.008), 0.031, 0.028),
            rotational=_t((0.002, 0.002), (0.001, 0.002), 0.122, 0.03),
        ),
        Controller.PROPORTIONAL: ControllerNoiseTable(
            linear=_t((0.135, 0.043), (0.007, 0.009), 0.049, 0.009),
            rotational=_t((0.002, 0.002), (0.002, 0.001), 0.054, 0.061),
        ),
        Controller.MOVEBASE: ControllerNoiseTable(
            linear=_t((0.192, 0.117), (0.055, 0.144), 0.128, 0.143),
            rotational=_t((0.002, 0.001), (0.001, 0.001), 0.173, 0.025),
        ),
    },
}


class NoiseBounds(NamedTuple):
    """Truncation bounds of the raw (unscaled, unsigned) noise of one action."""

    translation_lower: FloatArray  # (2,) metres
    translation_upper: FloatArray  # (2,) metres
    rotation_lower: float  # radians
    rotation_upper: float  # radians


class LoCoBotActuationNoise:
    """PyRobot LoCoBot actuation noise (habitat-sim's ``PyRobotNoisyActuationSpec``).

    Args:
        robot: ``"locobot"`` or ``"locobot-lite"`` (or a :class:`Robot`), any case.
        controller: ``"ilqr"``, ``"proportional"`` or ``"movebase"`` (or a
            :class:`Controller`), any case.
        noise_multiplier: scales every noise sample (after truncation); 0 = noise-free.

    Raises:
        NoiseError: unknown robot/controller, negative or non-finite multiplier.
    """

    __slots__ = ("_controller", "_noise_multiplier", "_robot")

    def __init__(
        self,
        robot: Robot | str = Robot.LOCOBOT,
        controller: Controller | str = Controller.ILQR,
        noise_multiplier: float = 1.0,
    ) -> None:
        self._robot = Robot.resolve(robot)
        self._controller = Controller.resolve(controller)
        self._noise_multiplier = check_scalar(noise_multiplier, "noise_multiplier")

    @property
    def robot(self) -> Robot:
        """The robot of the table."""
        return self._robot

    @property
    def controller(self) -> Controller:
        """The controller of the table."""
        return self._controller

    @property
    def noise_multiplier(self) -> float:
        """Scale of every noise sample."""
        return self._noise_multiplier

    def __repr__(self) -> str:
        return (
            f"LoCoBotActuationNoise(robot={self.robot.value!r}, "
            f"controller={self.controller.value!r}, noise_multiplier={self.noise_multiplier})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LoCoBotActuationNoise):
            return NotImplemented
        return (self.robot, self.controller, self.noise_multiplier) == (
            other.robot,
            other.controller,
            other.noise_multiplier,
        )

    def __hash__(self) -> int:
        return hash((self.robot, self.controller, self.noise_multiplier))

    # ----------------------------------------------------------------------------- tables
    def table(self, action: Action | str) -> MotionNoiseTable:
        """The noise table used for ``action``: linear for forward, rotational for turns."""
        a = check_action(action)
        tables = LOCOBOT_NOISE_TABLES[self.robot][self.controller]
        return tables.linear if a is Action.FORWARD else tables.rotational

    def bounds(self, action: Action | str) -> NoiseBounds:
        """Truncation bounds of the raw noise of ``action`` (before multiplier and sign)."""
        a = check_action(action)
        t = self.table(a)
        cmd = a.commanded_delta()
        tm, ts = np.asarray(t.translation_mean), np.sqrt(np.asarray(t.translation_var))
        t_lo, t_hi = tm - TRUNCATION_SIGMAS * ts, tm + TRUNCATION_SIGMAS * ts
        rs = math.sqrt(t.rotation_var)
        r_lo = t.rotation_mean - TRUNCATION_SIGMAS * rs
        r_hi = t.rotation_mean + TRUNCATION_SIGMAS * rs
        if a is Action.FORWARD:
            t_lo[0] = max(t_lo[0], -MIN_MOTION_FRACTION * abs(float(cmd[0])))
        else:
            r_lo = max(r_lo, -MIN_MOTION_FRACTION * abs(float(cmd[2])))
        return NoiseBounds(t_lo, t_hi, float(r_lo), float(r_hi))

    # ---------------------------------------------------------------------------- sampling
    def sample(self, action: Action | str, rng: np.random.Generator) -> FloatArray:
        """Intended true motion of one ``action``: commanded + noise.

        Returns:
            (3,) float64 ``(dx forward m, dy left m, dtheta rad)`` in the base frame at the
            start of the action.
        """
        return self.sample_batch(action, 1, rng)[0]

    def sample_batch(self, action: Action | str, n: int, rng: np.random.Generator) -> FloatArray:
        """``n`` independent samples of :meth:`sample`, shape (n, 3)."""
        a = check_action(action)
        check_rng(rng)
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise NoiseError(f"n must be a positive integer, got {n!r}")
        t = self.table(a)
        b = self.bounds(a)
        cmd = a.commanded_delta()
        k = float(self.noise_multiplier)
        n_trans = k * _truncnorm(
            rng,
            t.translation_mean,
            np.sqrt(t.translation_var),
            b.translation_lower,
            b.translation_upper,
            size=(int(n), 2),
        )
        n_rot = k * _truncnorm(
            rng,
            t.rotation_mean,
            math.sqrt(t.rotation_var),
            b.rotation_lower,
            b.rotation_upper,
            size=(int(n),),
        )
        s_t = float(np.sign(cmd[0] + _SIGN_EPS))
        s_r = float(np.sign(cmd[2] + _SIGN_EPS))
        out = np.empty((int(n), 3))
        out[:, 0] = cmd[0] + s_t * n_trans[:, 0]
        out[:, 1] = cmd[1] - s_t * n_trans[:, 1]  # habitat's perpendicular axis points right
        out[:, 2] = cmd[2] + s_r * n_rot
        return out
