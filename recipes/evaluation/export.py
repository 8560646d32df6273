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
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor


class DeterministicPolicy(nn.Module):
    """``observation [N, obs_dim] -> action [N, act_dim]``: the actor's deterministic action,
    clamped to ``[low, high]``."""

    def __init__(self, actor: ProbabilisticActor, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.actor = actor.select_out_keys(*actor.dist_sample_keys)
        self.register_buffer("low", low.detach().clone().to(torch.float32))
        self.register_buffer("high", high.detach().clone().to(torch.float32))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            action = self.actor(observation=observation)
        return torch.clamp(action, self.low, self.high)


def action_bounds(actor: ProbabilisticActor, act_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The actor's action-spec bounds (``±inf`` where its spec has none)."""
    space = getattr(actor.spec[actor.dist_sample_keys[0]], "space", None)
    low = getattr(space, "low", None)
    high = getattr(space, "high", None)
    if low is None or high is None:
        return torch.full((act_dim,), -torch.inf), torch.full((act_dim,), torch.inf)
    return low.reshape(-1)[-act_dim:].float(), high.reshape(-1)[-act_dim:].float()


def deterministic_policy(actor: ProbabilisticActor, act_dim: int) -> DeterministicPolicy:
    """The module :func:`export_policy` exports, in eager mode: a frozen copy of ``actor``
    (its actions carry no autograd history, and ``actor`` is untouched), clamped to its
    action bounds."""
    frozen = copy.deepcopy(actor).requires_grad_(False)
    return DeterministicPolicy(frozen, *action_bounds(actor, act_dim)).eval()


def as_tensordict_policy(policy: nn.Module) -> TensorDictModule:
    """``observation -> action`` on TensorDicts: an exported program (``.module()``) or
    :func:`deterministic_policy` as a policy for TorchRL envs."""
    return TensorDictModule(policy, in_keys=["observation"], out_keys=["action"])


def export_policy(actor: ProbabilisticActor, obs_dim: int, act_dim: int, path: str | Path) -> Path:
    """Writes ``actor``'s deterministic policy to ``path`` as a ``torch.export`` program
    (``torch.export.save``) with a dynamic batch dimension.

    Args:
        actor: the trained actor (CPU).
        obs_dim, act_dim: the observation and action sizes.
        path: the ``.pt2`` file to write.
    """
    policy = deterministic_policy(actor, act_dim)
    example = torch.zeros(2, obs_dim)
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
