"""Env steps per second from Python, and the latency of `expert_action`.

Random actions on one core, through the full Gymnasium stack (`gym.make` with its wrappers:
passive checker, order enforcing) and through the bare environment (`.unwrapped`). Target:
at least 30,000 steps/s per core with random actions. `expert_action` is timed along an
episode driven by the expert itself (warm starts, as an MPC episode of an actor).

    python python/benches/bench_env.py [--world static] [--steps 200000] [--expert-steps 300]

Prints one JSON object per measurement.
"""

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np

import mpcnav
from mpcnav._machine import cpu_model


def steps_per_s(env, steps, seed):
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(steps, 2)).astype(np.float32)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="static")
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--expert-steps", type=int, default=300)
    args = ap.parse_args()
    env_id = next(k for k, v in mpcnav.WORLDS.items() if v == args.world)
    machine = {"cpu": cpu_model(), "python": platform.python_version()}

    for label, env in (("gym.make", gym.make(env_id)), ("unwrapped", gym.make(env_id).unwrapped)):
        best = max(steps_per_s(env, args.steps, seed) for seed in (1, 2, 3))
        print(json.dumps({"bench": "env_steps_per_s", "world": args.world, "stack": label,
                          "steps": args.steps, "best_of_3": round(best), **machine}))

    env = gym.make(env_id).unwrapped
    env.reset(seed=1)
    times = []
    for _ in range(args.expert_steps):
        t0 = time.perf_counter()
        action = env.expert_action()
        times.append(time.perf_counter() - t0)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    us = np.array(times) * 1e6
    print(json.dumps({"bench": "expert_action_us", "world": args.world, "calls": len(us),
                      "median": round(float(np.median(us))), "p90": round(float(np.percentile(us, 90))),
                      "p99": round(float(np.percentile(us, 99))), **machine}))


if __name__ == "__main__":
    main()
