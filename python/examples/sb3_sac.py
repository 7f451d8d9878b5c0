"""Stable-Baselines3 SAC on an mpcnav world, pure or guided by the NMPC expert as the paper
does (Dawood et al., ICRA 2023): the learning-parity check of mpcnav's learner against the
field's reference implementation, on the same environment and evaluation protocol.

MPC guidance, as mpcnav's actors do it: at the start of episode n a coin with probability
eps_n = eps_0 * 0.995^(n / 4) decides whether the MPC expert drives the whole episode; its
executed actions are stored in SB3's replay buffer as if the policy had taken them (SAC is
off-policy). eps_0 = 0.25 is the paper's MPC_SAC, eps_0 = 0 is pure SAC.

Hyperparameters are the paper's and mpcnav's learner defaults (learner/README.md): Adam 3e-4
for actor, critics and temperature, batch 256, gamma 0.99, tau 0.005, 1e6 replay, automatic
entropy tuning, two 256-unit hidden layers, one update per env step after 1,000 steps.
One difference stays: mpcnav runs two actors in parallel; SB3 steps one environment (the env
step budget is the same).

    python python/examples/sb3_sac.py --eps0 0.25 --seed 1 --out experiments/results/sb3/static-mpc_sac/seed-1

Writes into --out: evals.csv (env_steps, wall_s, success, collision, timeout per evaluation
with mpcnav.evaluate), episodes.csv (every training episode: who drove, outcome, goals,
return), result.json (final rates, wall time, env steps/s, versions, the command).
"""

import argparse
import csv
import json
import os
import pathlib
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

import mpcnav
from mpcnav._machine import cpu_model


class MpcGuidedSAC(SAC):
    """SAC whose episodes are, with probability eps_n, driven by the MPC expert."""

    def __init__(self, *args, eps0=0.25, eps_decay=0.995, eps_period_episodes=4.0, coin_seed=0,
                 **kwargs):
        super().__init__(*args, **kwargs)
        self.eps0, self.eps_decay, self.eps_period = eps0, eps_decay, eps_period_episodes
        self.coin = np.random.default_rng(coin_seed)
        self.episodes_started = 0
        self.mpc_episode = False
        self.episode_log = []
        self._episode_return = 0.0
        self._draw()

    def eps(self):
        return self.eps0 * self.eps_decay ** (self.episodes_started / self.eps_period)

    def _draw(self):
        self.mpc_episode = bool(self.eps0 > 0 and self.coin.random() < self.eps())
        self.episodes_started += 1
        self._episode_return = 0.0

    def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
        if not self.mpc_episode:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        action = self.env.envs[0].unwrapped.expert_action()[None, :]
        # The action space is [-1, 1]^2: the scaled (buffer) action is the action itself.
        return action, action

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._episode_return += float(reward[0])
        if dones[0]:
            info = infos[0]
            self.episode_log.append({
                "episode": self.episodes_started,
                "env_steps": self.num_timesteps,
                "driver": "mpc" if self.mpc_episode else "policy",
                "outcome": info.get("outcome") or "timeout",
                "goals": info.get("goals", 0),
                "return": self._episode_return,
            })
            self._draw()


class Evaluate(BaseCallback):
    """mpcnav's 70-goal protocol every `every` env steps (and at the end), deterministic
    policy."""

    def __init__(self, world, every, out_csv, t0):
        super().__init__()
        self.world, self.every, self.t0 = world, every, t0
        self.out = open(out_csv, "w", newline="")
        self.writer = csv.writer(self.out)
        self.writer.writerow(["env_steps", "wall_s", "success", "collision", "timeout"])
        self.rows = []

    def evaluate_now(self):
        policy = lambda obs: self.model.predict(obs, deterministic=True)[0]  # noqa: E731
        r = mpcnav.evaluate(policy, self.world)
        row = [self.num_timesteps, round(time.time() - self.t0, 1), r["success_rate"],
               r["collision_rate"], r["timeout_rate"]]
        self.writer.writerow(row)
        self.out.flush()
        self.rows.append(row)
        print(f"env steps {row[0]}: success {100 * row[2]:.1f} % collision {100 * row[3]:.1f} % "
              f"timeout {100 * row[4]:.1f} % ({row[1]:.0f} s)", flush=True)

    def _on_step(self):
        if self.num_timesteps % self.every == 0:
            self.evaluate_now()
        return True


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="static", help="a built-in world (default static)")
    ap.add_argument("--eps0", type=float, default=0.25, help="MPC rate at the start (0: pure SAC)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--env-steps", type=int, default=100_000)
    ap.add_argument("--eval-every", type=int, default=10_000)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--out", required=True, help="results directory (created)")
    args = ap.parse_args()
    if not 0 <= args.eps0 <= 1:
        sys.exit(f"--eps0 must be in [0, 1], got {args.eps0}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    try:  # the code this run is: the checkout's commit when it starts
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    except OSError:
        commit = ""

    env_id = next((k for k, v in mpcnav.WORLDS.items() if v == args.world), None)
    if env_id is None:
        sys.exit(f"--world must be one of {sorted(mpcnav.WORLDS.values())}, got {args.world}")
    env = gym.make(env_id)
    model = MpcGuidedSAC(
        "MlpPolicy", env, eps0=args.eps0, coin_seed=args.seed, seed=args.seed,
        learning_rate=3e-4, buffer_size=1_000_000, batch_size=256, gamma=0.99, tau=0.005,
        learning_starts=1_000, train_freq=1, gradient_steps=1, ent_coef="auto",
        policy_kwargs={"net_arch": [256, 256]}, device="cpu", verbose=0,
    )
    t0 = time.time()
    evaluator = Evaluate(args.world, args.eval_every, out / "evals.csv", t0)
    model.learn(total_timesteps=args.env_steps, callback=evaluator)
    if not evaluator.rows or evaluator.rows[-1][0] != model.num_timesteps:
        evaluator.evaluate_now()
    wall_s = time.time() - t0

    with open(out / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["episode", "env_steps", "driver", "outcome", "goals", "return"])
        w.writeheader()
        w.writerows(model.episode_log)
    final = evaluator.rows[-1]
    result = {
        "world": args.world, "eps0": args.eps0, "seed": args.seed, "env_steps": model.num_timesteps,
        "success": final[2], "collision": final[3], "timeout": final[4],
        "wall_s": round(wall_s, 1), "env_steps_per_s": round(model.num_timesteps / wall_s, 1),
        "mpc_episodes": sum(e["driver"] == "mpc" for e in model.episode_log),
        "episodes": len(model.episode_log),
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "commit": commit, "machine": cpu_model(),
        "cores": os.cpu_count(), "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__, "threads": args.threads,
    }
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
