"""A trained policy as a ``torch.export`` program that runs with torch alone.

    policy = torch.export.load("policy.pt2").module()   # no torchrl, tensordict or project import
    actions = policy(observations)                      # float32 [N, obs_dim] -> [N, act_dim]

The program is the TorchRL actor itself, traced under ``ExplorationType.DETERMINISTIC``
(observation normalisation, the network and the distribution's deterministic action: ``loc``
for a Normal, ``tanh`` rescaled for a TanhNormal), with its ``action`` output clamped to the
action spec's bounds, as a deployed controller must be; the batch dimension stays dynamic.
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor


class DeterministicPolicy(nn.Module):
    """``observation [N, obs_dim] -> action [N, act_dim]`` (a multi-agent actor's:
    ``[N, agents, obs_dim] -> [N, agents, act_dim]``): the actor's deterministic action,
    clamped to ``[low, high]``."""

    def __init__(
        self,
        actor: ProbabilisticActor,
        low: torch.Tensor,
        high: torch.Tensor,
        observation_key: str | tuple[str, ...] = "observation",
    ) -> None:
        super().__init__()
        self.action_key = actor.dist_sample_keys[0]
        self.actor = actor.select_out_keys(self.action_key)
        self.observation_key = observation_key
        self.register_buffer("low", low.detach().clone().to(torch.float32))
        self.register_buffer("high", high.detach().clone().to(torch.float32))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            if isinstance(self.observation_key, str):
                action = self.actor(**{self.observation_key: observation})
            else:  # a nested key (("agents", "observation")) cannot be a keyword
                td = TensorDict({self.observation_key: observation}, observation.shape[:1])
                action = self.actor(td)[self.action_key]
        return torch.clamp(action, self.low, self.high)


def action_bounds(actor: ProbabilisticActor, act_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The actor's action-spec bounds (``±inf`` where its spec has none)."""
    space = getattr(actor.spec[actor.dist_sample_keys[0]], "space", None)
    low = getattr(space, "low", None)
    high = getattr(space, "high", None)
    if low is None or high is None:
        return torch.full((act_dim,), -torch.inf), torch.full((act_dim,), torch.inf)
    return low.reshape(-1)[-act_dim:].float(), high.reshape(-1)[-act_dim:].float()


def deterministic_policy(
    actor: ProbabilisticActor, act_dim: int, observation_key: str | tuple = "observation"
) -> DeterministicPolicy:
    """The module :func:`export_policy` exports, in eager mode: a frozen copy of ``actor``
    (its actions carry no autograd history, and ``actor`` is untouched), clamped to its
    action bounds."""
    frozen = copy.deepcopy(actor).requires_grad_(False)
    bounds = action_bounds(actor, act_dim)
    return DeterministicPolicy(frozen, *bounds, observation_key=observation_key).eval()


def as_tensordict_policy(
    policy: nn.Module,
    observation_key: str | tuple = "observation",
    action_key: str | tuple = "action",
) -> TensorDictModule:
    """``observation -> action`` on TensorDicts: an exported program (``.module()``) or
    :func:`deterministic_policy` as a policy for TorchRL envs."""
    return TensorDictModule(policy, in_keys=[observation_key], out_keys=[action_key])


def export_policy(
    actor: ProbabilisticActor,
    obs_shape: int | tuple[int, ...],
    act_dim: int,
    path: str | Path,
    observation_key: str | tuple = "observation",
) -> Path:
    """Writes ``actor``'s deterministic policy to ``path`` as a ``torch.export`` program
    (``torch.export.save``) with a dynamic batch dimension.

    Args:
        actor: the trained actor (CPU).
        obs_shape: one observation's size (``obs_dim``, or ``(agents, obs_dim)``).
        act_dim: the action size (of one agent).
        path: the ``.pt2`` file to write.
        observation_key: the actor's observation key (``("agents", "observation")`` for a
            multi-agent actor).
    """
    policy = deterministic_policy(actor, act_dim, observation_key)
    shape = (obs_shape,) if isinstance(obs_shape, int) else tuple(obs_shape)
    example = torch.zeros(2, *shape)
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        program = torch.export.export(
            policy, (example,), dynamic_shapes=({0: batch},), strict=False
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.pt2")
    torch.export.save(program, tmp)
    tmp.replace(path)  # a failed export leaves no half-written file
    return path
