"""Test return of a uniformly random policy, evaluated exactly as the recipe evaluates.

python recipes/random_baseline.py --env Walker2d-v5 --episodes 100 --max-steps 2048
"""

from __future__ import annotations

import argparse

import torch
from torchrl.envs.utils import RandomPolicy

from recipes.factories import evaluate, make_env


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--max-steps", type=int, default=2048)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    env = make_env(args.env, args.episodes, args.max_steps, seed=args.seed + 1_000_003)
    returns = evaluate(env, RandomPolicy(env.action_spec), args.max_steps)
    env.close()
    print(
        f"{args.env} random policy, {args.episodes} episodes, horizon {args.max_steps}: "
        f"{returns.mean():.1f} ± {returns.std():.1f} (min {returns.min():.1f}, max {returns.max():.1f})"
    )


if __name__ == "__main__":
    main()
