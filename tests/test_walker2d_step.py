"""Walker2dBatchStep gives gymnasium's Walker2d-v5 step, bit for bit, or declines."""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from tests.recipe_helpers import ROOT

sys.path.insert(0, str(ROOT / "recipes"))
from factories import make_env  # noqa: E402
from vector_env import DropInfo  # noqa: E402
from walker2d_step import Walker2dBatchStep  # noqa: E402

OTHER = {  # every argument the step reads, away from its default
    "forward_reward_weight": 0.7,
    "ctrl_cost_weight": 0.05,
    "healthy_reward": 2.5,
    "terminate_when_unhealthy": False,
    "healthy_z_range": (0.9, 1.7),
    "healthy_angle_range": (-0.8, 0.6),
    "exclude_current_positions_from_observation": False,
    "frame_skip": 2,
}


def walkers(kwargs_per_env, horizon, wrap=DropInfo):
    return SyncVectorEnv(
        [
            lambda kw=kw: wrap(gym.make("Walker2d-v5", max_episode_steps=horizon, **kw))
            for kw in kwargs_per_env
        ],
        autoreset_mode=AutoresetMode.DISABLED,
    )


@pytest.mark.parametrize(
    "kwargs_per_env",
    [
        [{}] * 3,  # the recipe's
        [OTHER] * 3,
        # per-env weights and limits: the control cost per element, the ranges per row
        [{}, {"ctrl_cost_weight": 0.2, "healthy_z_range": (1.0, 1.5)}, {"healthy_reward": 0.0}],
    ],
    ids=["defaults", "other-arguments", "mixed"],
)
def test_same_values_and_physics_as_gymnasiums_step(kwargs_per_env):
    horizon = 12
    expected, fast = walkers(kwargs_per_env, horizon), walkers(kwargs_per_env, horizon)
    batch = Walker2dBatchStep.for_venv(fast, transparent=(DropInfo,))
    assert batch is not None
    for v in (expected, fast):
        v.reset(seed=5)
    batch.reset()
    rng = np.random.default_rng(0)
    seen = {"terminated": 0, "truncated": 0}
    for _ in range(300):
        action = (1.5 * rng.standard_normal((3, 6))).astype(np.float32)  # beyond the bounds
        want = expected.step(action)[:4]
        got = batch(action)
        for name, w, g in zip(("obs", "reward", "terminated", "truncated"), want, got):
            assert g.dtype == w.dtype, name
            np.testing.assert_array_equal(g, w, err_msg=name, strict=True)
        for a, b in zip(expected.envs, fast.envs):  # the state MuJoCo carries to the next step
            for field in ("qpos", "qvel", "qacc_warmstart", "act", "time"):
                ref = getattr(a.unwrapped.data, field)
                np.testing.assert_array_equal(getattr(b.unwrapped.data, field), ref, field)
        terminated, truncated = want[2], want[3]
        seen["terminated"] += int(terminated.sum())
        seen["truncated"] += int(truncated.sum())
        done = terminated | truncated
        if done.any():
            for v in (expected, fast):
                v.reset(options={"reset_mask": done.copy()})
            batch.reset(done)
    assert seen["truncated"] > 3  # the time limit, read from each sub-env's TimeLimit
    if kwargs_per_env[0] is not OTHER:
        assert seen["terminated"] > 3  # the health check (off with terminate_when_unhealthy)
    else:
        assert seen["terminated"] == 0


def test_the_recipe_env_takes_it_for_walker2d_only():
    walker = make_env("Walker2d-v5", 2, 10, seed=0)
    assert isinstance(walker.batched_step, Walker2dBatchStep)
    assert make_env("Walker2d-v5", 2, 10, batched_step=False).batched_step is None
    assert make_env("Hopper-v5", 2, 10).batched_step is None
    assert make_env("Pendulum-v1", 2, 10).batched_step is None


class _Subclass(Walker2dEnv):
    pass


@pytest.mark.parametrize(
    "make",
    [
        lambda: gym.wrappers.ClipAction(gym.make("Walker2d-v5")),  # a wrapper that acts
        lambda: gym.make("Walker2d-v5", render_mode="rgb_array"),
        lambda: gym.make("Walker2d-v4"),
        lambda: gym.wrappers.TimeLimit(_Subclass(), 10),
    ],
    ids=["clip-action-wrapper", "rendering", "v4", "subclass"],
)
def test_declines_what_it_would_step_otherwise(make):
    assert Walker2dBatchStep.for_venv(SyncVectorEnv([make, make])) is None
    # one such sub-env among Walker2d-v5s is enough
    mixed = SyncVectorEnv(
        [lambda: gym.make("Walker2d-v5"), lambda: gym.make("Walker2d-v5", render_mode="rgb_array")]
    )
    assert Walker2dBatchStep.for_venv(mixed) is None


def test_only_the_wrappers_it_is_told_are_transparent():
    venv = walkers([{}] * 2, 5)  # under DropInfo
    assert Walker2dBatchStep.for_venv(venv) is None
    assert Walker2dBatchStep.for_venv(venv, transparent=(DropInfo,)) is not None


def test_refuses_a_finished_episode_and_a_wrong_action_shape():
    venv = walkers([{}] * 2, 2)
    batch = Walker2dBatchStep.for_venv(venv, transparent=(DropInfo,))
    with pytest.raises(RuntimeError, match=r"sub-envs \[0, 1\] must be reset"):
        batch(np.zeros((2, 6), np.float32))  # never reset
    venv.reset(seed=0)
    batch.reset()
    with pytest.raises(ValueError, match="Action shape mismatch"):
        batch(np.zeros((2, 5), np.float32))
    batch(np.zeros((2, 6), np.float32))
    *_, truncated = batch(np.zeros((2, 6), np.float32))
    assert truncated.all()
    with pytest.raises(RuntimeError, match="must be reset before stepping"):
        batch(np.zeros((2, 6), np.float32))
    venv.reset(options={"reset_mask": np.array([True, False])})
    batch.reset(np.array([True, False]))
    with pytest.raises(RuntimeError, match=r"sub-envs \[1\]"):
        batch(np.zeros((2, 6), np.float32))
