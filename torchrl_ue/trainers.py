"""PPO-UE inside TorchRL's config-driven on-policy trainers (``torchrl.trainers.algorithms``).

:class:`PPOUETrainer`, :class:`A2CUETrainer` and :class:`ReinforceUETrainer` are TorchRL's
``PPOTrainer``, ``A2CTrainer`` and ``ReinforceTrainer`` with the gate wired in: the loss trains
the very actor the gate wraps, the collector's policy is the gate and its ``postproc`` the
scheduler of that gate, the trainer's weight update carries the whole gate (weights, τ and the
snapshot), the trainer's checkpoint holds the gate and the scheduler, and PU and τ go to the
trainer's logger. :func:`make_ue_trainer` builds one from the pieces Hydra instantiates
(actor and critic built once, collector, loss and optimiser as partials), and importing this
module registers ``ppo_ue``, ``a2c_ue`` and ``reinforce_ue`` in Hydra's ConfigStore (group
``trainer``), beside TorchRL's own trainer configs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import ListConfig
from tensordict import TensorDictBase
from torchrl.collectors import AsyncBatchedCollector, AsyncCollector, Collector, MultiAsyncCollector
from torchrl.trainers.algorithms import A2CTrainer, PPOTrainer, ReinforceTrainer
from torchrl.trainers.algorithms.configs.trainers import (
    A2CTrainerConfig,
    PPOTrainerConfig,
    ReinforceTrainerConfig,
)
from torchrl.weight_update import NoWeightSyncScheme, SharedMemWeightSyncScheme

from torchrl_ue.gate import UncertaintyGate
from torchrl_ue.scheduler import ASYNC_FIX, ThresholdScheduler

__all__ = [
    "A2CUETrainer",
    "PPOUETrainer",
    "ReinforceUETrainer",
    "make_ue_trainer",
]

# the trainer attribute the weight update reads the collector's policy weights from
GATE_PATH = "gate"
LOGGED = ("posterior_uncertainty", "tau", "next_tau", "explore_fraction", "ratio_median")


ASYNCHRONOUS = (MultiAsyncCollector, AsyncCollector, AsyncBatchedCollector)


def check_synchronous(collector_class: Any, keywords: dict[str, Any] | None = None) -> None:
    """Refuses, in one line and before anything is built, a collector class (or ``Collector``
    keywords) that collects asynchronously: its batches would be gated by a state that missed
    the last update, and ``MultiAsyncCollector`` copies the scheduler."""
    keywords = keywords or {}
    if isinstance(collector_class, type) and issubclass(collector_class, ASYNCHRONOUS):
        raise ValueError(
            f"{collector_class.__name__} collects asynchronously, which PPO-UE does not "
            f"support: {ASYNC_FIX}."
        )
    backend = keywords.get("backend") or "direct"
    if backend != "direct" and keywords.get("sync") is not True:
        raise ValueError(
            f"Collector(backend={backend!r}) collects asynchronously unless sync=True, which "
            f"PPO-UE does not support: pass sync=True, or {ASYNC_FIX}."
        )


def check_wiring(gate: UncertaintyGate, scheduler: ThresholdScheduler, loss_module, collector):
    """Refuses, in one line each, the compositions under which PPO-UE cannot run exactly."""
    if not isinstance(gate, UncertaintyGate):
        raise TypeError(f"gate must be an UncertaintyGate, got {type(gate).__name__}.")
    if scheduler.gate is not gate:
        raise ValueError(
            "the scheduler schedules another gate than the trainer's: build it as "
            "ThresholdScheduler(gate, uncertainty) with this gate."
        )
    actor = getattr(loss_module, "actor_network", None)
    if actor is not gate.actor:
        raise ValueError(
            "the loss trains another actor than the one the gate wraps, so the gate would "
            "measure a policy that never learns: build the loss with actor_network=gate.actor."
        )
    if getattr(collector, "postproc", None) is None:
        raise ValueError(
            "the collector has no postproc, so nothing schedules the gate (plain PPO): build it "
            "with postproc=scheduler."
        )


def scheduler_log(scheduler: ThresholdScheduler) -> Callable[[TensorDictBase], dict]:
    """A ``pre_steps_log`` hook: the scheduler's statistics of the batch, for the logger."""

    def log(batch: TensorDictBase) -> dict[str, Any]:
        stats = scheduler.stats
        return {f"ue_{key}": stats[key] for key in LOGGED if key in stats}

    return log


