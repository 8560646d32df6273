"""SyncGymEnv gives what GymWrapper + DoubleToFloat + StepCounter + RewardSum give, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    GymWrapper,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import check_env_specs

from recipes.builders.factories import make_env
from recipes.builders.vector_env import SyncGymEnv

SPECS = ("full_observation_spec", "full_action_spec", "full_reward_spec", "full_done_spec")


def venv(name: str, n: int, horizon: int, mode=AutoresetMode.DISABLED) -> SyncVectorEnv:
    return SyncVectorEnv(
        [
            lambda: gym.make(name, max_episode_steps=horizon, disable_env_checker=True)
            for _ in range(n)
        ],
        autoreset_mode=mode,
    )


def reference(name: str, n: int, horizon: int) -> TransformedEnv:
    """The stack SyncGymEnv replaces (on the CPU, as gymnasium's arrays are)."""
    return TransformedEnv(
        GymWrapper(venv(name, n, horizon), device="cpu"),
        Compose(DoubleToFloat(), StepCounter(), RewardSum()),
    )


def rollout(env, actions):
    td = env.reset()
    steps = []
    for action in actions:
        td["action"] = action
        out, td = env.step_and_maybe_reset(td)
        steps.append(out)
    return torch.stack(steps)


@pytest.mark.parametrize(
    "name, horizon",
    [(f"{task}-v5", 20) for task in ("Walker2d", "Hopper", "HalfCheetah", "Ant", "Humanoid")]
    + [("Pendulum-v1", 40)],
)
def test_same_specs_and_same_rollout_with_partial_resets_as_the_torchrl_stack(name, horizon):
    n = 5
    expected_env = reference(name, n, horizon)
    expected_env.set_seed(3)
    env = make_env(name, n, horizon, seed=3)  # the recipe's: SyncGymEnv over DropInfo sub-envs
    assert isinstance(env, SyncGymEnv)
    for attr in ("device", *SPECS, "full_state_spec"):
        assert getattr(env, attr) == getattr(expected_env, attr), attr
    g = torch.Generator().manual_seed(0)
    # large actions, beyond the bounds: gymnasium must get them unclipped, as from GymWrapper
    actions = [1.5 * torch.randn(env.action_spec.shape, generator=g) for _ in range(150)]
    expected, got = rollout(expected_env, actions), rollout(env, actions)
    assert int(got["next", "done"].sum()) > 2 * n  # several partial resets, at different steps
    assert got["next", "truncated"].any()  # the horizon reached (Walker2d also falls)
    assert set(got.keys(True, True)) == set(expected.keys(True, True))
    assert got.device == expected.device == torch.device("cpu")
    for key in expected.keys(True, True):
        assert got[key].dtype == expected[key].dtype, key
        assert torch.equal(got[key], expected[key]), key
    # episode_reward: the running float32 sum of the episode's rewards, restarted at a reset
    reward, total, done = (got["next", k][:, 0, 0] for k in ("reward", "episode_reward", "done"))
    running = torch.zeros(())
    for t in range(len(reward)):
        running = running + reward[t]
        assert torch.equal(total[t], running), t
        if done[t]:
            running = torch.zeros(())
    for e in (expected_env, env):
        e.close()


def test_passes_torchrl_env_checks_and_rolls_out():
    env = SyncGymEnv(venv("Pendulum-v1", 3, 10))
    env.set_seed(0)
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    assert td.batch_size == torch.Size([3, 12])
    assert td["next", "step_count"][:, 9].flatten().tolist() == [10, 10, 10]
    assert td["next", "step_count"][:, 10].flatten().tolist() == [1, 1, 1]  # reset at 10
    env.close()


def test_rejects_gymnasium_autoreset_and_non_box_spaces():
    with pytest.raises(ValueError, match="autoreset_mode=AutoresetMode.DISABLED"):
        SyncGymEnv(venv("Pendulum-v1", 2, 10, mode=AutoresetMode.NEXT_STEP))
    with pytest.raises(ValueError, match="Box action space, got Discrete"):
        SyncGymEnv(venv("CartPole-v1", 2, 10))
