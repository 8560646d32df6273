"""Builders for the PPO-UE recipe: environments, actor, critic, loss, evaluation.

Kept apart from ``ppo_ue.py`` so that the recipe reads top to bottom as the
algorithm; each function here builds one thing from its slice of the config.
"""

from __future__ import annotations

import math

import gymnasium as gym
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    GymWrapper,
    RewardSum,
    StepCounter,
    TransformedEnv,
    VecNormV2,
)
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import A2CLoss, ClipPPOLoss, KLPENPPOLoss, ReinforceLoss

from torchrl_ue import AnnealedNormalScale

LOSSES = ("clip_ppo", "klpen_ppo", "a2c", "reinforce")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


# --------------------------------------------------------------------------- environments
def make_env(
    name: str,
    num_envs: int,
    max_episode_steps: int,
    *,
    seed: int | None = None,
    obs_norm: nn.Module | None = None,
) -> TransformedEnv:
    """``num_envs`` copies of a gymnasium env in one in-process vector env.

    Gymnasium's default NEXT_STEP autoreset corrupts TorchRL data (all-zero
    next observations and a fake transition per episode), so autoreset is
    DISABLED and TorchRL resets finished sub-envs itself.

    Args:
        name: gymnasium id, e.g. ``"Walker2d-v5"``.
        num_envs: number of sub-environments.
        max_episode_steps: horizon; episodes are truncated there.
        seed: seeds sub-env ``i`` with ``seed + i``.
        obs_norm: an observation-normalising transform (a ``VecNormV2`` for
            training, its frozen ``ObservationNorm`` for evaluation), or ``None``.
    """
    venv = SyncVectorEnv(
        [lambda: gym.make(name, max_episode_steps=max_episode_steps) for _ in range(num_envs)],
        autoreset_mode=AutoresetMode.DISABLED,
    )
    transforms = [obs_norm] if obs_norm is not None else []
    transforms += [DoubleToFloat(), StepCounter(), RewardSum()]
    env = TransformedEnv(GymWrapper(venv), Compose(*transforms))
    if seed is not None:
        env.set_seed(seed)
    return env


def make_obs_norm() -> VecNormV2:
    """Running observation normalisation for the training env."""
    return VecNormV2(in_keys=["observation"], decay=0.99999, eps=1e-8, reduce_batch_dims=True)


# --------------------------------------------------------------------------- models
def _mlp(in_features: int, out_features: int, hidden, activation: str, head_gain: float) -> MLP:
    net = MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden),
        activation_class=ACTIVATIONS[activation],
    )
    # CleanRL / sota init: orthogonal hidden layers, a small policy head.
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    for layer in linears:
        nn.init.orthogonal_(layer.weight, math.sqrt(2))
        nn.init.zeros_(layer.bias)
    nn.init.orthogonal_(linears[-1].weight, head_gain)
    return net


def make_actor(policy_cfg, env) -> ProbabilisticActor:
    """Gaussian actor with the paper's annealed std or a learned state-independent std."""
    obs_dim = env.observation_spec["observation"].shape[-1]
    action_spec = env.full_action_spec_unbatched["action"]
    act_dim = action_spec.shape[-1]
    loc_net = _mlp(
        obs_dim, act_dim, policy_cfg.hidden, policy_cfg.activation, float(policy_cfg.head_gain)
    )
    if policy_cfg.std == "scheduled":
        scale = AnnealedNormalScale(
            int(policy_cfg.annealing_frames),
            log_std_init=float(policy_cfg.log_std_init),
            log_std_end=float(policy_cfg.log_std_end),
        )
    else:
        scale = AddStateIndependentNormalScale(act_dim, init_value=float(policy_cfg.log_std_init))
    if policy_cfg.distribution == "tanh_normal":
        dist_class = TanhNormal
        dist_kwargs = {"low": action_spec.space.low, "high": action_spec.space.high}
    else:
        dist_class, dist_kwargs = IndependentNormal, {}
    return ProbabilisticActor(
        TensorDictModule(
            nn.Sequential(loc_net, scale), in_keys=["observation"], out_keys=["loc", "scale"]
        ),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=dist_class,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,
        default_interaction_type=ExplorationType.DETERMINISTIC,
    )


def scale_schedule(actor: ProbabilisticActor) -> AnnealedNormalScale | None:
    """The actor's annealed scale module, if it has one (to step it with frames)."""
    return next((m for m in actor.modules() if isinstance(m, AnnealedNormalScale)), None)


def make_critic(critic_cfg, env) -> ValueOperator:
    obs_dim = env.observation_spec["observation"].shape[-1]
    net = _mlp(obs_dim, 1, critic_cfg.hidden, critic_cfg.activation, head_gain=1.0)
    return ValueOperator(net, in_keys=["observation"])


def make_loss(loss_cfg, actor, critic):
    """The configured on-policy loss, given the bare actor (never the gate)."""
    name = loss_cfg.name
    common = {"actor_network": actor, "critic_network": critic}
    entropy = {
        "entropy_bonus": float(loss_cfg.get("entropy_coeff", 0.0)) > 0,
        "entropy_coeff": float(loss_cfg.get("entropy_coeff", 0.0)),
    }
    if name == "clip_ppo":
        return ClipPPOLoss(
            **common,
            **entropy,
            clip_epsilon=float(loss_cfg.clip_epsilon),
            critic_coeff=float(loss_cfg.critic_coeff),
            loss_critic_type="l2",
            normalize_advantage=bool(loss_cfg.normalize_advantage),
        )
    if name == "klpen_ppo":
        return KLPENPPOLoss(
            **common,
            **entropy,
            dtarg=float(loss_cfg.dtarg),
            beta=float(loss_cfg.beta),
            critic_coeff=float(loss_cfg.critic_coeff),
            loss_critic_type="l2",
            normalize_advantage=bool(loss_cfg.normalize_advantage),
        )
    if name == "a2c":
        return A2CLoss(
            **common, **entropy, critic_coeff=float(loss_cfg.critic_coeff), loss_critic_type="l2"
        )
    if name == "reinforce":
        return ReinforceLoss(**common, loss_critic_type="l2")
    raise ValueError(f"loss.name must be one of {', '.join(LOSSES)}; got {name!r}.")


# --------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate(env, policy, max_steps: int) -> torch.Tensor:
    """Return of the first episode of every sub-env under the deterministic policy.

    All ``env.batch_size`` episodes run side by side (one vector step for all);
    the loop stops as soon as each sub-env has finished one episode, or after
    ``max_steps`` steps (the env's own horizon truncates there).

    Returns:
        a float tensor with one return per sub-env.
    """
    num = env.batch_size[0]
    returns = torch.zeros(num)
    finished = torch.zeros(num, dtype=torch.bool)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            done = td["next", "done"].reshape(num)
            episode_reward = td["next", "episode_reward"].reshape(num)
            newly = done & ~finished
            returns[newly] = episode_reward[newly]
            finished |= done
            if finished.all():
                break
            td = td_next
    # an env horizon beyond max_steps: the unfinished episodes count as far as they got
    returns[~finished] = episode_reward[~finished]
    return returns
