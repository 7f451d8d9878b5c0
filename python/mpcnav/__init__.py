"""mpcnav from Python: the simulator's worlds, its sparse reward and the NMPC expert as
Gymnasium environments, the 70-goal evaluation protocol, and the Rust learner's policy files.

Everything here runs the Rust crates of mpcnav (``navsim``, ``mpc-expert``, the policy file of
``shm-types``) through the native module ``mpcnav._core``; nothing is reimplemented in Python.

    import gymnasium as gym
    import mpcnav

    env = gym.make("mpcnav/Static-v0")            # or gym.make("mpcnav/World-v0", path="w.toml")
    obs, info = env.reset(seed=1)
    action = env.unwrapped.expert_action()        # the NMPC teacher's action here
    obs, reward, terminated, truncated, info = env.step(action)

    rates = mpcnav.evaluate(mpcnav.load_policy("run/learner/checkpoints/ckpt-100000"), "static")
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Optional, Sequence, Union

import gymnasium as gym
import numpy as np

try:
    from . import _core
except ImportError as e:  # the sources without their native core
    raise ImportError(
        f"mpcnav's native core (mpcnav._core) is not built beside {os.path.dirname(__file__)}: "
        "install the package with `pip install ./python` (or `maturin develop -m "
        "python/Cargo.toml` in a virtual environment), or run its tests with python/run-tests.sh"
    ) from e
from ._core import ACT_DIM, EVAL_SEED, OBS_DIM, Policy, builtin_worlds
from .env import NavEnv

__all__ = [
    "ACT_DIM",
    "EVAL_SEED",
    "OBS_DIM",
    "WORLDS",
    "Expert",
    "NavEnv",
    "Policy",
    "builtin_worlds",
    "evaluate",
    "load_policy",
]

#: Registered environment id -> built-in world name, one per world the simulator has
#: (``static`` -> ``mpcnav/Static-v0``, ``train1`` -> ``mpcnav/Train1-v0``, ...).
WORLDS = {f"mpcnav/{w.capitalize()}-v0": w for w in builtin_worlds()}

for _env_id, _world in WORLDS.items():
    if _env_id not in gym.registry:
        gym.register(_env_id, entry_point="mpcnav.env:NavEnv", kwargs={"world": _world})
if "mpcnav/World-v0" not in gym.registry:
    # A scenario file: gym.make("mpcnav/World-v0", path="my_world.toml").
    gym.register("mpcnav/World-v0", entry_point="mpcnav.env:NavEnv")

PathLike = Union[str, "os.PathLike[str]"]


def load_policy(path: PathLike) -> Policy:
    """A policy trained by the Rust learner: a ``policy.bin`` or a checkpoint directory.
    Calling it on an observation gives the deterministic (mean) action."""
    return _core.load_policy(os.fspath(path))


class Expert:
    """The NMPC expert of one world, with the expert process's solver and parameters, for a
    state the caller gives. It carries a warm start between calls as the expert process does
    for one actor; ``reset()`` drops it (the next solve is cold and converged, as
    ``mpc-expert solve``)."""

    def __init__(self, world: PathLike = "static", params: Optional[dict] = None):
        self._core = _core.Expert(os.fspath(world), None if params is None else json.dumps(params))

    def action(
        self,
        pose: Sequence[float],
        goal: Sequence[float],
        time_s: float = 0.0,
    ) -> np.ndarray:
        """The normalised action (2 values in [-1, 1]) at ``pose`` = (x, y, theta) for
        ``goal`` = (x, y), obstacles where they are at world time ``time_s``."""
        x, y, theta = (float(v) for v in pose)
        gx, gy = (float(v) for v in goal)
        return self._core.action((x, y, theta), (gx, gy), float(time_s))

    def reset(self) -> None:
        self._core.reset()

    @property
    def params(self) -> dict:
        """Every effective parameter."""
        return json.loads(self._core.params)

    @property
    def solve_us(self) -> list:
        """Microseconds each solve took."""
        return self._core.solve_us


def evaluate(
    policy: Union[Policy, Callable[[np.ndarray], Any]],
    world: PathLike = "static",
    seed: int = EVAL_SEED,
) -> dict:
    """The 70-goal evaluation protocol of ``launcher eval`` on ``world`` with ``policy`` (a
    :class:`Policy` or any callable from a 24-value observation to 2 action values). Returns
    ``success_rate``, ``collision_rate``, ``timeout_rate`` (fractions, as ``launcher eval``
    prints in percent), ``scenario_name``, ``seed`` and ``goals`` (each goal's outcome)."""
    return json.loads(_core.evaluate(policy, os.fspath(world), int(seed)))
