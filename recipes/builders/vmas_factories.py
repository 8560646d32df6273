"""Builders of recipes/mappo_ue.py, as TorchRL's MAPPO/IPPO recipe builds them: a ``VmasEnv``
with ``RewardSum``, a ``MultiAgentMLP`` actor (``NormalParamExtractor`` + ``TanhNormal``) and
critic (centralised for MAPPO, per agent for IPPO), and the deterministic test episodes."""

from __future__ import annotations

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.libs.vmas import VmasEnv
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator

EPISODE_REWARD = ("agents", "episode_reward")
NEXT_EPISODE_REWARD = ("next", *EPISODE_REWARD)


def make_env(env_cfg: DictConfig, num_envs: int, seed: int) -> TransformedEnv:
    """``num_envs`` VMAS envs of ``env_cfg.name`` in one vectorised env, seeded, with each
    agent's running episode return at ``("agents", "episode_reward")``."""
    env = VmasEnv(
        scenario=str(env_cfg.name),
        num_envs=int(num_envs),
        continuous_actions=True,
        max_steps=int(env_cfg.max_steps),
        device="cpu",
        seed=int(seed),
        n_agents=int(env_cfg.n_agents),
    )
    return TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[EPISODE_REWARD]))


def make_models(cfg: DictConfig, env) -> tuple[ProbabilisticActor, ValueOperator]:
    """The actor and the critic of ``cfg.model`` for ``env``'s agents."""
    obs_dim = env.observation_spec["agents", "observation"].shape[-1]
    action_spec = env.full_action_spec_unbatched[env.action_key]
    n_agents = int(cfg.env.n_agents)
    shared = bool(cfg.model.share_params)
    layers = {"depth": len(cfg.model.hidden), "num_cells": list(cfg.model.hidden),
              "activation_class": torch.nn.Tanh}  # fmt: skip
    actor_net = torch.nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=2 * action_spec.shape[-1],
            n_agents=n_agents,
            centralised=False,  # each agent acts on its own observation
            share_params=shared,
            **layers,
        ),
        NormalParamExtractor(),
    )
    actor = ProbabilisticActor(
        TensorDictModule(
            actor_net,
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "loc"), ("agents", "scale")],
        ),
        spec=env.full_action_spec_unbatched,
        in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[env.action_key],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )
    critic = ValueOperator(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=1,
            n_agents=n_agents,
            centralised=cfg.model.algorithm == "mappo",  # MAPPO: every agent's observation
            share_params=shared,
            **layers,
        ),
        in_keys=[("agents", "observation")],
        out_keys=[("agents", "state_value")],
    )
    return actor, critic


def episode_returns(data) -> torch.Tensor:
    """Each finished episode's return, the mean over agents of their summed rewards."""
    done = data["next", "done"].squeeze(-1)
    return data[NEXT_EPISODE_REWARD][done].mean(dim=(-2, -1))
