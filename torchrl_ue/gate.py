"""Uncertainty-aware exploration: the PPO-UE gate around a probabilistic actor."""

from __future__ import annotations

import copy
import warnings
import weakref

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


# Distributions whose actions are counts or categories: the action distance ratio (a norm of
# the difference of two actions, docs/algorithm.md rule 1) is defined on continuous actions.
DISCRETE_DISTRIBUTIONS = (
    D.Bernoulli,
    D.Binomial,
    D.Categorical,
    D.Geometric,
    D.Multinomial,
    D.NegativeBinomial,
    D.OneHotCategorical,
    D.Poisson,
)


def _continuous_only(reason: str) -> TypeError:
    return TypeError(
        f"UncertaintyGate needs a continuous-action actor with a deterministic action: {reason} "
        "(the action distance ratio is defined on continuous actions; use a Normal, "
        "IndependentNormal or TanhNormal actor)."
    )


def check_gateable(actor: TensorDictModuleBase) -> None:
    """Refuses, in one line, an actor whose actions the gate cannot compare: a discrete
    action spec or distribution, or a distribution with neither ``deterministic_sample``
    nor a ``mean``."""
    spec = getattr(actor, "spec", None)
    action_key = actor.dist_sample_keys[0]
    action_spec = None
    if spec is not None:
        try:
            action_spec = spec[action_key]
        except KeyError:
            action_spec = None
    if action_spec is not None and getattr(action_spec, "domain", None) == "discrete":
        raise _continuous_only(f"its action spec is {type(action_spec).__name__} (discrete)")
    for module in actor.modules():
        dist_class = getattr(module, "distribution_class", None)
        if not isinstance(dist_class, type):
            continue
        if issubclass(dist_class, DISCRETE_DISTRIBUTIONS):
            raise _continuous_only(f"its distribution {dist_class.__name__} is discrete")
        has_mean = dist_class.mean is not D.Distribution.mean
        if not (hasattr(dist_class, "deterministic_sample") or has_mean):
            raise _continuous_only(
                f"its distribution {dist_class.__name__} has no deterministic_sample and no mean"
            )


