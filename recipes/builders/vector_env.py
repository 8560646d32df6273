"""A gymnasium vector env as one TorchRL env, with float32 data, a step count and episode returns.

:class:`SyncGymEnv` is an ``EnvBase`` that implements only ``_step``, ``_reset``,
``_set_seed`` and the specs; stepping, ``step_mdp`` and partial resets are ``EnvBase``'s own.
It gives what ``TransformedEnv(GymWrapper(SyncVectorEnv(..., autoreset_mode=DISABLED)),
Compose(DoubleToFloat(), StepCounter(), RewardSum()))`` gives (the same keys, specs, values and
seeding; ``tests/test_vector_env.py`` compares a long rollout with partial resets bit for bit)
with one TensorDict per step instead of one per transform (`docs/performance.md` has the
measured difference).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

_MAX_STEPS = torch.iinfo(torch.int64).max


def _box_spec(space: spaces.Box, n: int):
    """The float32 spec of ``n`` stacked ``space``s, as GymWrapper + DoubleToFloat make it:
    unbounded where the box is, bounded by its limits otherwise."""
    low = torch.as_tensor(space.low, dtype=torch.float32)
    high = torch.as_tensor(space.high, dtype=torch.float32)
    shape = (n, *space.shape)
    if low.isinf().all() and high.isinf().all():
        return Unbounded(shape, dtype=torch.float32)
    return Bounded(low.expand(shape).clone(), high.expand(shape).clone(), shape)


def non_box_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> dict[str, str]:
    """``{"observation" | "action": type name}`` for those of the two spaces that are not a
    ``Box`` (empty when both are): what :class:`SyncGymEnv` cannot take."""
    given = {"observation": observation_space, "action": action_space}
    return {what: type(s).__name__ for what, s in given.items() if not isinstance(s, spaces.Box)}


class DropInfo(gym.Wrapper):
    """A sub-env whose ``info`` is always ``{}``: ``SyncVectorEnv`` merges the sub-envs' info
    dicts at every step (Walker2d's reward terms and positions), which :class:`SyncGymEnv`
    never reads."""

    def step(self, action):
        obs, reward, terminated, truncated, _ = self.env.step(action)
        return obs, reward, terminated, truncated, {}

    def reset(self, **kwargs):
        return self.env.reset(**kwargs)[0], {}


class SyncGymEnv(EnvBase):
    """``SyncVectorEnv`` sub-envs stepped side by side as one TorchRL env of batch size
    ``[num_envs]``.

    What it gives is what ``GymWrapper`` plus ``DoubleToFloat``, ``StepCounter`` and
    ``RewardSum`` give: ``observation`` and ``reward`` as float32, ``done`` / ``terminated`` /
    ``truncated`` of shape ``[num_envs, 1]``, a ``step_count`` (int64) and an ``episode_reward``
    (float32 running sum, zeroed at a reset) carried in the state; actions are passed to
    gymnasium as they come (no clipping: MuJoCo clamps the controls, the control cost sees the
    action). Sub-envs are reset by TorchRL (``reset_mask``), never by gymnasium.

    Args:
        venv: a ``SyncVectorEnv`` with ``autoreset_mode=AutoresetMode.DISABLED`` and ``Box``
            observation and action spaces (``copy=False`` spares it a copy of the observations:
            they are always copied here).

    Examples:
        >>> import gymnasium as gym
        >>> from gymnasium.vector import AutoresetMode, SyncVectorEnv
        >>> venv = SyncVectorEnv([lambda: gym.make("Pendulum-v1")] * 2,
        ...                      autoreset_mode=AutoresetMode.DISABLED)
        >>> env = SyncGymEnv(venv)
        >>> _ = env.set_seed(0)  # returns the seed for the next env, as EnvBase.set_seed
        >>> td = env.rollout(3)
        >>> td["next", "episode_reward"].shape, td["next", "step_count"][:, -1].tolist()
        (torch.Size([2, 3, 1]), [[3], [3]])
    """

    def __init__(self, venv: SyncVectorEnv) -> None:
        if getattr(venv, "autoreset_mode", None) != AutoresetMode.DISABLED:
            raise ValueError(
                "SyncGymEnv needs SyncVectorEnv(..., autoreset_mode=AutoresetMode.DISABLED): "
                "gymnasium's own autoreset would hide the last observation of each episode."
            )
        obs_space, act_space = venv.single_observation_space, venv.single_action_space
        unsupported = non_box_spaces(obs_space, act_space)
        if unsupported:
            name, kind = next(iter(unsupported.items()))
            raise ValueError(f"SyncGymEnv needs a Box {name} space, got {kind}.")
        n = venv.num_envs
        # gymnasium's arrays live on the CPU: saying so spares the collector a device cast of
        # each step's data (its env, policy and storing devices are then one)
        super().__init__(batch_size=torch.Size([n]), device="cpu")
        self.venv = venv
        column = (n, 1)
        self.observation_spec = Composite(
            observation=_box_spec(obs_space, n),
            step_count=Bounded(0, _MAX_STEPS, column, dtype=torch.int64),
            episode_reward=Unbounded(column, dtype=torch.float32),
            shape=(n,),
        )
        self.action_spec = _box_spec(act_space, n)
        self.reward_spec = Unbounded(column, dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, column, dtype=torch.bool),
            terminated=Categorical(2, column, dtype=torch.bool),
            truncated=Categorical(2, column, dtype=torch.bool),
            shape=(n,),
        )
        self.state_spec = Composite(
            step_count=self.observation_spec["step_count"].clone(),
            episode_reward=self.observation_spec["episode_reward"].clone(),
            shape=(n,),
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy()
        obs, reward, terminated, truncated, _ = self.venv.step(action)
        # the casts and the done column in numpy (the same values as torch's casts, at a
        # fraction of the per-op cost on arrays of 16), one torch.from_numpy each
        column = (self.batch_size[0], 1)
        reward = torch.from_numpy(np.asarray(reward, dtype=np.float32).reshape(column))
        return TensorDict(
            {
                "observation": torch.from_numpy(obs.astype(np.float32)),  # a copy, always
                "reward": reward,
                "done": torch.from_numpy((terminated | truncated).reshape(column)),
                "terminated": torch.from_numpy(terminated.reshape(column)),
                "truncated": torch.from_numpy(truncated.reshape(column)),
                "step_count": tensordict.get("step_count") + 1,
                "episode_reward": tensordict.get("episode_reward") + reward,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is not None:  # a partial reset: the sub-envs marked, the others as they are
            kwargs.setdefault("options", {})["reset_mask"] = reset.reshape(-1).numpy()
        obs, _ = self.venv.reset(**kwargs)
        n = self.batch_size[0]
        zeros = torch.zeros((n, 1), dtype=torch.bool)
        return TensorDict(
            {
                "observation": torch.from_numpy(obs.astype(np.float32)),  # a copy, always
                "step_count": torch.zeros((n, 1), dtype=torch.int64),
                "episode_reward": torch.zeros((n, 1), dtype=torch.float32),
                "done": zeros,
                "terminated": zeros.clone(),
                "truncated": zeros.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def render(self) -> np.ndarray:
        """The sub-envs' frames stacked, ``[num_envs, H, W, 3]`` uint8 (gymnasium's
        ``render()`` of each, so the venv must be made with ``render_mode="rgb_array"``)."""
        if self.venv.render_mode != "rgb_array":
            raise ValueError(
                f"SyncGymEnv.render needs sub-envs made with render_mode='rgb_array', got "
                f"{self.venv.render_mode!r}."
            )
        return np.stack(self.venv.render())

    def _set_seed(self, seed: int | None) -> None:
        # as GymWrapper: a full reset seeding sub-env i with seed + i
        self.reset(seed=seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.venv.close()
        super().close(raise_if_closed=raise_if_closed)
