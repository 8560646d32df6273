"""Gymnasium's Walker2d-v5 step for all the sub-envs of a vector env at once.

Per env step, gymnasium's ``Walker2dEnv.step`` spends ~20 µs of Python around ~80 µs of
MuJoCo physics (the reward terms, the health check and the observation, each on a handful of
numbers, the ``dt`` property, the action-shape check, the info dict), and the vector env and
its three wrappers (``TimeLimit``, ``OrderEnforcing``, :class:`vector_env.DropInfo`) ~5 µs
more: in the recipe's rollouts that is ~18 % of a collector worker's time against ~46 % for
MuJoCo itself (`docs/performance.md`). :class:`Walker2dBatchStep` sets each sub-env's controls
and calls ``mujoco.mj_step`` on its own model and data, as gymnasium does, then computes the
same reward, termination, truncation and observation for all of them with one numpy op per
term. The values are gymnasium's, bit for bit (`tests/test_walker2d_step.py` steps both side
by side through thousands of steps, terminations, truncations and partial resets, with the
default and other constructor arguments); resets stay gymnasium's own.

It leaves out one thing gymnasium does, ``mujoco.mj_rnePostConstraint`` after each step: it
fills ``data.cacc`` / ``cfrc_int`` / ``cfrc_ext`` (contact forces for observations such as
Ant's), which Walker2d never reads and MuJoCo's next step recomputes from scratch.
"""

from __future__ import annotations

import mujoco
import numpy as np
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv
from gymnasium.vector import SyncVectorEnv
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

# wrappers whose step adds nothing to Walker2dEnv.step but the time limit (read here) and
# bookkeeping (OrderEnforcing's reset-before-step check; the passive checker's first-step
# checks)
_TRANSPARENT = (TimeLimit, OrderEnforcing, PassiveEnvChecker)


def _walker(env, transparent: tuple[type, ...]):
    """``(Walker2dEnv, max_episode_steps or None)`` if ``env`` is gymnasium's Walker2d-v5 under
    ``transparent`` wrappers only, else ``None``."""
    limit = None
    while not isinstance(env, Walker2dEnv):
        if isinstance(env, TimeLimit):
            limit = env._max_episode_steps if limit is None else min(limit, env._max_episode_steps)
        elif not isinstance(env, transparent):
            return None
        env = getattr(env, "env", None)
        if env is None:
            return None
    if type(env) is not Walker2dEnv or env.render_mode is not None:
        return None  # a subclass may step otherwise; rendering happens in step
    return env, limit


