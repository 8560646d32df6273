"""The test episodes of every app: the first episode of each sub-env of a batched TorchRL env
under the deterministic policy, for any env family (MuJoCo's ``SyncGymEnv``, VMAS)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type

EPISODE_REWARD = ("next", "episode_reward")  # RewardSum's running return, after the step


@torch.no_grad()
def first_episodes(
    env,
    policy,
    max_steps: int,
    *,
    reward_key: NestedKey = EPISODE_REWARD,
    on_step: Callable[[torch.Tensor], None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return and length of the first episode of every sub-env under the deterministic policy.

    All ``env.batch_size[0]`` episodes run side by side (one vector step for all); the loop
    stops as soon as each sub-env has finished one episode, or after ``max_steps`` steps (an
    episode still running then counts as far as it got).

    Args:
        env: a batched TorchRL env whose ``("next", "done")`` has one flag per sub-env.
        policy: the actor; it runs under ``ExplorationType.DETERMINISTIC``.
        max_steps: the most steps taken.

    Keyword Args:
        reward_key: the running episode return (``RewardSum``'s out key, under ``"next"``);
            where it holds one per agent, an episode's return is their mean.
        on_step: called after the reset and after every step with the boolean mask of the
            sub-envs still in their first episode, whose state the env now holds (to render).

    Returns:
        ``(returns, lengths)``: a float and an int64 tensor with one entry per sub-env.
    """
    num = env.batch_size[0]
    returns = torch.zeros(num)
    lengths = torch.zeros(num, dtype=torch.int64)
    finished = torch.zeros(num, dtype=torch.bool)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        if on_step is not None:
            on_step(~finished)
        for step in range(1, int(max_steps) + 1):
            td = policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            done = td["next", "done"].reshape(num)
            running = td[reward_key].reshape(num, -1).mean(-1)
            newly = done & ~finished
            returns[newly] = running[newly]
            lengths[newly] = step
            finished |= done
            if finished.all():
                break
            if on_step is not None:
                on_step(~finished)
            td = td_next
    returns[~finished] = running[~finished]
    lengths[~finished] = step
    return returns, lengths
