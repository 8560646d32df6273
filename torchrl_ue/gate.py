"""Uncertainty-aware exploration: the PPO-UE gate around a probabilistic actor."""

from __future__ import annotations

import copy
import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, TensorDictModule, TensorDictModuleBase
from torch import distributions as D
from torch import nn
from torch.nn import functional as F
from torch.nn.modules import module as _nn_module  # the global forward hooks' registry
from torchrl.envs.utils import ExplorationType, exploration_type, set_exploration_type
from torchrl.modules import MLP, IndependentNormal

from torchrl_ue.functional import action_distance_ratio

__all__ = ["UncertaintyGate"]


def deterministic_action(dist: D.Distribution) -> torch.Tensor:
    """The policy's deterministic action: ``deterministic_sample`` (``tanh(loc)``
    rescaled for a TanhNormal), falling back on the mean (``loc`` for a Normal)."""
    sample = getattr(dist, "deterministic_sample", None)
    return dist.mean if sample is None else sample


def _dist_module(actor: TensorDictModuleBase) -> ProbabilisticTensorDictModule:
    """The module that turns distribution parameters into a distribution: the last
    probabilistic module of the actor (found without walking every submodule per call)."""
    last = actor.module[-1] if isinstance(getattr(actor, "module", None), nn.ModuleList) else None
    if isinstance(last, ProbabilisticTensorDictModule):
        return last
    for module in reversed(list(actor.modules())):
        if isinstance(module, ProbabilisticTensorDictModule):
            return module
    raise TypeError(f"{type(actor).__name__} holds no ProbabilisticTensorDictModule.")


def _gaussian_head(actor: TensorDictModuleBase) -> TensorDictModule | None:
    """The actor's ``TensorDictModule`` computing ``(loc, scale)`` when the actor is that module
    followed by a default :class:`~torchrl.modules.IndependentNormal` (whose deterministic
    action is ``loc``), else ``None``. For such actors the gate reads ``loc`` and runs the
    snapshot's network on raw tensors instead of rebuilding distributions."""
    modules = getattr(actor, "module", None)
    if not isinstance(modules, nn.ModuleList) or len(modules) != 2:
        return None
    head, dist_module = modules
    if (
        type(head) is not TensorDictModule
        or len(head.out_keys) != 2
        or not isinstance(dist_module, ProbabilisticTensorDictModule)
        or dist_module.distribution_class is not IndependentNormal
        or dist_module.distribution_kwargs
        or list(dist_module.in_keys) != list(head.out_keys)
    ):
        return None
    return head


def _samples_as_normal(actor: TensorDictModuleBase) -> bool:
    """Whether the actor's forward under RANDOM is exactly: its ``(loc, scale)`` module, one
    ``Normal(loc, scale).rsample()``, and the IndependentNormal log-density of that sample (no
    caching, no extra samples, no generator, no projection onto the spec, no hooks), so that
    the gate can do the same on raw tensors."""
    head = _gaussian_head(actor)
    if head is None:
        return False
    dist_module = actor.module[-1]
    hooks = (
        "_forward_hooks",
        "_forward_pre_hooks",
        "_forward_hooks_with_kwargs",
        "_forward_pre_hooks_with_kwargs",
    )
    return (
        not dist_module.cache_dist
        and dist_module.num_samples is None
        and getattr(dist_module, "_generator", None) is None
        and getattr(dist_module, "_generator_key", None) is None
        and not getattr(dist_module, "safe", False)
        and len(dist_module.out_keys) == (2 if dist_module.return_log_prob else 1)
        and not any(getattr(m, h, None) for m in (actor, head, dist_module) for h in hooks)
    )


