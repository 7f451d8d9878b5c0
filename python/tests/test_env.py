"""The Gymnasium environments against the Rust simulator and Gymnasium's and SB3's checkers."""

import math
import re
import struct
import tomllib
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import mpcnav

from conftest import cli_error_line, run_cli, write_random_policy

ALL_IDS = sorted(mpcnav.WORLDS)


def test_every_builtin_world_is_registered():
    expected = {"mpcnav/Static-v0", "mpcnav/Dynamic-v0", "mpcnav/Unseen-v0", "mpcnav/Office-v0",
                *(f"mpcnav/Train{i}-v0" for i in range(1, 6))}
    assert set(ALL_IDS) == expected
    assert sorted(mpcnav.WORLDS.values()) == sorted(mpcnav.builtin_worlds())
    for env_id in ALL_IDS + ["mpcnav/World-v0"]:
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_gymnasium_and_sb3_checkers_pass(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure here
        gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    assert env.observation_space.shape == (24,)
    assert env.action_space.shape == (2,)
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()


def test_a_scenario_file_makes_an_environment(tmp):
    text = gym.make("mpcnav/Static-v0").unwrapped._sim.scenario_toml
    path = tmp / "mine.toml"
    path.write_text(text.replace('name = "static"', 'name = "mine"'))
    env = gym.make("mpcnav/World-v0", path=str(path))
    assert env.unwrapped.world_name == "mine"
    gym_check_env(env.unwrapped, skip_render_check=True)


def f32_bits(values):
    return [struct.unpack("<I", struct.pack("<f", float(v)))[0] for v in values]


def f64_bits(values):
    return [struct.unpack("<Q", struct.pack("<d", float(v)))[0] for v in values]


@pytest.mark.parametrize("world,seed", [("static", 7), ("dynamic", 11), ("office", 3)])
def test_steps_equal_the_rust_simulator_bit_for_bit(world, seed):
    """Same seed and actions: the same observations, rewards, flags and poses as navsim's own
    loop (navsim/examples/rollout.rs), through resets after terminal or truncated steps. The
    actions mix the expert's (goals), random ones (collisions) and standing still (stuck)."""
    rng = np.random.default_rng(seed)
    env = gym.make(f"mpcnav/{world.capitalize()}-v0")
    obs, info = env.reset(seed=seed)
    ours = [("reset", obs, info["pose"])]
    actions = []
    for step in range(1500):
        phase = (step // 100) % 4
        if phase in (0, 1):
            action = env.unwrapped.expert_action()
        elif phase == 2:
            action = np.clip(rng.normal([0.4, 0.0], [0.6, 0.8]), -1, 1).astype(np.float32)
        else:
            action = np.zeros(2, np.float32)
        actions.append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        ours.append(("step", obs, reward, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()
            ours.append(("reset", obs, info["pose"]))

    text = "\n".join(f"{float(a)!r} {float(b)!r}" for a, b in actions) + "\n"
    lines = run_cli("rollout", world, str(seed), stdin=text).stdout.splitlines()
    assert len(lines) == len(ours)
    outcomes = set()
    for line, entry in zip(lines, ours):
        fields = line.split()
        assert fields[0] == entry[0]
        assert f32_bits(entry[1]) == [int(x, 16) for x in fields[1:25]]
        if entry[0] == "reset":
            assert f64_bits(entry[2]) == [int(x, 16) for x in fields[25:28]]
            continue
        _, _, reward, terminated, truncated, info = entry
        assert f32_bits([reward]) == [int(fields[25], 16)]
        term, trunc, goal, collided, stuck = (f == "1" for f in fields[26:31])
        assert (terminated, truncated) == (term, trunc)
        assert f64_bits(info["pose"]) == [int(x, 16) for x in fields[31:34]]
        want = "collision" if collided else "stuck" if stuck else "goal" if goal else (
            "timeout" if trunc else None)
        assert info["outcome"] == want
        outcomes.add(want)
    assert {"goal", "stuck"} <= outcomes, outcomes


def scenario(env):
    return tomllib.loads(env.unwrapped._sim.scenario_toml)


def test_standing_still_is_stuck_after_the_worlds_window():
    env = gym.make("mpcnav/Static-v0")
    task = scenario(env)["task"]
    env.reset(seed=5)
    for step in range(1, task["stuck_steps"] + 1):
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        if step < task["stuck_steps"]:
            assert (reward, terminated, info["outcome"]) == (0.0, False, None)
    assert terminated and not truncated
    assert info["outcome"] == "stuck"
    assert reward == task["failure_reward"]


def test_an_episode_is_truncated_at_the_worlds_length(tmp):
    env = gym.make("mpcnav/Static-v0")
    text = env.unwrapped._sim.scenario_toml.replace(
        "max_episode_steps = 1000", "max_episode_steps = 30")
    assert "max_episode_steps = 30" in text
    path = tmp / "short.toml"
    path.write_text(text)
    env = gym.make("mpcnav/World-v0", path=path)
    env.reset(seed=2)
    turn = np.array([0.0, 1.0], np.float32)  # spin on the spot...
    for step in range(1, 31):
        # ...but leave the stuck radius now and then, so only the length can end it.
        action = np.array([1.0, 0.0], np.float32) if step % 10 == 0 else turn
        _, _, terminated, truncated, info = env.step(action)
        if terminated:
            pytest.fail(f"ended by {info['outcome']} at step {step}")
    assert truncated and info["outcome"] == "timeout"
    assert env.unwrapped.max_episode_steps == 30


def test_a_goal_is_rewarded_and_respawned_within_the_episode():
    env = gym.make("mpcnav/Static-v0")
    goal_reward = scenario(env)["task"]["goal_reward"]
    obs, info = env.reset(seed=1)
    for _ in range(400):
        obs, reward, terminated, truncated, info = env.step(env.unwrapped.expert_action())
        assert not terminated, info
        if info["outcome"] == "goal":
            break
    assert info["outcome"] == "goal" and reward == goal_reward and info["goals"] == 1
    first_goal = info["goal"]
    obs, reward, terminated, truncated, info = env.step(env.unwrapped.expert_action())
    assert info["goal"] == first_goal  # the new goal stays until it is reached
    assert not terminated


def test_reset_with_a_seed_is_reproducible_and_seeds_differ():
    env = gym.make("mpcnav/Dynamic-v0")
    a = env.reset(seed=42)
    steps_a = [env.step(np.array([0.5, 0.1], np.float32))[0] for _ in range(20)]
    b = env.reset(seed=42)
    steps_b = [env.step(np.array([0.5, 0.1], np.float32))[0] for _ in range(20)]
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1]["pose"] == b[1]["pose"]
    np.testing.assert_array_equal(np.array(steps_a), np.array(steps_b))
    c = env.reset(seed=43)
    assert c[1]["pose"] != a[1]["pose"]


def test_random_starts_spread_over_the_arena():
    env = gym.make("mpcnav/Static-v0")
    env.reset(seed=9)
    poses = [env.reset()[1]["pose"] for _ in range(200)]
    xs = np.array([p[0] for p in poses])
    thetas = np.array([p[2] for p in poses])
    h = scenario(env)["arena"]["half_size_m"]
    assert (np.abs(xs) < h).all()
    assert (xs < 0).sum() > 60 and (xs > 0).sum() > 60
    assert (thetas < 0).sum() > 60 and (thetas > 0).sum() > 60


def test_vector_api_steps_several_environments():
    envs = gym.make_vec("mpcnav/Static-v0", num_envs=3, vectorization_mode="sync")
    obs, infos = envs.reset(seed=[1, 2, 3])
    assert obs.shape == (3, 24) and obs.dtype == np.float32
    assert not np.array_equal(obs[0], obs[1])
    ended = np.zeros(3, bool)
    for _ in range(60):
        obs, rewards, terminated, truncated, infos = envs.step(np.zeros((3, 2), np.float32))
        ended |= terminated
    assert obs.shape == (3, 24) and rewards.shape == (3,)
    assert ended.all()  # standing still: every copy got stuck and was reset
    envs.close()
    # One process per environment: the same observations as the same seeds in this one.
    async_envs = gym.make_vec("mpcnav/Static-v0", num_envs=2, vectorization_mode="async")
    obs_async, _ = async_envs.reset(seed=[1, 2])
    np.testing.assert_array_equal(obs_async, gym.make_vec(
        "mpcnav/Static-v0", num_envs=2, vectorization_mode="sync").reset(seed=[1, 2])[0])
    async_envs.step(np.zeros((2, 2), np.float32))
    async_envs.close()


def test_rgb_array_render_is_the_simulators_picture():
    env = gym.make("mpcnav/Static-v0", render_mode="rgb_array")
    env.reset(seed=3)
    # One frame per control period.
    assert env.metadata["render_fps"] == round(1 / scenario(env)["robot"]["dt_s"]) == 5
    first = env.render()
    assert first.shape == (640, 640, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 5  # arena, walls, obstacles, goal
    for _ in range(15):
        env.step(np.array([1.0, 0.3], np.float32))
    later = env.render()
    assert (later != first).any(0).any()  # the path and the robot moved
    gym_check_env(gym.make("mpcnav/Dynamic-v0", render_mode="rgb_array").unwrapped)
    plain = gym.make("mpcnav/Static-v0")
    plain.reset(seed=3)
    assert plain.render() is None


def launcher_world_error(policy, world):
    """What `launcher eval --world WORLD` prints for a bad world (it reads the policy first)."""
    return cli_error_line(run_cli("launcher", "eval", "--checkpoint", str(policy), "--world",
                                  world, check=False))


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    return write_random_policy(tmp_path_factory.mktemp("policy") / "policy.bin", seed=1)


def test_an_unknown_world_raises_the_clis_message(policy):
    with pytest.raises(ValueError) as e:
        mpcnav.NavEnv(world="atlantis")
    assert str(e.value) == launcher_world_error(policy, "atlantis")
    with pytest.raises(ValueError, match="does not exist"):
        gym.make("mpcnav/World-v0", path="no/such/file.toml")


def test_a_malformed_scenario_raises_the_clis_message(tmp, policy):
    bad = tmp / "bad.toml"
    bad.write_text('name = "bad"\n[arena]\nhalf_size_m = "five"\n')
    with pytest.raises(ValueError) as e:
        gym.make("mpcnav/World-v0", path=bad)
    assert str(e.value) == launcher_world_error(policy, str(bad))
    assert "bad.toml" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "action,message",
    [
        (np.zeros(3, np.float32), "got 3 values"),
        (np.zeros((1, 2), np.float32), "shape (1, 2)"),
        ("go", "got a str"),
        (np.array([math.nan, 0.0], np.float32), "action[0] is NaN"),
        ([0.0, math.inf], "action[1] is inf"),
    ],
)
def test_a_bad_action_raises_and_the_environment_goes_on(action, message):
    env = gym.make("mpcnav/Static-v0", disable_env_checker=True)
    env.reset(seed=1)
    before = env.unwrapped._sim.pose
    with pytest.raises(ValueError, match=re.escape(message)):
        env.step(action)
    assert env.unwrapped._sim.pose == before  # nothing was stepped
    env.step(np.array([0.2, 0.0], np.float32))


def test_step_before_reset_is_refused():
    env = mpcnav.NavEnv(world="static")
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))


def test_bad_constructor_arguments_raise():
    with pytest.raises(ValueError, match="not both"):
        mpcnav.NavEnv(world="static", path="x.toml")
    with pytest.raises(ValueError, match="render_mode"):
        mpcnav.NavEnv(world="static", render_mode="human")
    with pytest.raises(ValueError, match="params.horizon is not a known parameter"):
        mpcnav.NavEnv(world="static", expert_params={"horizon": 3})
