"""Uncertainty-aware exploration: the PPO-UE gate around a probabilistic actor."""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import distributions as D
from torchrl.envs.utils import ExplorationType, exploration_type, set_exploration_type

from torchrl_ue.functional import action_distance_ratio

__all__ = ["UncertaintyGate"]


def deterministic_action(dist: D.Distribution) -> torch.Tensor:
    """The policy's deterministic action: ``deterministic_sample`` (``tanh(loc)``
    rescaled for a TanhNormal, ``loc`` for a Normal), falling back on the mean."""
    sample = getattr(dist, "deterministic_sample", None)
    return dist.mean if sample is None else sample


def _per_state(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Reshapes a batch-shaped mask so it broadcasts against ``like``."""
    return mask.reshape(mask.shape + (1,) * (like.ndim - mask.ndim))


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

    ``tau`` and the snapshot live on the actor's device (``gate.to(device)`` moves them with
    it), and the forward has no data-dependent branch, so the gate runs under
    ``torch.compile``.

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
        for attr in ("get_dist", "build_dist_from_params", "dist_sample_keys"):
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
        tau_like = next(iter(TensorDict.from_module(actor).values(True, True)), None)
        device = tau_like.device if tau_like is not None else None
        self.register_buffer("tau", torch.zeros((), device=device))

    @torch.no_grad()
    def snapshot_(self) -> None:
        """Copies the actor's current parameters and buffers into :attr:`prev_actor`.

        Called by :class:`~torchrl_ue.ThresholdScheduler` after each batch, so
        that the next batch measures how far the policy moved during the update
        in between (`docs/algorithm.md`, rule 6).
        """
        TensorDict.from_module(self.prev_actor).data.update_(
            TensorDict.from_module(self.actor).data
        )

    @torch.no_grad()
    def previous_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Deterministic action of the previous-policy snapshot on ``tensordict``.

        Runs on a shallow selection of the input keys, so nothing in
        ``tensordict`` is written; the snapshot samples nothing.
        """
        dist = self.prev_actor.get_dist(tensordict.select(*self.in_keys))
        return deterministic_action(dist)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return self.actor(tensordict)
        with set_exploration_type(ExplorationType.RANDOM):
            tensordict = self.actor(tensordict)
        # the current distribution from the loc / scale the actor just wrote (no second forward)
        dist = self.actor.build_dist_from_params(tensordict)
        mean_action = deterministic_action(dist)
        ratio = action_distance_ratio(
            mean_action.detach(), self.previous_action(tensordict), self.eps
        )
        explore = ratio >= self.tau
        # no branch on the mask: with every state exploring (tau = 0) each torch.where returns
        # the sampled values as they are, so U = 1 stays plain PPO bit for bit
        sampled = tensordict.get(self.action_key)
        tensordict.set(
            self.action_key, torch.where(_per_state(explore, sampled), sampled, mean_action)
        )
        if self.log_prob_key is not None and self.log_prob_key in tensordict.keys():
            log_prob = tensordict.get(self.log_prob_key)
            at_mean = dist.log_prob(mean_action)  # the density of the action an exploiter takes
            tensordict.set(
                self.log_prob_key,
                torch.where(_per_state(explore, log_prob), log_prob, at_mean),
            )
        tensordict.set(self.ratio_key, ratio)
        tensordict.set(self.explore_key, explore)
        return tensordict

    def extra_repr(self) -> str:
        return f"tau={self.tau.item():.4g}, eps={self.eps:g}"
