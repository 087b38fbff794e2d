"""Faults inside the localiser: a failure raised in the odometry, the keyframe store or GTSAM
after the step's input checks (so after its state began to change) leaves the localiser
byte-identical, and the next good step gives what it would have given without the fault."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from reliability_helpers import (
    STREAM,
    box_stream,
    build_localizer,
    build_mapper,
    localizer_hash,
    mapper_hash,
)

from localization.errors import LocalizationError, StepError
from localization.graph.admission import ClosureAdmission
from localization.graph.core import IsamGraph
from localization.graph.verification import PoseGraph
from localization.loop_closure import KeyframeStore
from localization.odometry import KissIcpOdometry
from localization.pipeline import Localizer
from localization.planar import PlanarScanOdometry
from semreg.maps import GlobalRegionMap

#: The step at which the faults come (the graph has a few poses, the odometry a map).
WARM = 5


class Fault(RuntimeError):
    """The injected failure (a stand-in for a C++ exception from KISS-ICP or GTSAM)."""


@contextmanager
def fault(cls: type, name: str, exc: type[BaseException] = Fault) -> Iterator[list[int]]:
    """Patch ``cls.name`` to run the original (so state changes first), then raise; yields a
    one-item list counting the calls, so a test can insist that the stage was reached."""
    original = getattr(cls, name)
    calls = [0]

    def broken(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        original(*args, **kwargs)
        raise exc(f"injected into {cls.__name__}.{name}")

    setattr(cls, name, broken)
    try:
        yield calls
    finally:
        setattr(cls, name, original)


#: (stage, class, method) a step in each mode passes through, after its input checks.
STAGES: dict[str, list[tuple[str, type, str]]] = {
    "odometry": [("dead reckoning", Localizer, "_accumulate")],
    "icp": [
        ("odometry register", KissIcpOdometry, "step"),
        ("pose accumulation", Localizer, "_accumulate"),
    ],
    "filter": [("odometry register", KissIcpOdometry, "step")],
    "pose_graph": [
        ("odometry register", KissIcpOdometry, "step"),
        ("graph update", IsamGraph, "_update"),
        ("keyframe store", KeyframeStore, "add"),
        ("marginal covariance", IsamGraph, "marginal_covariance"),
    ],
}
PLANAR_STAGES: dict[str, list[tuple[str, type, str]]] = {
    "icp": [("odometry register", PlanarScanOdometry, "step")],
    "filter": [("odometry register", PlanarScanOdometry, "step")],
    "pose_graph": [("odometry register", PlanarScanOdometry, "step")],
}


def _cases() -> list[Any]:
    out = []
    for mode, stages in STAGES.items():
        for stage, cls, name in stages:
            out.append(pytest.param(mode, "kiss", cls, name, id=f"{mode}-kiss-{stage}"))
    for mode, stages in PLANAR_STAGES.items():
        for stage, cls, name in stages:
            out.append(pytest.param(mode, "planar", cls, name, id=f"{mode}-planar-{stage}"))
    return out


def _step(loc: Localizer, k: int) -> Any:
    return loc.step(STREAM[k]["depth"], STREAM[k]["odometry"])


@pytest.mark.parametrize(("mode", "backend", "cls", "name"), _cases())
def test_fault_inside_a_step_rolls_back(mode: str, backend: str, cls: type, name: str) -> None:
    good, hurt = build_localizer(mode, backend), build_localizer(mode, backend)
    for k in range(WARM):
        _step(good, k)
        _step(hurt, k)
    before = localizer_hash(hurt)
    assert before == localizer_hash(good)
    with fault(cls, name) as calls, pytest.raises(StepError, match="injected") as err:
        _step(hurt, WARM)
    assert calls[0] >= 1 and isinstance(err.value.__cause__, Fault)
    assert localizer_hash(hurt) == before
    for k in range(WARM, len(STREAM)):  # the stream goes on as if the fault never came
        a, b = _step(good, k), _step(hurt, k)
        np.testing.assert_array_equal(a.pose, b.pose)
        assert (a.source, a.fallback) == (b.source, b.fallback)
    np.testing.assert_array_equal(good.trajectory(), hurt.trajectory())
    assert localizer_hash(good) == localizer_hash(hurt)


def test_interrupt_rolls_back_and_stays_an_interrupt() -> None:
    loc = build_localizer("pose_graph", "kiss")
    for k in range(WARM):
        _step(loc, k)
    before = localizer_hash(loc)
    with fault(IsamGraph, "_update", KeyboardInterrupt), pytest.raises(KeyboardInterrupt):
        _step(loc, WARM)
    assert localizer_hash(loc) == before


def test_a_localisation_error_after_the_checks_keeps_its_type() -> None:
    loc = build_localizer("pose_graph", "kiss")
    for k in range(WARM):
        _step(loc, k)
    before = localizer_hash(loc)
    with fault(KeyframeStore, "add", LocalizationError), pytest.raises(LocalizationError) as e:
        _step(loc, WARM)
    assert not isinstance(e.value, StepError)
    assert localizer_hash(loc) == before


def test_checkpoint_rollback_undoes_good_steps_repeatably() -> None:
    loc = build_localizer("pose_graph", "kiss")
    for k in range(WARM):
        _step(loc, k)
    saved, before = loc.checkpoint(), localizer_hash(loc)
    first = [_step(loc, k).pose for k in range(WARM, WARM + 3)]
    for _ in range(2):  # the same checkpoint serves twice
        loc.rollback(saved)
        assert localizer_hash(loc) == before
    again = [_step(loc, k).pose for k in range(WARM, WARM + 3)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    with pytest.raises(LocalizationError, match="this localiser"):
        build_localizer("pose_graph", "kiss").rollback(saved)


# ------------------------------------------------------------------- loop-closure stages
#: KISS-ICP over one lap of the box world with small odometry noise: the closures are
#: searched at steps 75 and 78 and one is verified and admitted at 78.
LAP = box_stream(48, 81, odometry_noise=0.01)
CLOSURE_STEPS = (75, 78)
CLOSURE_STAGES: list[tuple[str, type, str]] = [
    ("closure verification", KeyframeStore, "verify"),
    ("closure admission", ClosureAdmission, "add_loop_closure"),
    ("batch check (GNC)", PoseGraph, "verify_loop_closures"),
]


def test_faults_in_the_loop_closure_stages_roll_back() -> None:
    good, hurt = build_localizer("pose_graph", "kiss"), build_localizer("pose_graph", "kiss")
    hits = dict.fromkeys([stage for stage, _, _ in CLOSURE_STAGES], 0)
    closures = 0
    for k, obs in enumerate(LAP):
        if k in CLOSURE_STEPS:
            for stage, cls, name in CLOSURE_STAGES:
                saved, before = hurt.checkpoint(), localizer_hash(hurt)
                try:
                    with fault(cls, name) as calls:
                        hurt.step(obs["depth"], obs["odometry"])
                except StepError:
                    assert calls[0] >= 1
                    hits[stage] += 1
                else:
                    assert calls[0] == 0  # the stage did not run at this step
                    hurt.rollback(saved)
                assert localizer_hash(hurt) == before
        a = good.step(obs["depth"], obs["odometry"])
        b = hurt.step(obs["depth"], obs["odometry"])
        np.testing.assert_array_equal(a.pose, b.pose)
        assert [e.verified for e in a.loop_closures] == [e.verified for e in b.loop_closures]
        closures += sum(e.verified for e in a.loop_closures)
    assert closures >= 1 and all(n >= 1 for n in hits.values()), hits
    np.testing.assert_array_equal(good.trajectory(), hurt.trajectory())
    assert localizer_hash(good) == localizer_hash(hurt)


def test_external_closure_fault_rolls_back() -> None:
    loc = build_localizer("pose_graph", "kiss")
    for k in range(WARM):
        _step(loc, k)
    before = localizer_hash(loc)
    truth = [STREAM[k]["pose"] for k in (0, WARM - 1)]
    from localization.geometry import se2_between

    z = se2_between(truth[0], truth[1])
    with fault(IsamGraph, "_update"), pytest.raises(StepError):
        loc.add_loop_closure(0, WARM - 1, z, np.diag([1e-4, 1e-4, 1e-5]))
    assert localizer_hash(loc) == before


# --------------------------------------------------------------------------- online step
def _integrate_fails(monkeypatch: pytest.MonkeyPatch) -> Callable[[], int]:
    calls = [0]
    original = GlobalRegionMap.integrate

    def broken(self: Any, *args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        raise Fault("injected into integrate")

    monkeypatch.setattr(GlobalRegionMap, "integrate", broken)
    return lambda: (monkeypatch.setattr(GlobalRegionMap, "integrate", original), calls[0])[1]


def test_online_step_failing_after_the_localiser_rolls_it_back(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    good, hurt = build_mapper("pose_graph"), build_mapper("pose_graph")
    for obs in STREAM[:WARM]:
        good.step(obs)
        hurt.step(obs)
    before = mapper_hash(hurt)
    loc, loc_before = hurt.localizer, localizer_hash(hurt.localizer)
    undo = _integrate_fails(monkeypatch)
    with pytest.raises(Fault):
        hurt.step(STREAM[WARM])
    assert undo() == 1
    # the same localiser object, rolled back (the hash includes its identity)
    assert hurt.localizer is loc and localizer_hash(loc) == loc_before
    assert mapper_hash(hurt) == before
    for obs in STREAM[WARM:]:
        np.testing.assert_array_equal(good.step(obs).pose, hurt.step(obs).pose)
    for name, arr in good.global_map.state_arrays().items():
        np.testing.assert_array_equal(arr, hurt.global_map.state_arrays()[name])


def test_an_implausible_step_is_refused_before_any_checkpoint(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The plausibility bound runs ahead of the transaction: a glitch costs no checkpoint,
    # so its refusal does not grow with the graph.
    import localization.transaction as tx
    from localization.errors import PoseError

    loc = build_localizer("pose_graph", "kiss")
    for k in range(WARM):
        _step(loc, k)
    before = localizer_hash(loc)
    taken = [0]
    real = tx.checkpoint_of

    def counting(obj: Any) -> Any:
        taken[0] += 1
        return real(obj)

    monkeypatch.setattr(tx, "checkpoint_of", counting)
    with pytest.raises(PoseError, match="plausible"):
        loc.step(STREAM[WARM]["depth"], np.array([15.0, 0.0, 0.0]))
    assert taken[0] == 0 and localizer_hash(loc) == before
    _step(loc, WARM)
    assert taken[0] == 1
