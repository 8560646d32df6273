"""SyncGymEnv gives what GymWrapper + DoubleToFloat + StepCounter + RewardSum give, bit for bit."""

from __future__ import annotations

import sys

import gymnasium as gym
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tensordict import TensorDict
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    GymWrapper,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import check_env_specs

from tests.recipe_helpers import ROOT

sys.path.insert(0, str(ROOT / "recipes"))
from factories import make_env  # noqa: E402
from vector_env import SyncGymEnv  # noqa: E402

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
    """The stack SyncGymEnv replaces."""
    return TransformedEnv(
        GymWrapper(venv(name, n, horizon)), Compose(DoubleToFloat(), StepCounter(), RewardSum())
    )


def rollout(env, actions):
    td = env.reset()
    steps = []
    for action in actions:
        td["action"] = action
        out, td = env.step_and_maybe_reset(td)
        steps.append(out)
    return torch.stack(steps)


@pytest.mark.parametrize("name, horizon", [("Walker2d-v5", 20), ("Pendulum-v1", 40)])
def test_same_specs_and_same_rollout_with_partial_resets_as_the_torchrl_stack(name, horizon):
    n = 5
    expected_env = reference(name, n, horizon)
    expected_env.set_seed(3)
    env = make_env(name, n, horizon, seed=3)  # the recipe's: SyncGymEnv over DropInfo sub-envs
    assert isinstance(env, SyncGymEnv)
    assert (env.batched_step is not None) == (name == "Walker2d-v5")  # walker2d_step's path
    for attr in (*SPECS, "full_state_spec"):
        assert getattr(env, attr) == getattr(expected_env, attr), attr
    g = torch.Generator().manual_seed(0)
    # large actions, beyond the bounds: gymnasium must get them unclipped, as from GymWrapper
    actions = [1.5 * torch.randn(env.action_spec.shape, generator=g) for _ in range(150)]
    expected, got = rollout(expected_env, actions), rollout(env, actions)
    assert int(got["next", "done"].sum()) > 2 * n  # several partial resets, at different steps
    assert got["next", "truncated"].any()  # the horizon reached (Walker2d also falls)
    assert set(got.keys(True, True)) == set(expected.keys(True, True))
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


def same_tensordicts(got, expected) -> None:
    assert list(got.keys(True, True)) == list(expected.keys(True, True))  # order included
    for key in expected.keys(True, True):
        assert got[key].dtype == expected[key].dtype, key
        assert torch.equal(got[key], expected[key]), key


@pytest.mark.parametrize("name, horizon", [("Walker2d-v5", 25), ("Pendulum-v1", 7)])
def test_step_and_maybe_reset_gives_what_envbase_gives(name, horizon):
    """The one-pass step_and_maybe_reset against EnvBase's generic one, step by step: the step's
    tensordict and the next root, with a policy's outputs (float, bool, a nested tensordict)
    carried and zeroed where sub-envs reset; partial resets (Walker2d falls) and resets of
    all sub-envs at once (Pendulum's horizon)."""
    n = 4
    envs = [make_env(name, n, horizon, seed=11) for _ in range(2)]
    tds = [e.reset() for e in envs]
    g = torch.Generator().manual_seed(1)
    seen = {"partial": 0, "all": 0}
    for _ in range(120):
        action = 2.0 * torch.randn(envs[0].action_spec.shape, generator=g)
        outputs = {
            "action": action,
            "loc": torch.randn(n, action.shape[-1], generator=g),
            "action_log_prob": torch.randn(n, generator=g),
            "ue_explore": torch.rand(n, generator=g) > 0.5,
            "collector": TensorDict({"traj_ids": torch.arange(n) + 7}, [n]),
        }
        for td in tds:
            td.update({k: v.clone() for k, v in outputs.items()})
        got, got_next = envs[0].step_and_maybe_reset(tds[0])
        expected, expected_next = EnvBase.step_and_maybe_reset(envs[1], tds[1])
        assert got is tds[0]
        same_tensordicts(got, expected)
        same_tensordicts(got_next, expected_next)
        done = got["next", "done"]
        if done.all():
            seen["all"] += 1
        elif done.any():
            seen["partial"] += 1
            # the step's own entries untouched by the reset of the next root
            assert torch.equal(got["loc"], outputs["loc"])
            assert not got_next["loc"][done.squeeze(-1)].any()
        tds = [got_next, expected_next]
    assert seen["partial"] > 3 if name == "Walker2d-v5" else seen["all"] > 3
    for e in envs:
        e.close()


def test_step_and_maybe_reset_leaves_what_it_does_not_cover_to_envbase(monkeypatch):
    env = make_env("Pendulum-v1", 2, 5, seed=0)
    calls = []
    generic = EnvBase._step_and_maybe_reset
    monkeypatch.setattr(
        EnvBase, "_step_and_maybe_reset", lambda self, td: calls.append(1) or generic(self, td)
    )
    td = env.reset()
    td["action"] = torch.zeros(2, 1)
    _, td = env.step_and_maybe_reset(td)
    assert not calls  # the one-pass path
    td["action"] = torch.zeros(2, 1)
    env.run_type_checks = True  # EnvBase checks each step's entries against the specs
    out, _ = env.step_and_maybe_reset(td)
    assert calls == [1]
    assert out["next", "step_count"].flatten().tolist() == [2, 2]
    env.close()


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
