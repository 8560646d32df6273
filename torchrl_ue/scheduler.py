"""The collector-side schedule of PPO-UE: threshold, posterior uncertainty, snapshot."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.collectors import MultiCollector
from torchrl.envs.transforms import Transform

from torchrl_ue.functional import (
    check_uncertainty,
    pooled_exploration_threshold,
    posterior_uncertainty,
)
from torchrl_ue.gate import UncertaintyGate

__all__ = ["ThresholdScheduler"]

ASYNC_FIX = (
    "collect synchronously (Collector, MultiSyncCollector, or Collector(backend=..., "
    "sync=True)) and call collector.update_policy_weights_() after each update"
)
COPY_REFUSED = (
    "ThresholdScheduler cannot be copied or pickled: it must schedule the one gate whose "
    "threshold and snapshot the collector's policy receives (MultiAsyncCollector copies its "
    f"postproc and collects asynchronously, which PPO-UE does not support); {ASYNC_FIX}."
)


def shut_down_copying_collector(frame) -> None:
    """Shuts down the multi-process collector whose construction is copying the scheduler.

    ``MultiAsyncCollector`` copies its ``postproc`` after its workers have started, so the
    refusal leaves a half-built collector whose worker processes stay alive as long as the
    exception is referenced (a notebook, Hydra or any framework that keeps the traceback),
    and the interpreter then waits for them at exit. The collector is the ``self`` of a
    calling frame; its public ``shutdown()`` ends the workers before the refusal is raised.
    """
    try:
        while frame is not None:
            owner = frame.f_locals.get("self")
            if isinstance(owner, MultiCollector):
                owner.shutdown(raise_on_error=False)
                return
            frame = frame.f_back
    finally:
        del frame  # no reference cycle through the frames


def take_saved_window_shape(module, state_dict, prefix, *args) -> None:
    """A load pre-hook: the ``window_ratios`` buffer takes the saved one's shape (it grows
    over the first batches), and a state saved before the buffer existed loads an empty one."""
    key = prefix + "window_ratios"
    if key not in state_dict:
        state_dict[key] = module.window_ratios.new_zeros(0, 0)
    module.window_ratios = module.window_ratios.new_zeros(state_dict[key].shape)


class ThresholdScheduler(Transform):
    r"""Sets the next exploration threshold of an :class:`~torchrl_ue.UncertaintyGate`.

    Give it to the collector as ``postproc``. On each batch :math:`k` it

    1. computes the batch's posterior uncertainty :math:`PU_k` under the
       :math:`\tau_k` the batch was collected with
       (:func:`~torchrl_ue.functional.posterior_uncertainty`);
    2. sets ``gate.tau`` to :math:`\tau_{k+1}`, ranked from the batch's ratios at
       uncertainty :math:`U_k` (:func:`~torchrl_ue.functional.exploration_threshold`);
    3. calls ``gate.snapshot_()``, so that the snapshot holds :math:`\theta_k`
       while the trainer optimises towards :math:`\theta_{k+1}`, and sets
       ``gate.k`` to :math:`k + 1`.

    Before that it checks that every step of batch :math:`k` was gated by the
    gate's state of batch :math:`k` (the gate writes its ``k`` with each step):
    a collector whose policy did not receive the previous update (an
    asynchronous collector, a missing ``update_policy_weights_()``, a copy of
    this scheduler) is refused with one line instead of collecting PPO-UE
    with a stale threshold.

    The batch passes through unchanged. The latest statistics are kept in
    :attr:`stats` for logging, and the batch counter ``k`` is a registered
    buffer, so a run restored from ``state_dict`` continues exactly.

    Args:
        gate (UncertaintyGate): the trainer-side gate. It is not registered as a
            submodule: checkpoint it on its own.
        uncertainty (float or callable): the ratio uncertainty level
            :math:`U \in [0, 1]`, or a callable ``k -> U_k``.

    Keyword Args:
        quantiles (sequence of float, optional): ratio quantiles reported in
            :attr:`stats` as ``ratio_q<100 q>`` (``ratio_median`` for 0.5).
            Defaults to ``(0.1, 0.5, 0.9)``.
        window (int, optional): :math:`\tau_{k+1}` is ranked over the ratios of the last
            ``window`` batches together (``docs/algorithm.md``, rule 15;
            :func:`~torchrl_ue.functional.pooled_exploration_threshold`), each against the
            snapshot it was collected with, from batch 1 on (batch 0's snapshot is
            :math:`\theta_0` itself, so its ratios are all 0). Defaults to ``1``: the paper's
            rule, batch :math:`k` alone. The earlier batches' ratios are the buffer
            ``window_ratios``, so a restored ``state_dict`` continues exactly.

    Attributes:
        stats (dict): after each batch, ``k``, ``uncertainty`` (:math:`U_k`),
            ``tau`` (:math:`\tau_k`), ``next_tau`` (:math:`\tau_{k+1}`),
            ``posterior_uncertainty`` (:math:`PU_k`), ``explore_fraction`` (mean
            of the gate's explore mask), ``ratio_mean`` and the ratio quantiles,
            as Python numbers.

    .. note::
        With a multi-process collector the scheduler acts on the trainer-side
        gate: call ``collector.update_policy_weights_()`` after each update, as
        usual, and the workers receive the new threshold and snapshot with the
        weights. Collection must be synchronous (``Collector``,
        ``MultiSyncCollector``, ``Collector(backend=..., sync=True)``): the
        scheduler cannot be copied (``MultiAsyncCollector`` copies its
        ``postproc``), and a batch gated by an earlier state is refused.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from tensordict.nn.distributions import NormalParamExtractor
        >>> from torchrl.modules import ProbabilisticActor, TanhNormal
        >>> from torchrl_ue import ThresholdScheduler, UncertaintyGate
        >>> net = torch.nn.Sequential(torch.nn.Linear(3, 4), NormalParamExtractor())
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        ...     in_keys=["loc", "scale"], distribution_class=TanhNormal,
        ...     return_log_prob=True)
        >>> gate = UncertaintyGate(actor)
        >>> scheduler = ThresholdScheduler(gate, uncertainty=0.6)
        >>> batch = TensorDict({"ue_ratio": torch.tensor([0.4, 0.1, 0.3, 0.2, 0.5]),
        ...                     "ue_explore": torch.ones(5, dtype=torch.bool),
        ...                     "ue_batch": torch.zeros(5, dtype=torch.long)}, [5])
        >>> batch = scheduler(batch)
        >>> gate.tau  # the 2nd smallest ratio, 0-based: floor(0.4 * 5) = 2
        tensor(0.3000)
        >>> scheduler.stats["posterior_uncertainty"], int(scheduler.k)
        (1.0, 1)
    """

    def __init__(
        self,
        gate: UncertaintyGate,
        uncertainty: float | Callable[[int], float],
        *,
        quantiles: Sequence[float] = (0.1, 0.5, 0.9),
        window: int = 1,
    ) -> None:
        if not isinstance(gate, UncertaintyGate):
            raise TypeError(f"gate must be an UncertaintyGate, got {type(gate).__name__}.")
        if not callable(uncertainty):
            check_uncertainty(uncertainty)
        for q in quantiles:
            if not 0.0 <= float(q) <= 1.0:
                raise ValueError(f"quantiles must lie in [0, 1], got {q}.")
        super().__init__(in_keys=[gate.ratio_key], out_keys=[])
        # Plain attribute, not a submodule: the gate's state is checkpointed by
        # its owner, and the scheduler's state_dict holds only its own k.
        object.__setattr__(self, "_gate", gate)
        self.uncertainty = uncertainty
        self.quantiles = tuple(float(q) for q in quantiles)
        self.register_buffer("k", torch.zeros((), dtype=torch.long))
        if isinstance(window, bool) or int(window) != window or window < 1:
            raise ValueError(f"window must be a positive integer, got {window!r}.")
        self.window = int(window)
        # the ratios of the last window - 1 batches, oldest first ([batches, L]); its shape
        # grows over the first batches, so a loaded state_dict brings its own
        self.register_buffer("window_ratios", torch.zeros(0, 0))
        self.register_load_state_dict_pre_hook(take_saved_window_shape)
        self.stats: dict[str, float] = {}

    @property
    def gate(self) -> UncertaintyGate:
        return self._gate

    def __deepcopy__(self, memo):
        shut_down_copying_collector(inspect.currentframe())
        raise TypeError(COPY_REFUSED)

    def __reduce_ex__(self, protocol):
        shut_down_copying_collector(inspect.currentframe())
        raise TypeError(COPY_REFUSED)

    def uncertainty_at(self, k: int) -> float:
        """The ratio uncertainty level :math:`U_k` for batch ``k``, validated."""
        u = self.uncertainty(k) if callable(self.uncertainty) else self.uncertainty
        try:
            return check_uncertainty(u)
        except ValueError as err:
            raise ValueError(f"batch {k}: {err}") from None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        gate = self.gate
        k = int(self.k)
        ratios = self.gate_output(tensordict, gate.ratio_key, k)
        self.check_collected_by(tensordict, k)
        ratios = ratios.detach().reshape(-1).float()
        u = self.uncertainty_at(k)
        tau = gate.tau.detach().clone()
        pooled = [*self.window_ratios.to(ratios.device), ratios]
        if len(pooled) > 1 and self.window_ratios.shape[1] != ratios.numel():
            raise ValueError(
                f"batch {k} has {ratios.numel()} ratios where the earlier batches of the window "
                f"had {self.window_ratios.shape[1]}: window > 1 needs batches of one size."
            )
        try:
            next_tau = pooled_exploration_threshold(pooled, u)
        except ValueError as err:
            raise ValueError(f"batch {k}: action distance ratio: {err}") from None
        if self.window > 1 and k >= 1:  # batch 0's ratios are 0 by construction (rule 6)
            self.window_ratios = torch.stack(pooled[-(self.window - 1) :]).to(
                self.window_ratios.device
            )
        pu = posterior_uncertainty(ratios, tau)

        gate.tau.copy_(next_tau)
        gate.snapshot_()
        self.k.add_(1)
        gate.k.copy_(self.k)

        stats = {
            "k": k,
            "uncertainty": u,
            "tau": tau.item(),
            "next_tau": next_tau.item(),
            "posterior_uncertainty": pu.item(),
            "ratio_mean": ratios.mean().item(),
        }
        explore = tensordict.get(gate.explore_key, None)
        if explore is not None:
            stats["explore_fraction"] = explore.float().mean().item()
        values = torch.quantile(ratios, torch.tensor(self.quantiles, device=ratios.device))
        for q, v in zip(self.quantiles, values.tolist()):
            stats["ratio_median" if q == 0.5 else f"ratio_q{round(100 * q):d}"] = v
        self.stats = stats
        return tensordict

    @staticmethod
    def gate_output(tensordict: TensorDictBase, key, k: int) -> torch.Tensor:
        """The entry ``key`` the gate wrote into batch ``k``; a one-line error when absent."""
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(
                f"batch {k} has no {key!r}: is the collector's policy "
                "the UncertaintyGate this scheduler was built with?"
            )
        return value

    def check_collected_by(self, tensordict: TensorDictBase, k: int) -> None:
        """Raises, in one line, unless every step of batch ``k`` was gated by the gate's
        state of batch ``k``."""
        stamps = self.gate_output(tensordict, self.gate.batch_key, k)
        low, high = int(stamps.min()), int(stamps.max())
        if low == high == k:
            return
        if low < k:
            raise RuntimeError(
                f"batch {k} holds steps gated with the threshold and snapshot of batch {low}: "
                f"the collector's policy missed the scheduler's update; {ASYNC_FIX}."
            )
        raise RuntimeError(
            f"batch {k} was gated by a gate scheduled to batch {high}, but this scheduler is "
            f"at batch {k}: restore the scheduler's state_dict with the gate's, or use the "
            "scheduler that scheduled the gate."
        )

    def extra_repr(self) -> str:
        return f"k={int(self.k)}, uncertainty={self.uncertainty!r}"
