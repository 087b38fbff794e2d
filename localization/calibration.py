"""Online odometer calibration: learn the reported motion's systematic error from the steps
that scan matching verified, and remove it from the prior of later steps.

Why: the registration backends take the reported motion as their prior, and wherever the scan
cannot constrain a direction (one wall, a corridor, too few points) the estimate *is* the
prior there. A wheel or visual odometer's error is partly systematic — the seed's noisy pose
sensor over-reports every distance by 2.5 cm and every turn by 0.0157 rad in the turned
direction, with only 1 mm / 1 mrad of random spread — so a calibrated prior is far better
than the raw one in exactly the steps that need it.

Model, per step, in polar form of a relative motion ``(ρ, φ, Δθ)`` (distance, direction of
travel in the start frame, heading change)::

    ρ_reported  = ρ  + o_ρ · sign(ρ)
    Δθ_reported = Δθ + o_θ · sign(Δθ)

with unknown offsets ``o_ρ``, ``o_θ`` (either sign; zero for an unbiased odometer) and the
direction of travel kept. Each offset is learnt separately for two classes of step — for
``o_θ``: turns (``|Δθ_reported| ≥ turn_threshold``) and the small heading changes of
straight moves; for ``o_ρ``: moves (``ρ_reported ≥ move_threshold``) and the small
displacements of turns in place — since an odometer's error on a commanded turn need not be
its error on the residual yaw of a straight move. Samples come from full scan-matching
steps (``source == "icp"`` without fallback): each gives ``ρ_reported − ρ_est`` and
``sign(Δθ_reported)·(Δθ_reported − Δθ_est)``; the offsets are medians over the last
``window`` samples of their class.

The corrected prior's per-step σ cannot be read off the one-step residuals, which mix the
prior's error with the scan matcher's. The two differ in how they grow: the prior's errors
add up (a random walk, variance ``k·σ_p²`` over ``k`` steps), a scan-to-map matcher's stay
bounded (about ``2·σ_s²`` between two poses). So the robust variance (1.4826 × MAD, squared)
of the ``k``-step residuals is fitted as ``a + b·k`` over the lags ``1, 2, 4, 8, 16`` within
runs of consecutive verified steps, and ``σ_p = sigma_inflation · √b`` (floored) is the
calibrated prior's σ — per component (along x, y of the start frame, and heading; x and y
share the larger). It shrinks only when the data show that the corrected prior is good.

Pooling and a stored calibration. A sample is the scan matcher's estimate, and that
estimate is drawn towards its prior wherever the scan constrains the step weakly; until a
class is corrected its samples are therefore drawn towards the *uncorrected* report, and
its offset is learnt too small. The small classes fill slowly (10–20 % of the steps), so
without pooling they stay uncorrected for most of a run: over 36 ``seed_noisy`` episodes
of the simulator's odometer (true offsets 0.025 m and 0.0157 rad in every class) the
planar odometry's samples give 0.0207 m and 0.0139 rad for the small classes against
0.0245 m and 0.0158 rad for the large ones. With ``pool_classes`` a small class is
corrected by the large class's offset as soon as the calibration has its ``min_samples``,
and the learnt small-class offsets are 0.0227 m and 0.0156 rad. The first ``min_samples``
steps (30–60 steps of a run) get no correction at all unless a stored calibration
(``initial_offsets``) covers them, and they keep the uncalibrated prior's σ unless the
stored calibration also gives its σ (``initial_sigma``). An odometer's systematic error and
its random spread are properties of the robot, so what one run learnt is a valid start for
the next (docs/results/localization.md); the online estimate replaces both once it has its samples.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from localization._copying import deepcopy_sharing
from localization.errors import LocalizationConfigError
from localization.geometry import as_pose, se2_between, se2_compose, wrap_angle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationParams:
    """Calibration settings: ``window`` samples kept, ``min_samples`` before corrections
    apply, ``refit_every`` samples between refits, ``sigma_inflation`` and floors (m, rad)
    of the calibrated prior's σ, and ``max_offset_m`` / ``max_offset_rad``: larger
    estimated offsets are not applied (a calibration that far off means the samples are not
    what the model assumes);
    ``move_threshold`` (m) / ``turn_threshold`` (rad) split the step classes.

    ``initial_offsets``: ``(o_ρ small, o_ρ moves, o_θ small, o_θ turns)`` of a stored
    calibration of this odometer (e.g. :attr:`OdometerCalibration.class_offsets` at the end
    of an earlier run), applied from the first step until the online estimate has
    ``min_samples``. None (or all zeros, stored as None): no correction before the online
    estimate. ``initial_sigma``: ``(σ_xy [m], σ_θ [rad])`` of the stored calibration's
    corrected prior (:attr:`OdometerCalibration.prior_sigma` of the same earlier run), the
    prior's σ until the online estimate has ``min_samples`` (floored like the online one;
    dropped for the uncalibrated covariance if the online offsets come out beyond
    ``max_offset_m`` / ``max_offset_rad``); None: the uncalibrated prior's covariance until
    then. A stored σ without stored offsets holds the *uncorrected* report tight: right
    only for an odometer known to be unbiased. A stored σ makes the prior rule
    the MAP step, so it must come from this odometer: one that does not describe it makes
    the odometry deaf to the scan, and the online estimate does not recover, its samples
    being pulled onto the wrong prior (on the biased ``seed_noisy`` odometer, offsets of
    zero with the 5 mm / 3 mrad σ: mean ATE 0.97 m over 40 episodes; nothing in this class
    tests a stored calibration, docs/localization.md, Known limits). Why both: with the
    offsets alone
    the first 30–60 steps kept the uncalibrated σ (about 1.7° per step under the
    experiment's ``seed_noisy`` setting) for a prior that is accurate to 0.06°, and the
    scan matcher's heading errors on a young map (up to 1.2° in one step) turned the whole
    run (docs/results/localization.md). ``pool_classes``: a
    class with fewer than ``min_samples // 2`` samples takes the other class's online
    offset of the same quantity (moves ↔ small displacements, turns ↔ small heading
    changes) instead of none. A class's offset is therefore its own samples' median, else
    (pooled) the other class's, else its stored offset, else 0. Why pooling: the small
    classes fill slowly (10–20 % of the steps), and their samples are pulled towards the
    uncorrected report until they are corrected (module docstring, "Pooling")."""

    window: int = 300
    min_samples: int = 30
    refit_every: int = 10
    sigma_inflation: float = 2.0
    floor_xy: float = 0.005
    floor_theta: float = 0.003
    max_offset_m: float = 0.10
    max_offset_rad: float = 0.10
    move_threshold: float = 0.05
    turn_threshold: float = 0.05
    initial_offsets: tuple[float, float, float, float] | None = None
    initial_sigma: tuple[float, float] | None = None
    pool_classes: bool = False

    def __post_init__(self) -> None:
        if self.window < 2 or not 1 <= self.min_samples <= self.window or self.refit_every < 1:
            raise LocalizationConfigError(
                "need window >= 2, 1 <= min_samples <= window and refit_every >= 1"
            )
        vals: tuple[float, ...] = (self.sigma_inflation, self.floor_xy, self.floor_theta)
        vals = (*vals, self.max_offset_m, self.max_offset_rad)
        if not all(math.isfinite(v) and v > 0 for v in vals):
            raise LocalizationConfigError(f"calibration scales must be finite and > 0: {vals}")
        if self.initial_offsets is not None:
            offs4 = _numbers(self.initial_offsets, 4, "initial_offsets", "finite numbers")
            offs = (offs4[0], offs4[1], offs4[2], offs4[3])
            if not _within_bounds(offs, self):
                raise LocalizationConfigError(
                    f"initial_offsets {offs} beyond max_offset_m / max_offset_rad "
                    f"({self.max_offset_m}, {self.max_offset_rad})"
                )
            # zero offsets correct nothing; None keeps the report's bits (no polar round trip)
            object.__setattr__(self, "initial_offsets", offs if any(offs) else None)
        if self.initial_sigma is not None:
            sig = _numbers(
                self.initial_sigma, 2, "initial_sigma", "finite numbers > 0 (m, rad)", positive=True
            )
            object.__setattr__(self, "initial_sigma", (sig[0], sig[1]))


def _numbers(
    given: object, n: int, name: str, what: str, positive: bool = False
) -> tuple[float, ...]:
    """``given`` as ``n`` finite floats (with ``positive``: each > 0, its square finite),
    else :class:`LocalizationConfigError` saying that ``name`` must be ``n`` ``what``
    (strings, scalars and None entries included)."""
    try:
        if isinstance(given, (str, bytes)):
            raise TypeError("a string")
        vals = tuple(float(v) for v in given)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as exc:
        raise LocalizationConfigError(f"{name} must be {n} {what}, got {given!r} ({exc})") from exc
    ok = all(math.isfinite(v) and (not positive or (v > 0 and math.isfinite(v * v))) for v in vals)
    if len(vals) != n or not ok:
        raise LocalizationConfigError(f"{name} must be {n} {what}, got {given!r}")
    return vals


def _within_bounds(offs: tuple[float, float, float, float], p: CalibrationParams) -> bool:
    """Whether offsets ``(o_ρ small, o_ρ moves, o_θ small, o_θ turns)`` are within the
    plausible ``max_offset_m`` / ``max_offset_rad``."""
    return max(abs(offs[0]), abs(offs[1])) <= p.max_offset_m and (
        max(abs(offs[2]), abs(offs[3])) <= p.max_offset_rad
    )


def _robust_sigma(x: FloatArray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


class OdometerCalibration:
    """The online calibration of one odometer (module docstring)."""

    def __deepcopy__(self, memo: dict[int, Any]) -> OdometerCalibration:
        # the sample pairs are appended and dropped, never changed in place
        return deepcopy_sharing(self, memo, frozenset({"_pairs"}))

    def __init__(self, params: CalibrationParams | None = None) -> None:
        self.params = params or CalibrationParams()
        w = self.params.window
        # per class (0 = small, 1 = large motion): distance and heading samples
        self._rho: tuple[deque[float], deque[float]] = (deque(maxlen=w), deque(maxlen=w))
        self._theta: tuple[deque[float], deque[float]] = (deque(maxlen=w), deque(maxlen=w))
        # (reported, verified, run id): a run is a stretch of consecutive verified steps
        self._pairs: deque[tuple[FloatArray, FloatArray, int]] = deque(maxlen=w)
        self._run = 0
        self._since_fit = 0
        self._initial = self.params.initial_offsets
        self._offsets = self._initial or (0.0, 0.0, 0.0, 0.0)
        self._cov: FloatArray | None = None
        self._initial_cov: FloatArray | None = None
        if self.params.initial_sigma is not None:
            sxy, sth = self.params.initial_sigma
            self._initial_cov = self._floored_cov(sxy, sth)

    @property
    def offsets(self) -> tuple[float, float]:
        """Applied offsets of the large-motion classes ``(o_ρ [m] of moves, o_θ [rad] of
        turns)`` (until calibrated: the stored ``initial_offsets``, else zeros)."""
        return self._offsets[1], self._offsets[3]

    @property
    def class_offsets(self) -> tuple[float, float, float, float]:
        """All applied offsets: ``(o_ρ small, o_ρ moves, o_θ small, o_θ turns)`` (the
        values to store as a later run's ``initial_offsets``)."""
        return self._offsets

    @property
    def calibrated(self) -> bool:
        """Whether corrections are applied (enough samples, offsets within bounds)."""
        return self._cov is not None

    def _apply_offsets(
        self, u: FloatArray, offsets: tuple[float, float, float, float]
    ) -> FloatArray:
        rho = math.hypot(u[0], u[1])
        phi = math.atan2(u[1], u[0])
        o_rho = offsets[1] if rho >= self.params.move_threshold else offsets[0]
        o_th = offsets[3] if abs(u[2]) >= self.params.turn_threshold else offsets[2]
        rho_c = max(rho - o_rho, 0.0) if rho > 0 else 0.0
        th = float(u[2])
        th_c = th - o_th * math.copysign(1.0, th) if th != 0.0 else 0.0
        if th != 0.0 and th_c * th < 0:
            th_c = 0.0  # the offset cannot flip the turn's direction
        return np.array([rho_c * math.cos(phi), rho_c * math.sin(phi), float(wrap_angle(th_c))])

    def correct(self, reported: ArrayLike) -> FloatArray:
        """The reported motion (3,) with the learnt systematic error removed (until
        calibrated: with the stored ``initial_offsets``, else unchanged). Raises
        :class:`~localization.errors.PoseError` on a bad motion."""
        u = as_pose(reported, "odometry").reshape(3)
        if self.calibrated or self._initial is not None:
            return self._apply_offsets(u, self._offsets)
        return u.copy()

    def covariance(self) -> FloatArray | None:
        """(3, 3) covariance of a corrected prior (base frame), or None until calibrated."""
        return None if self._cov is None else self._cov.copy()

    def initial_covariance(self) -> FloatArray | None:
        """(3, 3) covariance of the prior before the online estimate exists (base frame): the
        stored calibration's (``initial_sigma``, floored), or None without one."""
        return None if self._initial_cov is None else self._initial_cov.copy()

    @property
    def prior_sigma(self) -> tuple[float, float] | None:
        """``(σ_xy [m], σ_θ [rad])`` of the calibrated prior (the value to store as a later
        run's ``initial_sigma``), or None until calibrated."""
        if self._cov is None:
            return None
        return math.sqrt(float(self._cov[0, 0])), math.sqrt(float(self._cov[2, 2]))

    def _floored_cov(self, sxy: float, sth: float) -> FloatArray:
        sxy = max(sxy, self.params.floor_xy)
        sth = max(sth, self.params.floor_theta)
        return np.diag([sxy**2, sxy**2, sth**2])

    def interrupt(self) -> None:
        """Mark a step without verification (fallback, partial): the next sample starts a
        new run, so multi-step residuals never span it."""
        self._run += 1

    def update(self, reported: ArrayLike, verified: ArrayLike) -> None:
        """Add one step: the reported motion (3,) and the scan-verified motion (3,)."""
        u = as_pose(reported, "odometry").reshape(3)
        v = as_pose(verified, "verified").reshape(3)
        rho_u, rho_v = math.hypot(u[0], u[1]), math.hypot(v[0], v[1])
        p = self.params
        if rho_u > 0:
            self._rho[int(rho_u >= p.move_threshold)].append(rho_u - rho_v)
        if u[2] != 0.0:
            err = math.copysign(1.0, float(u[2])) * float(wrap_angle(u[2] - v[2]))
            self._theta[int(abs(u[2]) >= p.turn_threshold)].append(err)
        self._pairs.append((u, v, self._run))
        self._since_fit += 1
        if self._since_fit >= self.params.refit_every or not self.calibrated:
            self._since_fit = 0
            self._refit()

    def _refit(self) -> None:
        p = self.params
        if len(self._pairs) < p.min_samples:
            return
        half = max(1, p.min_samples // 2)
        fallback = self._initial or (0.0, 0.0, 0.0, 0.0)

        def med(qs: tuple[deque[float], deque[float]], c: int, slot: int) -> float:
            # own samples, then (pooled) the other class's, then the stored offset
            for q in (qs[c], qs[1 - c]) if p.pool_classes else (qs[c],):
                if len(q) >= half:
                    return float(np.median(q))
            return fallback[slot]

        offs = (
            med(self._rho, 0, 0),
            med(self._rho, 1, 1),
            med(self._theta, 0, 2),
            med(self._theta, 1, 3),
        )
        if not _within_bounds(offs, p):
            # implausible offsets say the stored calibration may not fit either: its σ would
            # hold the prior tight on a report that is off, so the report's σ applies again
            self._offsets, self._cov, self._initial_cov = fallback, None, None
            return
        corrected = np.array([self._apply_offsets(u, offs) for u, _, _ in self._pairs])
        verified = np.array([v for _, v, _ in self._pairs])
        runs = np.array([r for _, _, r in self._pairs])
        lags, var = [], []
        for k in (1, 2, 4, 8, 16):
            res = _lag_residuals(corrected, verified, runs, k)
            if len(res) >= 5:
                lags.append(k)
                var.append([_robust_sigma(res[:, i]) ** 2 for i in range(3)])
        if len(lags) >= 2:
            a = np.stack([np.ones(len(lags)), np.asarray(lags, float)], axis=1)
            slope = np.maximum(np.linalg.lstsq(a, np.asarray(var), rcond=None)[0][1], 0.0)
        else:  # too short a history to split the two: the one-step spread (conservative)
            slope = np.asarray(var[0]) if var else np.full(3, np.inf)
        if not np.all(np.isfinite(slope)):
            return
        sig = np.sqrt(slope) * p.sigma_inflation
        self._offsets = offs
        self._cov = self._floored_cov(float(max(sig[0], sig[1])), float(sig[2]))


def _lag_residuals(
    corrected: FloatArray, verified: FloatArray, runs: NDArray[np.int64], k: int
) -> FloatArray:
    """(M, 3) errors of the ``k``-step composed corrected prior against the composed verified
    motion, in the window's start frame, for every window inside one run."""
    n = len(corrected)
    starts = [i for i in range(n - k + 1) if runs[i] == runs[i + k - 1]]
    if not starts:
        return np.zeros((0, 3))
    idx = np.asarray(starts)
    pc = np.zeros((len(idx), 3))
    pv = np.zeros((len(idx), 3))
    for j in range(k):
        pc = se2_compose(pc, corrected[idx + j])
        pv = se2_compose(pv, verified[idx + j])
    return se2_between(pv, pc)
