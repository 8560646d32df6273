"""The non-recipe contenders of benchmarks/throughput.py, each run as its own process.

    python benchmarks/contenders.py sb3 --frames 100000 --n-envs 8 --setting standard
    python benchmarks/contenders.py raw --frames 100000 --n-envs 16
    python benchmarks/contenders.py gate --frames 100000 --n-envs 16

Each prints one JSON line: {"frames": ..., "seconds": ...}, timing only the
training (or stepping) loop, not imports or set-up; ``gate`` prints the policy
forward time per vector step, bare actor vs gate.
"""

from __future__ import annotations

import json
import time

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from recipes.checks import cli

ENV_ID = "Walker2d-v5"


def raw_stepping(frames: int, n_envs: int, horizon: int, seed: int = 0) -> dict:
    """gymnasium SyncVectorEnv with random actions, no learning: the ceiling."""
    venv = SyncVectorEnv(
        [lambda: gym.make(ENV_ID, max_episode_steps=horizon) for _ in range(n_envs)],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    venv.reset(seed=seed)
    venv.action_space.seed(seed)
    steps = frames // n_envs
    start = time.perf_counter()
    for _ in range(steps):
        venv.step(venv.action_space.sample())
    seconds = time.perf_counter() - start
    venv.close()
    return {"frames": steps * n_envs, "seconds": seconds}


SB3_SETTINGS = {
    # the recipe's experiment=paper update: 80 epochs over the full 2,048-frame batch
    "paper": {"batch_size": 2048, "n_epochs": 80},
    # experiment=standard: SB3's own PPO defaults (10 epochs of 64-sample minibatches, 3e-4
    # annealed linearly as the recipe's anneal_lr)
    "standard": {"batch_size": 64, "n_epochs": 10, "learning_rate": lambda left: 3e-4 * left},
}


def sb3_ppo(frames: int, n_envs: int, horizon: int, seed: int = 0, setting: str = "paper") -> dict:
    """Stable-Baselines3 PPO on the recipe's update settings: 2,048 frames per update over
    ``n_envs`` envs, clip 0.2, SB3's default 64x64 tanh MLP, and the epochs and minibatches of
    ``setting`` (:data:`SB3_SETTINGS`). Returns the frames, the training loop's seconds and
    the time at the start of each rollout (seconds since the loop began), from which the
    caller takes the steady state after warm-up."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    class RolloutClock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.starts: list[float] = []

        def _on_rollout_start(self) -> None:
            self.starts.append(time.perf_counter())

        def _on_step(self) -> bool:
            return True

    env = make_vec_env(ENV_ID, n_envs=n_envs, seed=seed, env_kwargs={"max_episode_steps": horizon})
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=2048 // n_envs,
        clip_range=0.2,
        seed=seed,
        device="cpu",
        verbose=0,
        **SB3_SETTINGS[setting],
    )
    clock = RolloutClock()
    start = time.perf_counter()
    model.learn(total_timesteps=frames, callback=clock)
    seconds = time.perf_counter() - start
    return {
        "frames": int(model.num_timesteps),
        "seconds": seconds,
        "iteration_starts": [t - start for t in clock.starts] + [seconds],
        "threads": torch.get_num_threads(),
    }


def gate_forward(frames: int, n_envs: int, horizon: int, seed: int = 0) -> dict:
    """Controlled gate cost: the policy forward on one vector step of ``n_envs`` observations,
    bare actor vs UncertaintyGate (threshold at the median ratio, so half the states exploit),
    same weights, same inputs. ``frames`` forward calls of each, interleaved."""
    from pathlib import Path

    import torch
    from omegaconf import OmegaConf
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from recipes.builders.factories import make_actor, make_env, make_obs_norm
    from torchrl_ue import UncertaintyGate

    torch.set_num_threads(1)
    root = Path(__file__).resolve().parents[1] / "configs"
    policy_cfg = OmegaConf.merge(
        OmegaConf.load(root / "config.yaml").policy, {"annealing_frames": 1_000_000}
    )
    env = make_env(ENV_ID, 1, horizon)
    actor = make_actor(policy_cfg, env, make_obs_norm(env))
    gate = UncertaintyGate(actor)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))  # the snapshot now differs: real ratios
    obs = torch.randn(n_envs, env.observation_spec["observation"].shape[-1])
    td = TensorDict({"observation": obs}, batch_size=[n_envs])
    timings = {"bare": 0.0, "gate": 0.0}
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        gate.tau.fill_(gate(td.clone())["ue_ratio"].median())
        calls = max(frames // n_envs, 200)
        for _ in range(20):
            actor(td.clone()), gate(td.clone())
        for _ in range(calls):
            for name, module in (("bare", actor), ("gate", gate)):
                batch = td.clone()
                start = time.perf_counter()
                module(batch)
                timings[name] += time.perf_counter() - start
    return {"bare_us": 1e6 * timings["bare"] / calls, "gate_us": 1e6 * timings["gate"] / calls}


def main() -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("which", choices=["sb3", "raw", "gate"])
    parser.add_argument("--frames", type=cli.count, default=100_000)
    parser.add_argument("--n-envs", type=cli.count, default=8)
    parser.add_argument("--horizon", type=cli.count, default=512)
    parser.add_argument("--seed", type=cli.seed, default=0)
    parser.add_argument("--setting", choices=sorted(SB3_SETTINGS), default="paper", help="sb3 only")
    args = parser.parse_args()
    np.random.seed(args.seed)
    if args.which == "sb3":
        result = sb3_ppo(args.frames, args.n_envs, args.horizon, args.seed, args.setting)
    else:
        run = {"raw": raw_stepping, "gate": gate_forward}[args.which]
        result = run(args.frames, args.n_envs, args.horizon, args.seed)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
