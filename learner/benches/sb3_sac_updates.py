"""Stable-Baselines3's SAC on the learner benchmark's shapes, for a side-by-side comparison
with `cargo bench -p learner --bench sac_updates` on the same machine and load.

Same shapes as the Rust benchmark: 24-d observations, 2-d actions, 256x256 MLPs, batch 256,
100,000 random transitions in the buffer; times `SAC.train(gradient_steps=N)`, i.e. SB3's own
update loop (critic, actor and temperature steps, Polyak update), with no environment steps.

Run with the torch that `make setup` installed plus SB3 (the version measured in the README):
    pip install --target /tmp/sb3 stable-baselines3==2.9.2 gymnasium numpy cloudpickle pandas matplotlib
    PYTHONPATH=/tmp/sb3 ~/.cache/mpcnav/torch-2.13.0/bin/python learner/benches/sb3_sac_updates.py
Environment: THREADS (torch intra-op threads, default 1), N (timed updates, default 1000).
"""

import os
import time

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

OBS_DIM, ACT_DIM = 24, 2


class Shapes(gym.Env):
    """Only the spaces matter: the benchmark never steps the environment."""

    observation_space = gym.spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)

    def reset(self, seed=None, options=None):
        return np.zeros(OBS_DIM, np.float32), {}

    def step(self, action):
        return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}


def main():
    torch.set_num_threads(int(os.environ.get("THREADS", "1")))
    timed = int(os.environ.get("N", "1000"))
    model = SAC(
        "MlpPolicy",
        Shapes(),
        batch_size=256,
        buffer_size=100_000,
        learning_starts=0,
        policy_kwargs=dict(net_arch=[256, 256]),
        device="cpu",
        verbose=0,
    )
    model.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    # The Rust benchmark's data: uniform observations and actions, a sparse reward of 100.
    for k in range(100_000):
        model.replay_buffer.add(
            rng.random(OBS_DIM, dtype=np.float32)[None],
            rng.random(OBS_DIM, dtype=np.float32)[None],
            rng.uniform(-1.0, 1.0, ACT_DIM).astype(np.float32)[None],
            np.array([100.0 if k % 97 == 0 else 0.0]),
            np.array([k % 500 == 0]),
            [{}],
        )
    model.train(gradient_steps=30, batch_size=256)
    start = time.perf_counter()
    model.train(gradient_steps=timed, batch_size=256)
    elapsed = time.perf_counter() - start
    print(
        f"sb3 {stable_baselines3.__version__} sac threads={torch.get_num_threads()}: "
        f"{timed / elapsed:7.1f} updates/s ({elapsed / timed * 1e3:.2f} ms/update, {timed} updates)"
    )


if __name__ == "__main__":
    main()
