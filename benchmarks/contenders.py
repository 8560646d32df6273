"""The non-recipe contenders of benchmarks/throughput.py, each run as its own process.

    python benchmarks/contenders.py sb3 --frames 100000 --n-envs 8
    python benchmarks/contenders.py raw --frames 100000 --n-envs 16

Each prints one JSON line: {"frames": ..., "seconds": ...}, timing only the
training (or stepping) loop, not imports or set-up.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

ENV_ID = "Walker2d-v5"


def raw_stepping(frames: int, n_envs: int, horizon: int) -> dict:
    """gymnasium SyncVectorEnv with random actions, no learning: the ceiling."""
    venv = SyncVectorEnv(
        [lambda: gym.make(ENV_ID, max_episode_steps=horizon) for _ in range(n_envs)],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    venv.reset(seed=0)
    venv.action_space.seed(0)
    steps = frames // n_envs
    start = time.perf_counter()
    for _ in range(steps):
        venv.step(venv.action_space.sample())
    seconds = time.perf_counter() - start
    venv.close()
    return {"frames": steps * n_envs, "seconds": seconds}


def sb3_ppo(frames: int, n_envs: int, horizon: int) -> dict:
    """Stable-Baselines3 PPO on the paper's update settings: 2,048 frames per update,
    80 epochs over the full batch, clip 0.2 (SB3's default 64x64 tanh MLP)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(ENV_ID, n_envs=n_envs, seed=0, env_kwargs={"max_episode_steps": horizon})
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=2048 // n_envs,
        batch_size=2048,
        n_epochs=80,
        clip_range=0.2,
        seed=0,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=frames)
    seconds = time.perf_counter() - start
    return {
        "frames": int(model.num_timesteps),
        "seconds": seconds,
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("which", choices=["sb3", "raw"])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--horizon", type=int, default=512)
    args = parser.parse_args()
    np.random.seed(0)
    run = sb3_ppo if args.which == "sb3" else raw_stepping
    print(json.dumps(run(args.frames, args.n_envs, args.horizon)))


if __name__ == "__main__":
    main()