class _UncertaintyAware:
    """What the three trainers share; mixed in before TorchRL's trainer class."""

    def __init__(
        self,
        *,
        gate: UncertaintyGate,
        scheduler: ThresholdScheduler,
        collector,
        loss_module,
        weight_update_map: dict[str, str] | None = None,
        **kwargs,
    ) -> None:
        check_wiring(gate, scheduler, loss_module, collector)
        self.gate = gate
        self.threshold_scheduler = scheduler
        super().__init__(
            collector=collector,
            loss_module=loss_module,
            weight_update_map=weight_update_map or {"policy": GATE_PATH},
            **kwargs,
        )
        # in the trainer's own checkpoint: tau, the snapshot, the gate's and the scheduler's k
        self.register_module("ue_gate", gate)
        self.register_module("ue_scheduler", scheduler)
        self.register_op("pre_steps_log", scheduler_log(scheduler))


class PPOUETrainer(_UncertaintyAware, PPOTrainer):
    """TorchRL's :class:`~torchrl.trainers.algorithms.PPOTrainer` collecting with PPO-UE.

    Keyword Args:
        gate (UncertaintyGate): the collector's policy; the loss's ``actor_network`` must be
            ``gate.actor``.
        scheduler (ThresholdScheduler): the scheduler of ``gate``; the collector's
            ``postproc``.
        collector: a synchronous collector built with ``policy=gate``, ``postproc=scheduler``
            and a ``weight_sync_schemes={"policy": ...}`` entry (:func:`make_ue_trainer`
            builds it so), to which the trainer sends the whole gate after each batch.
        **kwargs: everything else ``PPOTrainer`` takes.

    Raises:
        ValueError: when the loss trains another actor, the scheduler schedules another
            gate, or the collector has no ``postproc``.
    """


class A2CUETrainer(_UncertaintyAware, A2CTrainer):
    """TorchRL's :class:`~torchrl.trainers.algorithms.A2CTrainer` collecting with PPO-UE's
    gate; arguments as :class:`PPOUETrainer`."""


class ReinforceUETrainer(_UncertaintyAware, ReinforceTrainer):
    """TorchRL's :class:`~torchrl.trainers.algorithms.ReinforceTrainer` collecting with
    PPO-UE's gate; arguments as :class:`PPOUETrainer`."""


TRAINERS = {"ppo": PPOUETrainer, "a2c": A2CUETrainer, "reinforce": ReinforceUETrainer}


def _built(part):
    """An object, or the object a Hydra partial (or any zero-argument factory) builds."""
    return part if isinstance(part, torch.nn.Module) else part()