class Walker2dBatchStep:
    """``SyncVectorEnv.step``'s results for sub-envs that are all gymnasium's Walker2d-v5.

    Use :meth:`for_venv` (``None`` for any other vector env); call it with the ``(num_envs,
    act)`` actions, call :meth:`reset` with the sub-envs that were reset (after
    ``venv.reset``). Each sub-env keeps its own constructor arguments (reward weights, health
    ranges, ``frame_skip``, ...) and time limit.

    Args:
        walkers: the ``Walker2dEnv`` of each sub-env.
        limits: each sub-env's ``TimeLimit`` (``None``: no limit).
    """

    def __init__(self, walkers: list[Walker2dEnv], limits: list[int | None]) -> None:
        n = len(walkers)
        self._sims = [(w.model, w.data, w.frame_skip) for w in walkers]
        nq = {w.model.nq for w in walkers}
        if len(nq) != 1:
            raise ValueError("Walker2dBatchStep needs sub-envs of one model size.")
        self._qpos = np.empty((n, nq.pop()))
        self._qvel = np.empty((n, walkers[0].model.nv))
        self._x_before = np.empty(n)
        self._dt = np.array([w.dt for w in walkers], np.float64)
        self._forward_weight = np.array([w._forward_reward_weight for w in walkers], np.float64)
        self._healthy_reward = np.array([w._healthy_reward for w in walkers], np.float64)
        self._ctrl_weight = [w._ctrl_cost_weight for w in walkers]
        self._z_range = np.array([w._healthy_z_range for w in walkers], np.float64).T
        self._angle_range = np.array([w._healthy_angle_range for w in walkers], np.float64).T
        self._terminates = np.array([w._terminate_when_unhealthy for w in walkers], bool)
        excluded = {w._exclude_current_positions_from_observation for w in walkers}
        if len(excluded) != 1:
            raise ValueError("Walker2dBatchStep needs one observation layout for all sub-envs.")
        self._first = 1 if excluded.pop() else 0
        inf = np.iinfo(np.int64).max
        self._limit = np.array([inf if lim is None else lim for lim in limits], np.int64)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._needs_reset = np.ones(n, dtype=bool)

    @classmethod
    def for_venv(
        cls, venv: SyncVectorEnv, *, transparent: tuple[type, ...] = ()
    ) -> Walker2dBatchStep | None:
        """The batched step for ``venv``'s sub-envs if they are all gymnasium's Walker2d-v5
        under ``TimeLimit`` / ``OrderEnforcing`` / ``PassiveEnvChecker`` wrappers only, and
        those of ``transparent`` (wrappers whose ``step`` only passes the step on, such as
        :class:`vector_env.DropInfo`), and do not render; else ``None``."""
        transparent = (*_TRANSPARENT, *transparent)
        found = [_walker(env, transparent) for env in venv.envs]
        if not found or any(f is None for f in found):
            return None
        return cls([w for w, _ in found], [lim for _, lim in found])

    def reset(self, mask: np.ndarray | None = None) -> None:
        """The sub-envs in ``mask`` (all when ``None``) were just reset by gymnasium."""
        if mask is None:
            self._elapsed[:] = 0
            self._needs_reset[:] = False
        else:
            self._elapsed[mask] = 0
            self._needs_reset[mask] = False

    def __call__(self, actions: np.ndarray):
        """``(observation, reward, terminated, truncated)`` after one step of every sub-env,
        as ``SyncVectorEnv.step`` returns them (float64, float64, bool, bool)."""
        if self._needs_reset.any():
            raise RuntimeError(
                "Walker2dBatchStep: sub-envs "
                f"{np.flatnonzero(self._needs_reset).tolist()} must be reset before stepping."
            )
        actions = np.asarray(actions)
        if actions.shape != (len(self._sims), self._sims[0][0].nu):
            raise ValueError(
                f"Action shape mismatch: expected {(len(self._sims), self._sims[0][0].nu)}, "
                f"got {actions.shape}."
            )
        qpos, qvel, x_before = self._qpos, self._qvel, self._x_before
        step = mujoco.mj_step
        for i, (model, data, frame_skip) in enumerate(self._sims):
            x_before[i] = data.qpos[0]
            data.ctrl[:] = actions[i]
            step(model, data, nstep=frame_skip)
            qpos[i] = data.qpos
            qvel[i] = data.qvel
        x_velocity = (qpos[:, 0] - x_before) / self._dt
        z, angle = qpos[:, 1], qpos[:, 2]
        (z_low, z_high), (angle_low, angle_high) = self._z_range, self._angle_range
        healthy = (z_low < z) & (z < z_high) & (angle_low < angle) & (angle < angle_high)
        ctrl_cost = self._ctrl_cost(actions)
        reward = (self._forward_weight * x_velocity + healthy * self._healthy_reward) - ctrl_cost
        terminated = ~healthy & self._terminates
        self._elapsed += 1
        truncated = self._elapsed >= self._limit
        self._needs_reset |= terminated | truncated
        obs = np.concatenate((qpos[:, self._first :], np.clip(qvel, -10, 10)), axis=1)
        return obs, reward, terminated, truncated

    def _ctrl_cost(self, actions: np.ndarray) -> np.ndarray:
        """``ctrl_cost_weight * np.sum(np.square(action))`` per sub-env, in the dtype numpy gives
        that scalar product (float32 for float32 actions: a Python float times a float32)."""
        sums = np.square(actions).sum(axis=1)
        weights = self._ctrl_weight
        if len(set(weights)) == 1:
            dtype = (weights[0] * sums[0]).dtype
            return weights[0] * sums.astype(dtype, copy=False)
        return np.array([w * s for w, s in zip(weights, sums, strict=True)])
