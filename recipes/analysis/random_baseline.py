"""Test return of a uniformly random policy, evaluated exactly as the recipe evaluates.

    python recipes/analysis/random_baseline.py --env Walker2d-v5 --episodes 100 --max-steps 2048
    python recipes/analysis/random_baseline.py --env Hopper-v5 Walker2d-v5 HalfCheetah-v5 Ant-v5 \\
        Humanoid-v5 --max-steps 1000 --out results/mujoco-v5/random.csv

With ``--out``, one row per env (env, episodes, horizon, seed, return mean/std/min/max) is
written to the CSV, replacing that env's earlier row: the study report's normalisation.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium
import pandas as pd
import torch
from torchrl.envs.utils import RandomPolicy

from recipes.builders.factories import make_env
from recipes.checks import cli
from recipes.evaluation.rollout import first_episodes


def random_returns(env_name: str, episodes: int, max_steps: int, seed: int) -> torch.Tensor:
    """One return per episode of a uniformly random policy, ``episodes`` envs side by side."""
    torch.manual_seed(seed)
    env = make_env(env_name, episodes, max_steps, seed=seed + 1_000_003)
    try:
        return first_episodes(env, RandomPolicy(env.action_spec), max_steps)[0]
    finally:
        env.close()


def main(argv: list[str] | None = None) -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["Walker2d-v5"])
    parser.add_argument("--episodes", type=cli.count, default=100)
    parser.add_argument("--max-steps", type=cli.count, default=2048)
    parser.add_argument("--seed", type=cli.seed, default=0)
    parser.add_argument("--out", type=Path, default=None, help="CSV to write the rows to")
    args = parser.parse_args(argv)
    for name in args.env:
        try:
            gymnasium.spec(name)
        except gymnasium.error.Error as error:
            parser.error(f"--env {name}: {error}")
    rows = []
    for name in args.env:
        returns = random_returns(name, args.episodes, args.max_steps, args.seed)
        print(
            f"{name} random policy, {args.episodes} episodes, horizon {args.max_steps}: "
            f"{returns.mean():.1f} ± {returns.std():.1f} "
            f"(min {returns.min():.1f}, max {returns.max():.1f})"
        )
        rows.append(
            {"env": name, "episodes": args.episodes, "horizon": args.max_steps, "seed": args.seed,
             "return_mean": round(returns.mean().item(), 3),
             "return_std": round(returns.std().item(), 3),
             "return_min": round(returns.min().item(), 3),
             "return_max": round(returns.max().item(), 3)}
        )  # fmt: skip
    if args.out is not None:
        table = pd.DataFrame(rows)
        if args.out.exists():
            old = pd.read_csv(args.out)
            table = pd.concat([old[~old.env.isin(table.env)], table], ignore_index=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(args.out, index=False)
        print(args.out)


if __name__ == "__main__":
    main()