def make_ue_trainer(
    algorithm: str,
    *,
    uncertainty: float,
    eps: float = 1e-8,
    window: int = 1,
    actor_network,
    critic_network,
    collector: Callable[..., Any],
    loss_module: Callable[..., Any],
    optimizer: Callable[..., Any],
    total_frames: int | None = None,
    **kwargs,
):
    """Builds a PPO-UE trainer with every object shared where it must be.

    The actor and critic are built once (each is a module or a factory such as a Hydra
    partial); the gate wraps that actor, the scheduler schedules that gate, the collector
    (a partial of a *synchronous* collector class, without ``policy``) gets the gate as
    policy and the scheduler as ``postproc``, the loss (a partial) gets the same actor and
    critic, and the optimiser (a partial) the loss's parameters.

    Args:
        algorithm: ``"ppo"``, ``"a2c"`` or ``"reinforce"``.

    Keyword Args:
        uncertainty: U, the ratio uncertainty level (1.0 is plain PPO).
        eps: the ratio's denominator floor.
        window: batches τ is ranked over (``ThresholdScheduler``'s ``window``; 1: the paper's).
        actor_network, critic_network: the models, or factories of them.
        collector, loss_module, optimizer: partials, completed here.
        total_frames: defaults to the collector's.
        **kwargs: passed on to the trainer class (``num_epochs``, ``logger``, ``clip_norm``,
            ``save_trainer_file``, ...).
    """
    if algorithm not in TRAINERS:
        raise ValueError(f"algorithm must be one of {', '.join(TRAINERS)}; got {algorithm!r}.")
    kwargs.pop("create_env_fn", None)  # the collector partial carries its env
    hooks = kwargs.pop("hooks", None) or []
    for name in [k for k in kwargs if k.endswith("_key")]:
        if isinstance(kwargs[name], (list, ListConfig)):  # a nested key, as YAML writes it
            kwargs[name] = tuple(kwargs[name])
    if kwargs.get("optim_steps_per_batch") is None:
        kwargs["optim_steps_per_batch"] = 1
    # before anything is built: an asynchronous collector class would start its workers first
    check_synchronous(getattr(collector, "func", collector), getattr(collector, "keywords", {}))
    actor, critic = _built(actor_network), _built(critic_network)
    gate = UncertaintyGate(actor, eps=eps)
    scheduler = ThresholdScheduler(gate, uncertainty=uncertainty, window=window)
    # one process shares the gate itself (nothing to send); workers hold copies in shared memory
    single = getattr(collector, "func", None) is Collector
    scheme = NoWeightSyncScheme() if single else SharedMemWeightSyncScheme()
    collector = collector(policy=gate, postproc=scheduler, weight_sync_schemes={"policy": scheme})
    loss = loss_module(actor_network=actor, critic_network=critic)
    optim = optimizer(params=loss.parameters())
    trainer = TRAINERS[algorithm](
        gate=gate,
        scheduler=scheduler,
        collector=collector,
        loss_module=loss,
        optimizer=optim,
        total_frames=total_frames if total_frames is not None else collector.total_frames,
        **kwargs,
    )
    for hook in hooks:
        hook.register(trainer)
    return trainer


def make_ppo_ue_trainer(**kwargs):
    """``make_ue_trainer("ppo", ...)``: the ``_target_`` of the ``trainer=ppo_ue`` config."""
    return make_ue_trainer("ppo", **kwargs)


def make_a2c_ue_trainer(**kwargs):
    """``make_ue_trainer("a2c", ...)``: the ``_target_`` of the ``trainer=a2c_ue`` config."""
    return make_ue_trainer("a2c", **kwargs)


def make_reinforce_ue_trainer(**kwargs):
    """``make_ue_trainer("reinforce", ...)``: the ``_target_`` of ``trainer=reinforce_ue``."""
    return make_ue_trainer("reinforce", **kwargs)


@dataclass
class PPOUETrainerConfig(PPOTrainerConfig):
    """TorchRL's ``PPOTrainerConfig`` with PPO-UE's numbers; built by
    :func:`make_ppo_ue_trainer`."""

    uncertainty: float = 0.96
    eps: float = 1e-8
    window: int = 1
    _target_: str = "torchrl_ue.trainers.make_ppo_ue_trainer"


@dataclass
class A2CUETrainerConfig(A2CTrainerConfig):
    """TorchRL's ``A2CTrainerConfig`` with PPO-UE's numbers."""

    uncertainty: float = 0.96
    eps: float = 1e-8
    window: int = 1
    _target_: str = "torchrl_ue.trainers.make_a2c_ue_trainer"


@dataclass
class ReinforceUETrainerConfig(ReinforceTrainerConfig):
    """TorchRL's ``ReinforceTrainerConfig`` with PPO-UE's numbers."""

    uncertainty: float = 0.96
    eps: float = 1e-8
    window: int = 1
    _target_: str = "torchrl_ue.trainers.make_reinforce_ue_trainer"


CONFIGS = {
    "ppo_ue": PPOUETrainerConfig,
    "a2c_ue": A2CUETrainerConfig,
    "reinforce_ue": ReinforceUETrainerConfig,
}
for _name, _node in CONFIGS.items():
    ConfigStore.instance().store(group="trainer", name=_name, node=_node)