def _in_group(group: tuple[str, ...], key):
    """``key`` under the nested ``group`` when it is a plain name; a nested key as given."""
    return (*group, key) if group and isinstance(key, str) else key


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
        ratio_key (NestedKey, optional): where the ratio is written; a plain name goes into
            the group of a nested action key (``("agents", "ue_ratio")`` for a multi-agent
            actor writing ``("agents", "action")``: one ratio per agent state).
            Defaults to ``"ue_ratio"``.
        explore_key (NestedKey, optional): where the boolean explore mask is
            written. Defaults to ``"ue_explore"``.
        batch_key (NestedKey, optional): where the index :math:`k` of the
            batch whose state (:math:`\theta_k`, :math:`\theta_{k-1}`, :math:`\tau_k`)
            gated the step is written; the scheduler checks it, so that a
            collector whose policy missed an update is refused instead of
            collecting with a stale threshold. Defaults to ``"ue_batch"``.

    Attributes:
        tau (torch.Tensor): registered 0-dim buffer, the current exploration
            threshold :math:`\tau_k`; initially ``0``.
        prev_actor (ProbabilisticActor): frozen copy of the actor holding
            :math:`\theta_{k-1}`; initially equal to the actor.
        k (torch.Tensor): registered 0-dim ``long`` buffer, the index of the
            batch the gate's state collects; initially ``0``, set by the scheduler.

    Raises:
        TypeError: for an actor that is not a ``ProbabilisticActor``, or whose
            actions are discrete or have no deterministic value (the action
            distance ratio is defined on continuous actions).

    ``tau`` and the snapshot live on the actor's device (``gate.to(device)`` moves them with
    it), and the forward has no data-dependent branch, so the gate runs under
    ``torch.compile``.

    .. note::
        Something must call :meth:`snapshot_` and set :attr:`tau` after each
        batch: use :class:`~torchrl_ue.ThresholdScheduler` as the collector's
        ``postproc``. Without it the gate stays at :math:`\tau = 0` (plain PPO);
        a gate inside a collector warns once when it starts a second batch with
        the state of the first. A compiled gate (``torch.compile``, a collector's
        ``compile_policy``) skips that check, so that its forward stays one graph.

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
        ['action', 'action_log_prob', 'loc', 'observation', 'scale', 'ue_batch', 'ue_explore', 'ue_ratio']
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        eps: float = 1e-8,
        *,
        ratio_key: str = "ue_ratio",
        explore_key: str = "ue_explore",
        batch_key: str = "ue_batch",
    ) -> None:
        for attr in ("get_dist", "build_dist_from_params", "dist_sample_keys"):
            if not hasattr(actor, attr):
                raise TypeError(
                    "UncertaintyGate wraps a ProbabilisticActor (a "
                    "ProbabilisticTensorDictSequential); got "
                    f"{type(actor).__name__}, which has no {attr!r}."
                )
        check_gateable(actor)
        if eps <= 0:
            raise ValueError(f"eps must be positive, got {eps}.")
        super().__init__()
        self.actor = actor
        self.eps = float(eps)
        self.action_key = actor.dist_sample_keys[0]
        # a plain name goes into the action's group: ("agents", "ue_ratio") beside
        # ("agents", "action"), one entry per agent state
        group = self.action_key[:-1] if isinstance(self.action_key, tuple) else ()
        self.ratio_key = _in_group(group, ratio_key)
        self.explore_key = _in_group(group, explore_key)
        self.batch_key = _in_group(group, batch_key)
        self.log_prob_key = actor.log_prob_keys[0] if actor.log_prob_keys else None
        self.in_keys = list(actor.in_keys)
        out_keys = list(actor.out_keys)
        for key in (self.ratio_key, self.explore_key, self.batch_key):
            if key not in out_keys:
                out_keys.append(key)
        self.out_keys = out_keys
        self.prev_actor = copy.deepcopy(actor).requires_grad_(False)
        tau_like = next(iter(TensorDict.from_module(actor).values(True, True)), None)
        device = tau_like.device if tau_like is not None else None
        self.register_buffer("tau", torch.zeros((), device=device))
        self.register_buffer("k", torch.zeros((), dtype=torch.long, device=device))
        # states gated since k last changed, against the batch size of the collector the gate
        # was registered with: for the one warning about a gate nothing schedules
        self._collector = None
        self._unscheduled = {"k": 0, "states": 0, "warned": False}

    def register_collector(self, collector) -> None:
        """Called by TorchRL's ``Collector`` at construction (in each worker process for a
        multi-process collector): its batch size is what :meth:`check_scheduled` counts to."""
        self._collector = weakref.ref(collector)

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_collector"] = None  # a weak reference does not pickle; a copy registers anew
        return state

    def frames_per_batch(self) -> int | None:
        """The batch size of the collector the gate runs in (``None`` outside one)."""
        collector = self._collector() if self._collector is not None else None
        frames = getattr(collector, "requested_frames_per_batch", None)
        return frames if isinstance(frames, int) and frames > 0 else None

    @torch.compiler.disable
    def check_scheduled(self, states: int) -> None:
        """Warns once when the gate, inside a collector, has gated two batches' worth of
        states without its state moving on (a scheduler moves it after every batch): nothing
        schedules it, so it collects plain PPO. Two, not one: a collector runs its policy once
        at construction, outside any batch."""
        seen = self._unscheduled
        if seen["warned"]:
            return
        k = int(self.k)
        if k != seen["k"]:
            seen["k"], seen["states"] = k, 0
        seen["states"] += states
        frames = self.frames_per_batch()
        if frames is not None and seen["states"] >= 2 * frames:
            seen["warned"] = True
            warnings.warn(
                f"UncertaintyGate has collected past batch {k} with its threshold and snapshot "
                "unchanged, so it is plain PPO: give the collector a ThresholdScheduler(gate, "
                "uncertainty) as postproc (and call update_policy_weights_() after each update).",
                UserWarning,
                stacklevel=2,
            )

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
        if not torch.compiler.is_compiling():  # a compiled gate stays one graph
            self.check_scheduled(tensordict.numel())
        with set_exploration_type(ExplorationType.RANDOM):
            tensordict = self.actor(tensordict)
        # the current distribution from the loc / scale the actor just wrote (no second forward)
        dist = self.actor.build_dist_from_params(tensordict)
        mean_action = deterministic_action(dist)
        if not mean_action.is_floating_point():
            raise _continuous_only(f"its actions are {mean_action.dtype}")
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
        if self.log_prob_key is not None and self.log_prob_key in tensordict.keys(True):
            log_prob = tensordict.get(self.log_prob_key)
            at_mean = dist.log_prob(mean_action)  # the density of the action an exploiter takes
            tensordict.set(
                self.log_prob_key,
                torch.where(_per_state(explore, log_prob), log_prob, at_mean),
            )
        tensordict.set(self.ratio_key, ratio)
        tensordict.set(self.explore_key, explore)
        tensordict.set(self.batch_key, self.k.expand(ratio.shape))
        return tensordict

    def extra_repr(self) -> str:
        return f"k={int(self.k)}, tau={self.tau.item():.4g}, eps={self.eps:g}"
