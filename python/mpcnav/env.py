"""The Gymnasium environment over the Rust simulator: the training rules, the NMPC expert."""

from __future__ import annotations

import json
import os
from typing import Optional

import gymnasium as gym
import numpy as np

from . import _core

_LIDAR_RAYS = _core.OBS_DIM - 4


class NavEnv(gym.Env):
    """One mpcnav world with the rules the actors train under: a sparse reward (+goal reward
    on reaching the goal, after which a new goal appears and the episode goes on; the failure
    reward and ``terminated`` on a collision or when stuck), ``truncated`` at the world's
    episode length, random starts.

    Observation: 24 float32 values (20 lidar ranges / max range, goal distance / scale, goal
    bearing / pi, nearest return / max range, its bearing / pi). Action: 2 float32 values in
    [-1, 1] (linear and angular velocity over their limits); values outside are clipped, a
    NaN or a wrong shape raises ``ValueError``.

    ``info`` of ``step``: ``outcome`` (``"goal"``, ``"collision"``, ``"stuck"``,
    ``"timeout"`` or None), ``goals`` (reached this episode), ``pose`` (x, y, theta),
    ``goal`` (x, y); ``reset`` gives ``pose``, ``goal`` and ``goals`` = 0.

    Args:
        world: a built-in world name (``static``, ``dynamic``, ``train1``..``train5``,
            ``unseen``, ``office``).
        path: a scenario TOML file instead (``mpcnav/World-v0``).
        render_mode: None or ``"rgb_array"`` (the simulator's picture of the episode so far).
        expert_params: overrides of the NMPC expert's parameters (as an ``mpc-expert solve``
            instance's ``"params"``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}  # per world in __init__

    def __init__(
        self,
        world: Optional[str] = None,
        path: Optional[os.PathLike] = None,
        render_mode: Optional[str] = None,
        expert_params: Optional[dict] = None,
    ):
        if (world is None) == (path is None):
            raise ValueError(
                "give one of world= (a built-in name) or path= (a scenario file), not "
                + ("both" if world is not None else "neither")
            )
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        source = world if world is not None else os.fspath(path)
        if path is not None and not os.path.exists(source):
            raise ValueError(f"scenario file {source} does not exist")
        self._sim = _core.Sim(
            source,
            0,
            None if expert_params is None else json.dumps(expert_params),
            render_mode == "rgb_array",
        )
        self.render_mode = render_mode
        # One frame per control period (the world's dt_s).
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._sim.dt_s)}
        high = np.ones(_core.OBS_DIM, dtype=np.float32)
        low = np.zeros(_core.OBS_DIM, dtype=np.float32)
        high[_LIDAR_RAYS] = np.float32(self._sim.max_goal_distance * 1.5)  # goal noise margin
        low[_LIDAR_RAYS + 1] = low[_LIDAR_RAYS + 3] = -1.0
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (_core.ACT_DIM,), dtype=np.float32)
        self._seeded = False

    @property
    def world_name(self) -> str:
        return self._sim.world_name

    @property
    def max_episode_steps(self) -> int:
        return self._sim.max_episode_steps

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        if seed is not None:
            if not 0 <= seed < 2**64:
                raise ValueError(f"seed must be in [0, 2^64), got {seed}")
            obs, pose = self._sim.reseed(seed)
        elif not self._seeded:
            # Unseeded first reset: a seed from Gymnasium's own generator (entropy-seeded).
            obs, pose = self._sim.reseed(int(self.np_random.integers(0, 2**63)))
        else:
            obs, pose = self._sim.reset()
        self._seeded = True
        return obs, {"pose": pose, "goal": self._sim.goal, "goals": 0}

    def step(self, action):
        if not self._seeded:
            raise gym.error.ResetNeeded("call reset() before step()")
        obs, reward, terminated, truncated, outcome, goals, pose = self._sim.step(action)
        info = {"outcome": outcome, "goals": goals, "pose": pose, "goal": self._sim.goal}
        return obs, float(reward), terminated, truncated, info

    def expert_action(self) -> np.ndarray:
        """The NMPC expert's action for the current state (the same solver and parameters as
        the expert process, in-process, with its warm start carried through the episode)."""
        return self._sim.expert_action()

    def expert_instance(self) -> dict:
        """The current state as an ``mpc-expert solve`` instance (pose, goal, obstacles now,
        world, parameters): to reproduce one expert decision from the command line."""
        return json.loads(self._sim.expert_instance())

    def render(self):
        if self.render_mode == "rgb_array":
            return self._sim.render()
        return None
