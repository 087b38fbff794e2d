"""Env: observation contract, collision, determinism, noise integration, bad input."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from semreg.errors import SemregError, SimError
from semreg.geometry import se2_compose
from semreg.sim import Action, Env, EnvConfig, House, HouseConfig, generate_house
from semreg.sim.house import house_from_plan
from semreg.sim.layout import Plan, PlanRoom

SMALL = EnvConfig(width=64, height=48)


@cache
def house(seed: int = 2) -> House:
    return generate_house(seed)


@cache
def box_room() -> House:
    plan = Plan(rooms=[PlanRoom("bedroom", (0, 0, 80, 60))])
    return house_from_plan(plan, config=HouseConfig(furnish=False))


def test_observation_contract() -> None:
    env = Env(house(), SMALL, seed=0)
    obs = env.reset()
    expected = {
        "rgb": ((48, 64, 3), np.uint8),
        "depth": ((48, 64, 1), np.float32),
        "odometry": ((3,), np.float64),
        "reported_pose": ((3,), np.float64),
        "pose": ((3,), np.float64),
        "semantic": ((48, 64), np.int32),
        "region": ((48, 64), np.int16),
        "object_id": ((48, 64), np.int32),
    }
    assert set(obs) == set(expected) | {"action", "collided", "step"}
    for key, (shape, dtype) in expected.items():
        assert obs[key].shape == shape and obs[key].dtype == dtype, key
    assert obs["action"] is None and obs["step"] == 0 and obs["collided"] is False
    np.testing.assert_array_equal(obs["odometry"], np.zeros(3))
    np.testing.assert_array_equal(obs["reported_pose"], obs["pose"])
    obs = env.step("left")
    assert obs["action"] == "left" and obs["step"] == 1
    labels = house().room_labels
    sem = obs["semantic"]
    np.testing.assert_array_equal(obs["region"], np.where(sem >= 0, labels[np.maximum(sem, 0)], -1))
    assert env.intrinsics.width == 64 and env.intrinsics.height == 48


def test_noise_free_motion_is_commanded() -> None:
    h = box_room()
    rect = h.rooms[0].rect
    start = np.array([(rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2, 0.0])
    env = Env(h, SMALL, seed=0)
    env.reset(start)
    expect = start.copy()
    for a in ["left", "forward", "right", "right", "forward"]:
        obs = env.step(a)
        expect = se2_compose(expect, Action(a).commanded_delta())
        np.testing.assert_allclose(obs["pose"], expect, atol=1e-12)
        np.testing.assert_allclose(obs["reported_pose"], expect, atol=1e-12)
        np.testing.assert_allclose(obs["odometry"], Action(a).commanded_delta(), atol=1e-12)


def test_blocked_forward_stops_at_the_wall() -> None:
    h = box_room()
    rect = h.rooms[0].rect
    r = h.config.agent_radius
    env = Env(h, SMALL, seed=0)
    env.reset((rect[2] - 1.0, (rect[1] + rect[3]) / 2, 0.0))
    collided = []
    for _ in range(8):
        obs = env.step("forward")
        collided.append(obs["collided"])
        assert obs["pose"][0] <= rect[2] - r + 1e-9
    assert not collided[0] and collided[-1]
    assert obs["pose"][0] >= rect[2] - r - 0.011  # moved as far as free (1 cm sub-steps)
    # turning in place always works, even touching the wall
    obs = env.step("left")
    assert not obs["collided"] and obs["pose"][2] == pytest.approx(np.radians(10))


@pytest.mark.parametrize("noise", ["none", "actuation_only", "seed_noisy"])
def test_never_passes_through_walls(noise: str) -> None:
    h = house()
    env = Env(h, EnvConfig(width=16, height=16, noise=noise), seed=3)
    obs = env.reset()
    rng = np.random.default_rng(0)
    prev = obs["pose"]
    for _ in range(250):
        a = ["forward", "forward", "forward", "left", "right"][int(rng.integers(5))]
        obs = env.step(a)
        cur = obs["pose"]
        s = np.linspace(0, 1, 30)[:, None]
        path = prev[None, :2] + s * (cur[None, :2] - prev[None, :2])
        assert h.is_free(path).all()
        rr, cc, inside = h.world_to_cell(path)
        assert inside.all() and not h.wall_grid[rr, cc].any()
        prev = cur


@pytest.mark.parametrize("noise", ["none", "seed_noisy"])
def test_same_seed_identical_arrays(noise: str) -> None:
    cfg = EnvConfig(width=32, height=32, noise=noise)
    runs = []
    for _ in range(2):
        env = Env(house(), cfg, seed=11)
        seq = [env.reset()]
        for a in ["forward", "left", "forward", "forward", "right", "forward"]:
            seq.append(env.step(a))
        runs.append(seq)
    for o1, o2 in zip(*runs, strict=True):
        for k in o1:
            np.testing.assert_array_equal(o1[k], o2[k], err_msg=k)
    other = Env(house(), cfg, seed=12).reset()
    assert not np.array_equal(other["pose"], runs[0][0]["pose"])


def test_noisy_odometry_drifts_from_truth() -> None:
    env = Env(house(), EnvConfig(width=16, height=16, noise="actuation_only"), seed=5)
    env.reset()
    for _ in range(30):
        obs = env.step("left")
    # actuation noise moves the true pose, commanded odometry does not follow it
    assert np.abs(obs["pose"] - obs["reported_pose"]).max() > 1e-4
    np.testing.assert_allclose(obs["odometry"], Action.LEFT.commanded_delta())


def test_generator_seed_accepted() -> None:
    a = Env(house(), SMALL, seed=np.random.default_rng(4)).reset()
    b = Env(house(), SMALL, seed=np.random.default_rng(4)).reset()
    np.testing.assert_array_equal(a["pose"], b["pose"])


def test_bad_input() -> None:
    h = house()
    env = Env(h, SMALL, seed=0)
    with pytest.raises(SimError, match="reset"):
        env.step("forward")
    with pytest.raises(SimError, match="reset"):
        _ = env.pose
    env.reset()
    before = env.pose
    with pytest.raises(SimError, match="unknown action"):
        env.step("jump")
    with pytest.raises(SimError, match="unknown action"):
        env.step(3)  # type: ignore[arg-type]
    np.testing.assert_array_equal(env.pose, before)
    with pytest.raises(SimError, match="finite"):
        env.reset((np.nan, 0.0, 0.0))
    with pytest.raises(SimError, match="shape"):
        env.reset((0.0, 0.0))
    with pytest.raises(SimError, match="outside"):
        env.reset((1e3, 1e3, 0.0))
    occ = np.argwhere(h.occupancy_grid & ~h.wall_grid & (h.room_grid >= 0))
    xy = h.frame.cell_to_world(occ[:1])[0]
    with pytest.raises(SimError, match="collides"):
        env.reset((xy[0], xy[1], 0.0))
    np.testing.assert_array_equal(env.pose, before)
    for bad_seed in ("1", 1.0, True, -3):
        with pytest.raises(SimError, match="seed"):
            Env(h, SMALL, seed=bad_seed)  # type: ignore[arg-type]
    with pytest.raises(SimError, match="width"):
        EnvConfig(width=0)
    with pytest.raises(SimError, match="height"):
        EnvConfig(height=100000)
    with pytest.raises(SimError, match="agent_radius"):
        Env(h, EnvConfig(agent_radius=0.25))
    with pytest.raises(SemregError):
        Env(h, EnvConfig(noise="very_noisy"))
    with pytest.raises(SimError, match="House"):
        Env("house", SMALL)  # type: ignore[arg-type]


def test_agent_alias_and_more_bad_input() -> None:
    from semreg.sim.agent import Agent

    assert Agent is Env
    h = house()
    env = Agent(h, SMALL, seed=1)
    obs = env.reset()
    before, reported = env.pose, env.reported_pose
    for bad in ((np.inf, 0.0, 0.0), (0.0, 0.0, np.nan), "abc", [[0.0, 0.0, 0.0]], ()):
        with pytest.raises(SimError):
            env.reset(bad)
    for action in (None, "", "forwards", Action.FORWARD.value.upper() + "!"):
        with pytest.raises(SimError, match="unknown action"):
            env.step(action)  # type: ignore[arg-type]
    # refused calls leave the state (true pose, reported pose, step count) untouched
    np.testing.assert_array_equal(env.pose, before)
    np.testing.assert_array_equal(env.reported_pose, reported)
    assert env.steps == obs["step"] == 0
    # image sizes: too small, too large, not an integer
    for kw in ({"width": 4}, {"height": 0}, {"width": 4096}, {"width": 64.5}):
        with pytest.raises(SimError, match=r"width|height"):
            EnvConfig(**kw)
    with pytest.raises(SimError, match="hfov"):
        EnvConfig(hfov_deg=180.0)
    with pytest.raises(SimError, match="camera_height"):
        Env(h, EnvConfig(width=16, height=16, camera_height=h.ceiling_height + 1.0))
    with pytest.raises(SemregError, match="controller"):
        Env(h, EnvConfig(noise={"actuation": {"kind": "locobot", "controller": "pid"}}))
    with pytest.raises(SemregError):
        env.render((0.0, np.nan, 0.0))
    with pytest.raises(SimError, match="seed"):
        Env(h, SMALL, seed=np.random.RandomState(0))  # type: ignore[arg-type]
