"""The NMPC expert from Python against `mpc-expert solve` (the same solver, one process away)."""

import json

import gymnasium as gym
import numpy as np
import pytest

import mpcnav

from conftest import run_cli


def cli_action(instance):
    """`mpc-expert solve`'s first control, normalised as the actors normalise it."""
    out = json.loads(run_cli("mpc-expert", "solve", "--instance", "-",
                             stdin=json.dumps(instance)).stdout)
    v, w = out["controls"][0]
    world = out["world"]
    return np.clip([v / world["max_linear_mps"], w / world["max_angular_radps"]], -1, 1)


@pytest.mark.parametrize("world,seed", [("static", 2), ("dynamic", 5), ("train3", 1)])
def test_expert_action_is_the_clis_solution(world, seed):
    env = gym.make(f"mpcnav/{world.capitalize()}-v0").unwrapped
    env.reset(seed=seed)
    for _ in range(25):  # somewhere along the way, with moving obstacles moved
        env.step(np.array([0.6, 0.2], np.float32))
    env.reset()  # a new episode: the expert's first solve is cold, as the CLI's
    for _ in range(3):
        env.step(np.array([0.5, -0.1], np.float32))
    instance = env.expert_instance()
    ours = env.expert_action()
    np.testing.assert_allclose(ours, cli_action(instance), atol=1e-6)


def test_expert_for_a_state_matches_the_environments_expert():
    env = gym.make("mpcnav/Dynamic-v0").unwrapped
    env.reset(seed=8)
    for _ in range(10):
        env.step(np.array([0.4, 0.3], np.float32))
    sim = env._sim
    # The world clock: obstacles where they are now, which Expert computes from time_s.
    expert = mpcnav.Expert("dynamic")
    ours = expert.action(sim.pose, sim.goal, time_s=sim.time_s)
    instance = env.expert_instance()
    np.testing.assert_allclose(ours, cli_action(instance), atol=1e-6)
    assert len(expert.solve_us) == 1 and expert.params["mode"] == "rti"


def test_the_warm_start_carries_over_and_reset_drops_it():
    expert = mpcnav.Expert("static")
    pose, goal = (-3.0, -3.0, 0.5), (3.0, 2.0)
    cold = expert.action(pose, goal)
    warm = expert.action(pose, goal)  # two real-time iterations from the shifted plan
    expert.reset()
    np.testing.assert_array_equal(expert.action(pose, goal), cold)
    assert np.isfinite(warm).all() and (np.abs(warm) <= 1).all()


def test_the_expert_drives_to_goals_without_collisions():
    env = gym.make("mpcnav/Static-v0").unwrapped
    env.reset(seed=3)
    goals = collisions = 0
    for _ in range(600):
        _, _, terminated, truncated, info = env.step(env.expert_action())
        goals += info["outcome"] == "goal"
        collisions += info["outcome"] == "collision"
        if terminated or truncated:
            env.reset()
    assert goals >= 3 and collisions == 0, (goals, collisions)


def test_expert_params_override_and_are_checked():
    assert mpcnav.Expert("static", params={"horizon_steps": 10}).params["horizon_steps"] == 10
    with pytest.raises(ValueError, match="params.horizon is not a known parameter"):
        mpcnav.Expert("static", params={"horizon": 10})
    with pytest.raises(ValueError, match="nearest_return"):
        mpcnav.Expert("static", params={"sensing": "nearest_return"})
    with pytest.raises(ValueError, match="outside the arena"):
        mpcnav.Expert("static").action((0, 0, 0), (40.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        mpcnav.Expert("static").action((float("nan"), 0, 0), (1.0, 0.0))
    with pytest.raises(ValueError, match="unknown world|not a built-in"):
        mpcnav.Expert("atlantis")