def _per_state(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Reshapes a batch-shaped mask so it broadcasts against ``like``."""
    return mask.reshape(mask.shape + (1,) * (like.ndim - mask.ndim))


_HOOKS = ("_forward_hooks", "_forward_pre_hooks")
_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # as torch.distributions.Normal.log_prob
_CONTAINERS = (nn.Sequential, MLP)  # whose forward on one tensor is their children in turn


def _chain(module: nn.Module) -> tuple[list[nn.Module], list[nn.Module]] | None:
    """``(leaves, modules)`` when ``module`` on one input is its leaf modules applied one after
    the other (nested ``nn.Sequential`` and TorchRL ``MLP`` containers, exactly those types,
    an ``MLP`` without output reshape), ``modules`` being every module of the tree; else
    ``None``. :func:`_run_chain` then computes ``module(x)`` without ``nn.Module.__call__``'s
    dispatch at each level (the same ops, so the same values)."""
    if type(module) not in _CONTAINERS:
        return [module], [module]
    if type(module) is MLP and module._reshape_out:
        return None
    leaves, modules = [], [module]
    for child in module:
        sub = _chain(child)
        if sub is None:
            return None
        leaves += sub[0]
        modules += sub[1]
    return leaves, modules


def _run_chain(chain: tuple[list[nn.Module], list[nn.Module]], x: torch.Tensor):
    """``module(x)`` for a :func:`_chain` of it; through ``__call__`` if a hook appeared."""
    leaves, modules = chain
    if _global_hooks() or any(getattr(m, h) for m in modules for h in _HOOKS):
        for m in leaves:
            x = m(x)
        return x
    for m in leaves:
        x = F.linear(x, m.weight, m.bias) if type(m) is nn.Linear else m.forward(x)
    return x


def _global_hooks() -> bool:
    return bool(_nn_module._global_forward_hooks or _nn_module._global_forward_pre_hooks)


class UncertaintyGate(TensorDictModuleBase):
    r"""PPO-UE's uncertainty-aware exploration gate (Sec. 3.2 of the paper).

    Wraps a :class:`~torchrl.modules.ProbabilisticActor`. In each state it
    compares the deterministic action :math:`\mu_{\theta_k}(s)` of the actor
    with the deterministic action :math:`\mu_{\theta_{k-1}}(s)` of a frozen
    snapshot of the previous policy, through the action distance ratio
    :math:`r(s)` (:func:`~torchrl_ue.functional.action_distance_ratio`). Where
    :math:`r(s) \geq \tau` the state explores: the action is the actor's own
    sample. Where :math:`r(s) < \tau` it exploits: the action is
    :math:`\mu_{\theta_k}(s)` and the stored log-probability is the density of
    the current distribution at that action, so that importance ratios in the
    loss stay right. ``loc`` and ``scale`` are never overwritten.

    The gate acts only under :attr:`~torchrl.envs.utils.ExplorationType.RANDOM`
    (which collectors set) or when no exploration type is set, in which case
    the actor samples as under RANDOM. Under ``DETERMINISTIC``, ``MEAN`` or
    ``MODE`` it returns exactly the actor's output, so the same object serves
    collection and evaluation.

    With ``tau == 0`` every state explores and the gate's actions and
    log-probabilities are bitwise those of the bare actor under the same RNG
    state: :math:`U = 1` is plain PPO.

    Args:
        actor (ProbabilisticActor): the policy. Losses should be given this bare
            actor, not the gate.
        eps (float, optional): lower bound on the ratio's denominator.
            Defaults to ``1e-8``.

    Keyword Args:
        ratio_key (NestedKey, optional): where the ratio is written.
            Defaults to ``"ue_ratio"``.
        explore_key (NestedKey, optional): where the boolean explore mask is
            written. Defaults to ``"ue_explore"``.

    Attributes:
        tau (torch.Tensor): registered 0-dim buffer, the current exploration
            threshold :math:`\tau_k`; initially ``0``.
        prev_actor (ProbabilisticActor): frozen copy of the actor holding
            :math:`\theta_{k-1}`; initially equal to the actor.

    .. note::
        Something must call :meth:`snapshot_` and set :attr:`tau` after each
        batch: use :class:`~torchrl_ue.ThresholdScheduler` as the collector's
        ``postproc``. Without it the gate stays at :math:`\tau = 0` (plain PPO)
        and nothing warns.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from tensordict.nn.distributions import NormalParamExtractor
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from torchrl.modules import ProbabilisticActor, TanhNormal
        >>> from torchrl_ue import UncertaintyGate
        >>> net = torch.nn.Sequential(torch.nn.Linear(3, 4), NormalParamExtractor())
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        ...     in_keys=["loc", "scale"], distribution_class=TanhNormal,
        ...     return_log_prob=True)
        >>> gate = UncertaintyGate(actor)
        >>> td = TensorDict({"observation": torch.randn(5, 3)}, batch_size=[5])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     td = gate(td)
        >>> td["ue_ratio"]  # the snapshot equals the actor: no movement yet
        tensor([0., 0., 0., 0., 0.])
        >>> td["ue_explore"].all()  # tau = 0 explores everywhere
        tensor(True)
        >>> sorted(td.keys())
        ['action', 'action_log_prob', 'loc', 'observation', 'scale', 'ue_explore', 'ue_ratio']
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        eps: float = 1e-8,
        *,
        ratio_key: str = "ue_ratio",
        explore_key: str = "ue_explore",
    ) -> None:
        for attr in ("get_dist_params", "build_dist_from_params", "dist_sample_keys"):
            if not hasattr(actor, attr):
                raise TypeError(
                    "UncertaintyGate wraps a ProbabilisticActor (a "
                    "ProbabilisticTensorDictSequential); got "
                    f"{type(actor).__name__}, which has no {attr!r}."
                )
        if eps <= 0:
            raise ValueError(f"eps must be positive, got {eps}.")
        super().__init__()
        self.actor = actor
        self.eps = float(eps)
        self.ratio_key = ratio_key
        self.explore_key = explore_key
        self.action_key = actor.dist_sample_keys[0]
        self.log_prob_key = actor.log_prob_keys[0] if actor.log_prob_keys else None
        self.in_keys = list(actor.in_keys)
        out_keys = list(actor.out_keys)
        for key in (ratio_key, explore_key):
            if key not in out_keys:
                out_keys.append(key)
        self.out_keys = out_keys
        self.prev_actor = copy.deepcopy(actor).requires_grad_(False)
        self.register_buffer("tau", torch.zeros(()))
        self._head = _gaussian_head(actor)
        self._prev_head = _gaussian_head(self.prev_actor)
        # the heads' networks as flat chains of leaf modules where they are (one input)
        self._head_chain = self._prev_chain = None
        if self._head is not None and len(self._head.in_keys) == 1:
            self._head_chain = _chain(self._head.module)
            self._prev_chain = _chain(self._prev_head.module)
        self._raw_sample = _samples_as_normal(actor)
        self._returns_log_prob = self._raw_sample and actor.module[-1].return_log_prob

    @torch.no_grad()
    def snapshot_(self) -> None:
        """Copies the actor's current parameters and buffers into :attr:`prev_actor`.

        Called by :class:`~torchrl_ue.ThresholdScheduler` after each batch, so
        that the next batch measures how far the policy moved during the update
        in between (DESIGN rule 6).
        """
        TensorDict.from_module(self.prev_actor).data.update_(
            TensorDict.from_module(self.actor).data
        )

    def previous_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Deterministic action of the previous-policy snapshot on ``tensordict``.

        Runs on a shallow selection of the input keys, so nothing in
        ``tensordict`` is written.
        """
        with torch.no_grad():
            if self._prev_head is not None:  # loc of an IndependentNormal, on raw tensors
                return self._head_params(self._prev_head, self._prev_chain, tensordict)[0]
            # the deterministic part alone: it samples nothing, so no interaction-type context
            params = self.prev_actor.det_part(tensordict.select(*self.in_keys))
            return deterministic_action(_dist_module(self.prev_actor).get_dist(params))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mode = exploration_type()
        if mode not in (ExplorationType.RANDOM, None):
            return self.actor(tensordict)
        if self._raw_sample:
            return self._gate_normal(tensordict)
        if mode is None:
            with set_exploration_type(ExplorationType.RANDOM):
                tensordict = self.actor(tensordict)
        else:
            tensordict = self.actor(tensordict)
        if self._head is not None:
            dist = None
            mean_action = tensordict.get(self._head.out_keys[0])
        else:
            dist = _dist_module(self.actor).get_dist(tensordict)
            mean_action = deterministic_action(dist)
        ratio = action_distance_ratio(
            mean_action.detach(), self.previous_action(tensordict), self.eps
        )
        explore = ratio >= self.tau
        if not bool(explore.all()):
            sampled = tensordict.get(self.action_key)
            tensordict.set(
                self.action_key,
                torch.where(_per_state(explore, sampled), sampled, mean_action),
            )
            if self.log_prob_key is not None and self.log_prob_key in tensordict.keys():
                log_prob = tensordict.get(self.log_prob_key)
                tensordict.set(
                    self.log_prob_key,
                    torch.where(
                        _per_state(explore, log_prob),
                        log_prob,
                        self._log_prob_at_mean(tensordict, dist, mean_action),
                    ),
                )
        tensordict.set(self.ratio_key, ratio)
        tensordict.set(self.explore_key, explore)
        return tensordict

    def _gate_normal(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The gate for an actor that :func:`_samples_as_normal`, on raw tensors: what
        ``self.actor(tensordict)`` under RANDOM writes (the same keys, the same values and the
        same draws from the RNG: ``Normal.rsample``'s ``loc + eps * scale`` with one
        ``normal_()``, ``Normal.log_prob`` summed), gated as :meth:`forward` gates any actor,
        each key written once. No argument validation: a NaN ``loc`` goes into the batch (the
        recipe's guards stop there) instead of raising in ``Normal.__init__``."""
        head = self._head
        with torch.no_grad():
            prev_loc = self._head_params(self._prev_head, self._prev_chain, tensordict)[0]
        loc, scale = self._head_params(head, self._head_chain, tensordict)
        eps = torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_()
        action = loc + eps * scale
        log_scale = scale.log()
        log_prob = None
        if self._returns_log_prob:  # Normal.log_prob, summed over the action dimension
            log_prob = (-((action - loc) ** 2) / (2 * scale**2) - log_scale - _LOG_SQRT_2PI).sum(-1)
        ratio = action_distance_ratio(loc.detach(), prev_loc, self.eps)
        explore = ratio >= self.tau
        if not bool(explore.all()):
            action = torch.where(_per_state(explore, action), action, loc)
            if log_prob is not None:  # at the mean: the sum of -log(scale) - log(sqrt(2 pi))
                log_prob = torch.where(explore, log_prob, (-log_scale - _LOG_SQRT_2PI).sum(-1))
        tensordict.set(head.out_keys[0], loc)
        tensordict.set(head.out_keys[1], scale)
        tensordict.set(self.action_key, action)
        if log_prob is not None:
            tensordict.set(self.log_prob_key, log_prob)
        tensordict.set(self.ratio_key, ratio)
        tensordict.set(self.explore_key, explore)
        return tensordict

    @staticmethod
    def _head_params(head: TensorDictModule, chain, tensordict: TensorDictBase):
        """``head.module`` on the tensordict's inputs: ``(loc, scale)``."""
        if chain is not None:
            return _run_chain(chain, tensordict.get(head.in_keys[0]))
        return head.module(*(tensordict.get(k) for k in head.in_keys))

    def _log_prob_at_mean(self, tensordict, dist, mean_action) -> torch.Tensor:
        if dist is not None:
            return dist.log_prob(mean_action)
        # an IndependentNormal's density at its loc: the sum of -log(scale) - log(sqrt(2 pi))
        scale = tensordict.get(self._head.out_keys[1])
        return (-scale.log() - _LOG_SQRT_2PI).sum(-1)

    def extra_repr(self) -> str:
        return f"tau={self.tau.item():.4g}, eps={self.eps:g}"
