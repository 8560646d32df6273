"""A :class:`~torchrl.objectives.ClipPPOLoss` whose forward and backward are written out by hand.

On a CPU, a full-batch PPO epoch of two 64 x 64 MLPs is a few dozen small GEMMs; the rest of
``ClipPPOLoss`` (TensorDict plumbing, the distribution object, autograd's graph of ~150 small
ops) costs as much again. :class:`FusedClipPPOLoss` computes the same loss and the same
gradients from the same parameters as one forward pass and one hand-derived backward pass
(`benchmarks/update.py`, `docs/performance.md` for the measured gain).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.modules import IndependentNormal
from torchrl.objectives import ClipPPOLoss

from torchrl_ue.activations import FastTanh, tanh_kernel
from torchrl_ue.scale import AnnealedNormalScale

__all__ = ["FusedClipPPOLoss"]

_ACTIVATIONS = {nn.Tanh: "tanh", FastTanh: "fast_tanh", nn.ReLU: "relu"}
# ClipPPOLoss's statistics of the importance weights (FusedClipPPOLoss(log_importance_stats=False)
# leaves them out)
_IMPORTANCE_STATS = ("ESS", "max_ratio", "mean_ratio")
_SCALAR = torch.Size([])
# ClipPPOLoss options the fused pass does not implement (each is off when falsy)
_UNSUPPORTED = (
    "clip_value",
    "delay_actor",
    "max_importance_ratio",
    "advantage_norm",
    "normalize_advantage_exclude_dims",
    "functional",
)


class _MLP:
    """The leaves of ``Sequential(*parameter-free preprocessing, Linear, act, ..., Linear)``."""

    def __init__(self, module: nn.Module, what: str, *, tail: type | None = None) -> None:
        leaves = _leaves(module)
        self.tail = leaves.pop() if tail is not None and leaves else None
        if tail is not None and not isinstance(self.tail, tail):
            raise ValueError(
                f"FusedClipPPOLoss: the {what} must end in {tail.__name__}, "
                f"got {type(self.tail).__name__}."
            )
        first = next((i for i, m in enumerate(leaves) if isinstance(m, nn.Linear)), None)
        if first is None:
            raise ValueError(f"FusedClipPPOLoss: the {what} has no nn.Linear layer.")
        self.pre = leaves[:first]
        for m in self.pre:
            if any(True for _ in m.parameters()):
                raise ValueError(
                    f"FusedClipPPOLoss: {type(m).__name__} before the {what}'s first layer "
                    "has parameters; only parameter-free preprocessing (e.g. observation "
                    "normalisation) is supported."
                )
        body = leaves[first:]
        self.linears = body[0::2]
        acts = body[1::2]
        if len(self.linears) != len(acts) + 1 or not all(
            isinstance(m, nn.Linear) and m.bias is not None for m in self.linears
        ):
            raise ValueError(
                f"FusedClipPPOLoss: the {what} must alternate nn.Linear (with bias) and an "
                f"activation; got {[type(m).__name__ for m in body]}."
            )
        kinds = {_ACTIVATIONS.get(type(m)) for m in acts}
        if None in kinds or len(kinds) > 1:
            raise ValueError(
                f"FusedClipPPOLoss: the {what}'s activations must all be one of "
                f"{', '.join(c.__name__ for c in _ACTIVATIONS)}; got "
                f"{sorted({type(m).__name__ for m in acts})}."
            )
        self.activation = kinds.pop() if kinds else "tanh"
        self.params = [p for m in self.linears for p in (m.weight, m.bias)]

    def preprocess(self, x: torch.Tensor) -> torch.Tensor:
        for m in self.pre:
            x = m(x)
        return x


def _leaves(module: nn.Module) -> list[nn.Module]:
    if isinstance(module, nn.Sequential):
        return [leaf for m in module for leaf in _leaves(m)]
    return [module]


def _buffers(*modules: nn.Module) -> list[torch.Tensor]:
    return list({id(b): b for m in modules for b in m.buffers()}.values())


def _loss_sum(terms: TensorDictBase) -> torch.Tensor:
    losses = [v for k, v in terms.items() if k.startswith("loss_")]
    return sum(losses[1:], losses[0])


def _accumulate(params: Sequence[torch.Tensor], grads: Sequence[torch.Tensor]) -> None:
    """What autograd's accumulation does with a fresh gradient: taken as ``.grad`` where
    there is none, added in place otherwise."""
    for p, g in zip(params, grads, strict=True):
        if not p.requires_grad:
            continue
        if p.grad is None:
            p.grad = g
        else:
            p.grad.add_(g)


# ----------------------------------------------------------------------------- the kernels
def _mlp_forward(x: torch.Tensor, params: Sequence[torch.Tensor], activation: str):
    """Hidden activations and output of the MLP; each hidden layer is one GEMM and one
    in-place activation."""
    hidden = []
    h = x
    last = len(params) // 2 - 1
    for i in range(last):
        w, b = params[2 * i], params[2 * i + 1]
        if activation == "fast_tanh" and tanh_kernel() == "sigmoid":
            # tanh(z) = 2 sigmoid(2z) - 1, the 2 folded into the GEMM
            h = torch.addmm(b, h, w.t(), beta=2, alpha=2).sigmoid_().mul_(2).sub_(1)
        elif activation != "relu":
            h = torch.addmm(b, h, w.t()).tanh_()
        else:
            h = torch.addmm(b, h, w.t()).relu_()
        hidden.append(h)
    out = torch.addmm(params[-1], h, params[-2].t())
    return hidden, out


def _mlp_backward(x, hidden, grad_out, params, activation: str) -> list[torch.Tensor]:
    """Gradients of ``sum(grad_out * mlp(x))`` for ``params`` (W1, b1, ..., Wn, bn)."""
    grads: list[torch.Tensor] = []
    g = grad_out
    for i in range(len(params) // 2 - 1, -1, -1):
        inp = hidden[i - 1] if i > 0 else x
        grads += [g.sum(0), g.t() @ inp]  # db, dW (reversed below)
        if i > 0:
            g = g @ params[2 * i]
            h = hidden[i - 1]
            g = torch.ops.aten.tanh_backward(g, h) if activation != "relu" else g.mul_(h > 0)
    return grads[::-1]


class _ActorInputs(NamedTuple):
    x: torch.Tensor  # actor input after the parameter-free preprocessing, (N, obs)
    action: torch.Tensor  # (N, act)
    prev_log_prob: torch.Tensor  # (N,)
    advantage: torch.Tensor  # standardised if normalize_advantage, (N,)
    inv_var: torch.Tensor  # 1 / scale^2, (N, act)
    # sum(log scale) + act/2 log(2 pi), so that log_prob = -sum((a - loc)^2 inv_var) / 2 - this
    log_norm: torch.Tensor
    entropy: torch.Tensor  # of the Normal, (N,)


class _CriticInputs(NamedTuple):
    x: torch.Tensor  # critic input after the parameter-free preprocessing, (N, obs)
    target: torch.Tensor  # value target, (N,)


class _FusedGradients(torch.autograd.Function):
    """Hands autograd gradients computed in the forward pass: each loss's part of the
    gradients (in the order of ``params``) times that loss's upstream gradient."""

    # ctx-in-forward style: with setup_context, apply() binds arguments through
    # inspect.signature on every call (torchrl_ue.activations)
    @staticmethod
    def forward(ctx, parts: tuple, *params: torch.Tensor):
        ctx.grads = [grads for _, grads in parts]
        return tuple(loss for loss, _ in parts)

    @staticmethod
    def backward(ctx, *upstream: torch.Tensor):
        grads = ctx.grads
        ctx.grads = None  # the engine's references only: AccumulateGrad then takes, not copies
        out = []
        for part, grad in zip(grads, upstream, strict=True):
            scale = float(grad)
            out += part if scale == 1.0 else [g * scale for g in part]
        return (None, *out)


class _CriticPass(torch.autograd.Function):
    """critic_coeff times the value loss per element, and the residual; the backward pass
    takes any upstream gradient (``loss_critic`` returns the loss unreduced)."""

    @staticmethod
    def forward(ctx, loss_module, inputs: _CriticInputs, *params: torch.Tensor):
        critic = loss_module._critic
        hidden, value = _mlp_forward(inputs.x, params, critic.activation)
        residual = value.reshape(-1) - inputs.target
        ctx.saved = (loss_module, inputs.x, hidden, residual)
        ctx.mark_non_differentiable(residual)
        return loss_module._value_loss(residual).mul_(loss_module._critic_coeff()), residual

    @staticmethod
    def backward(ctx, upstream: torch.Tensor, _):
        loss_module, x, hidden, residual = ctx.saved
        ctx.saved = None
        critic = loss_module._critic
        d_value = loss_module._value_grad(residual, upstream)
        grads = _mlp_backward(x, hidden, d_value.unsqueeze(-1), critic.params, critic.activation)
        return (None, None, *grads)


# ----------------------------------------------------------------------------- the loss
class FusedClipPPOLoss(ClipPPOLoss):
    r""":class:`~torchrl.objectives.ClipPPOLoss` for a Gaussian MLP actor and an MLP critic, with
    forward and backward written out by hand.

    Same constructor, same input keys, same output keys and values (within float32 rounding:
    tested against ``ClipPPOLoss``, loss terms and gradients, in ``tests/test_fused_loss.py``),
    same ``state_dict`` as ``ClipPPOLoss``; ``loss.backward()`` fills the parameters' ``.grad``
    as usual. Instead of autograd's graph it runs each network once forward and once backward
    as plain GEMMs and in-place elementwise ops: the gradient of the clipped surrogate with
    respect to the action mean is :math:`-\frac{1}{N} r \hat A \, \mathbb{1}[r \hat A \le
    \operatorname{clip}(r) \hat A] \, (a - \mu) / \sigma^2`, back-propagated through the MLP.

    Supported models (checked at construction, ``ValueError`` otherwise):

    - actor: a :class:`~torchrl.modules.ProbabilisticActor` with an
      :class:`~torchrl.modules.IndependentNormal` over ``TensorDictModule(Sequential(*pre,
      MLP, AnnealedNormalScale), in_keys=[obs], out_keys=["loc", "scale"])``;
    - critic: a ``ValueOperator(Sequential(*pre, MLP), in_keys=[obs])``;
    - ``pre``: parameter-free modules (observation normalisation); the MLPs alternate
      ``nn.Linear`` and one of ``nn.Tanh``, :class:`~torchrl_ue.FastTanh`, ``nn.ReLU``;
      actor and critic share no parameters.

    One option of its own: ``log_importance_stats=False`` leaves out ``ESS``, ``max_ratio``
    and ``mean_ratio`` (statistics of the importance weights computed in every call, ~0.1 ms
    of a ~1.9 ms full-batch epoch on one CPU thread, `docs/performance.md`), for a training
    loop that never reads them; the losses, their gradients and the other statistics are
    unchanged. The default keeps every output of ``ClipPPOLoss``.

    Not supported: a learned std, ``clip_value``, ``delay_actor``, ``max_importance_ratio``,
    ``advantage_norm``, a reduction other than ``"mean"``, critic losses other than ``"l2"`` and
    ``"smooth_l1"``. A batch without an ``advantage`` entry, or with a ``shifted_valid`` mask, is
    passed to ``ClipPPOLoss.forward`` unchanged.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torch import nn
        >>> from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
        >>> from torchrl_ue import AnnealedNormalScale, FusedClipPPOLoss
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(
        ...         nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 2),
        ...                       AnnealedNormalScale(1000)),
        ...         in_keys=["observation"], out_keys=["loc", "scale"]),
        ...     in_keys=["loc", "scale"], distribution_class=IndependentNormal,
        ...     return_log_prob=True)
        >>> critic = ValueOperator(nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 1)),
        ...                        in_keys=["observation"])
        >>> loss = FusedClipPPOLoss(actor, critic, entropy_bonus=False, critic_coeff=0.5,
        ...                         loss_critic_type="l2", normalize_advantage=True)
        >>> batch = actor(TensorDict({"observation": torch.randn(16, 3)}, [16]))
        >>> batch["advantage"] = torch.randn(16, 1)
        >>> batch["value_target"] = torch.randn(16, 1)
        >>> out = loss(batch)
        >>> (out["loss_objective"] + out["loss_critic"]).backward()
        >>> sorted(out.keys())[:4]
        ['ESS', 'clip_fraction', 'explained_variance', 'kl_approx']
    """

    def __init__(
        self, actor_network, critic_network, *, log_importance_stats: bool = True, **kwargs
    ) -> None:
        for name in _UNSUPPORTED:
            if kwargs.get(name):
                raise ValueError(f"FusedClipPPOLoss does not support {name}={kwargs[name]!r}.")
        kwargs["functional"] = False  # the fused pass reads the modules' own parameters
        self.log_importance_stats = bool(log_importance_stats)  # read by out_keys
        super().__init__(actor_network, critic_network, **kwargs)
        if self.critic_network is None:
            raise ValueError("FusedClipPPOLoss needs a critic_network.")
        if self.reduction != "mean":
            raise ValueError(f"FusedClipPPOLoss supports reduction='mean', got {self.reduction!r}.")
        if self.loss_critic_type not in ("l2", "smooth_l1"):
            raise ValueError(
                "FusedClipPPOLoss supports loss_critic_type 'l2' and 'smooth_l1', got "
                f"{self.loss_critic_type!r}."
            )
        if self.entropy_bonus and not isinstance(self.entropy_coeff, torch.Tensor):
            raise ValueError("FusedClipPPOLoss supports one float entropy_coeff.")
        head, dist_module = self.actor_network.module[0], self.actor_network.module[-1]
        if (
            dist_module.distribution_class is not IndependentNormal
            or dist_module.distribution_kwargs
        ):
            raise ValueError(
                "FusedClipPPOLoss needs an IndependentNormal actor with default arguments, got "
                f"{dist_module.distribution_class.__name__}({dist_module.distribution_kwargs})."
            )
        if len(head.in_keys) != 1 or list(head.out_keys) != ["loc", "scale"]:
            raise ValueError(
                "FusedClipPPOLoss needs an actor module with one input key and out_keys "
                f"['loc', 'scale'], got {head.in_keys} -> {head.out_keys}."
            )
        if len(self.critic_network.in_keys) != 1:
            raise ValueError("FusedClipPPOLoss needs a critic with one input key.")
        self._actor = _MLP(head.module, "actor", tail=AnnealedNormalScale)
        self._critic = _MLP(self.critic_network.module, "critic")
        if {id(p) for p in self._actor.params} & {id(p) for p in self._critic.params}:
            raise ValueError("FusedClipPPOLoss needs actor and critic without shared parameters.")
        self._actor_key, self._critic_key = head.in_keys[0], self.critic_network.in_keys[0]
        # what the prepared inputs depend on besides the batch: the normalisers' statistics
        # and the annealed scale, all buffers updated in place
        self._actor_state = _buffers(*self._actor.pre, self._actor.tail)
        self._critic_state = _buffers(*self._critic.pre)
        self._cache: dict[str, tuple] = {}

    @property
    def out_keys(self):
        keys = super().out_keys
        if self.log_importance_stats:
            return keys
        return [k for k in keys if k not in _IMPORTANCE_STATS]

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._falls_back(tensordict):
            return super().forward(tensordict)
        out, parts = self._terms(tensordict, torch.is_grad_enabled())
        # the losses with gradients carry them into autograd (a frozen network's loss is a value)
        live = [(key, loss, grads, params) for key, loss, grads, params in parts if grads]
        if live:
            losses = _FusedGradients.apply(
                tuple((loss, grads) for _, loss, grads, _ in live),
                *(p for *_, params in live for p in params),
            )
            out.update(zip((key for key, *_ in live), losses, strict=True))
        return TensorDict._new_unsafe(out, batch_size=_SCALAR)  # any entry fits [], no checks

    def forward_backward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``forward`` and the backward pass of the sum of its ``loss_*`` terms in one call,
        without autograd's graph: returns forward's terms, detached, and adds the sum's
        gradients to the parameters' ``.grad`` (setting it where it is ``None``), the same
        gradients, bit for bit, as ``sum(loss terms).backward()`` after ``forward``.

        For a training loop's epochs: autograd's bookkeeping around the hand-written backward
        pass (the graph node, ``backward()``, the accumulation) costs ~0.25 ms of a ~1.6 ms
        full-batch epoch on one CPU thread (`docs/performance.md`). Parameters that do not
        require grad get none; a batch that :meth:`forward` hands to ``ClipPPOLoss`` goes
        through autograd.
        """
        if self._falls_back(tensordict):
            out = self(tensordict)
            _loss_sum(out).backward()
            return out.detach()
        out, parts = self._terms(tensordict, True)
        for _, _, grads, params in parts:
            if grads:
                _accumulate(params, grads)
        return TensorDict._new_unsafe(out, batch_size=_SCALAR)  # any entry fits [], no checks

    def critic_forward_backward(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``loss_critic(tensordict)[0].mean()`` (``critic_coeff`` times the value loss, as
        :meth:`forward`'s ``loss_critic``) and its backward pass in one call, without
        autograd's graph: returns the loss, detached, and adds its gradients to the critic's
        ``.grad`` (bit for bit those of ``.backward()``). For a loop that trains the critic
        on its own (the recipe's critic process)."""
        if tensordict.get(self.tensor_keys.value_target, None) is None:
            loss = self.loss_critic(tensordict)[0].mean()
            loss.backward()
            return loss.detach()
        inputs = self._critic_inputs(tensordict)
        loss, _, grads = self._critic_kernel(inputs, self._wants_grad(self._critic))
        if grads is not None:
            _accumulate(self._critic.params, grads)
        return loss

    def _falls_back(self, tensordict: TensorDictBase) -> bool:
        """Whether the batch goes to ``ClipPPOLoss.forward`` (no advantage, a ``shifted_valid``
        mask)."""
        return (
            tensordict.get(self.tensor_keys.advantage, None) is None
            or "shifted_valid" in tensordict.keys()
        )

    def _terms(self, tensordict: TensorDictBase, grad: bool):
        """forward's outputs (the losses not yet attached to autograd) and, per loss, ``(key,
        loss, gradients or None, parameters)``: the actor's objective, then the critic's loss."""
        inputs = self._actor_inputs(tensordict)
        objective, stats, grads = self._actor_kernel(inputs, grad and self._wants_grad(self._actor))
        log_weight = stats.pop("_log_weight")
        if self.log_importance_stats:
            # ESS over dim 0 of the batch as given, as ClipPPOLoss has it: (sum w)^2 / sum w^2
            # with w shifted by the max (ClipPPOLoss's logsumexp form, 5x cheaper)
            log_weight = log_weight.reshape(tensordict.shape)
            w = (log_weight - log_weight.max(0).values).exp_()
            stats["ESS"] = w.sum(0).square_().div_(w.square().sum(0)).div_(len(log_weight))
        parts = [("loss_objective", objective, grads, self._actor.params)]
        out = {"loss_objective": objective, **stats}
        if (
            self._has_critic
        ):  # critic_coeff 0 or None: the value loss is left out, as in ClipPPOLoss
            critic_loss, explained, critic_grads = self._critic_loss(
                tensordict, grad and self._wants_grad(self._critic)
            )
            if explained is not None:
                out["explained_variance"] = explained
            parts.append(("loss_critic", critic_loss, critic_grads, self._critic.params))
            out["loss_critic"] = critic_loss
        return out, parts

    def loss_critic(self, tensordict: TensorDictBase) -> tuple:
        """The critic loss alone, as ``ClipPPOLoss.loss_critic`` returns it: ``(critic_coeff *
        loss per element, None, explained variance or None)``, differentiable in the critic's
        parameters only (``forward`` reduces it with the mean)."""
        if tensordict.get(self.tensor_keys.value_target, None) is None:
            return super().loss_critic(tensordict)
        inputs = self._critic_inputs(tensordict)
        loss, residual = _CriticPass.apply(self, inputs, *self._critic.params)
        return (
            loss.reshape(*tensordict.shape, 1),
            None,
            self._explained_variance(residual.detach(), inputs.target, tensordict.shape),
        )

    @staticmethod
    def _wants_grad(net: _MLP) -> bool:
        return any(p.requires_grad for p in net.params)

    def _critic_loss(self, tensordict: TensorDictBase, grad: bool):
        """(critic_coeff * loss, explained variance or None, gradients or None)."""
        inputs = self._critic_inputs(tensordict)
        loss, residual, grads = self._critic_kernel(inputs, grad)
        return loss, self._explained_variance(residual, inputs.target, tensordict.shape), grads

    def _explained_variance(self, residual, target, shape):
        """Over dim 0 of the batch as given, as ClipPPOLoss has it; None if not logged."""
        if not self.log_explained_variance:
            return None
        residual, target = residual.reshape(*shape, 1), target.reshape(*shape, 1)
        eps = torch.finfo(target.dtype).eps
        return 1.0 - torch.var(residual, correction=0, dim=0) / (
            torch.var(target, correction=0, dim=0) + eps
        )

    def _critic_coeff(self) -> float:
        return float(self.critic_coeff) if self._has_critic else 1.0

    def _value_loss(self, residual: torch.Tensor) -> torch.Tensor:
        """The distance per element (l2: squared residual; smooth l1 with beta 1)."""
        if self.loss_critic_type == "l2":
            return residual.square()
        r = residual.abs()
        return torch.where(r < 1.0, 0.5 * r * r, r - 0.5)

    def _value_grad(self, residual: torch.Tensor, upstream) -> torch.Tensor:
        """d (upstream * critic_coeff * distance) / d value, per element."""
        if self.loss_critic_type == "l2":
            return residual.mul(2.0 * self._critic_coeff()).mul_(upstream)
        return residual.clamp(-1.0, 1.0).mul_(self._critic_coeff()).mul_(upstream)

    # The inputs below are computed once per batch and reused by the epochs of a full-batch
    # update: the same object again for the same batch while no tensor it was computed from,
    # parameter-free modules' buffers included, was replaced or modified in place.
    def _cached(self, slot: str, sources: list, build):
        stamp = [(t, t._version) for t in sources]
        cached = self._cache.get(slot)
        if cached is not None and all(
            a is b and va == vb for (a, va), (b, vb) in zip(cached[0], stamp, strict=True)
        ):
            return cached[1]
        with torch.no_grad():
            inputs = build(*sources)
        self._cache[slot] = (stamp, inputs)
        return inputs

    def _actor_inputs(self, tensordict: TensorDictBase) -> _ActorInputs:
        keys = self.tensor_keys
        names = (self._actor_key, keys.action, keys.sample_log_prob, keys.advantage)
        sources = [tensordict.get(k) for k in names] + self._actor_state

        def build(obs, action, prev_log_prob, advantage, *_):
            x = self._actor.preprocess(obs.reshape(-1, obs.shape[-1]))
            action = action.reshape(-1, action.shape[-1])
            advantage = advantage.reshape(-1)
            if self.normalize_advantage and advantage.numel() > 1:
                resolution = torch.finfo(torch.float).resolution  # ClipPPOLoss's _standardize
                advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(resolution)
            _, scale = self._actor.tail(action)  # state-independent: any input of loc's shape
            scale = scale.to(action.dtype)
            log_scale = scale.log().sum(-1)
            half_dim = 0.5 * action.shape[-1]
            return _ActorInputs(
                x,
                action,
                prev_log_prob.reshape(-1),
                advantage,
                scale.reciprocal().square_(),
                log_scale + half_dim * math.log(2 * math.pi),
                log_scale + half_dim * (1 + math.log(2 * math.pi)),
            )

        return self._cached("actor", sources, build)

    def _critic_inputs(self, tensordict: TensorDictBase) -> _CriticInputs:
        names = (self._critic_key, self.tensor_keys.value_target)
        sources = [tensordict.get(k) for k in names] + self._critic_state

        def build(obs, target, *_):
            x = self._critic.preprocess(obs.reshape(-1, obs.shape[-1]))
            return _CriticInputs(x, target.reshape(-1))

        return self._cached("critic", sources, build)

    def _actor_kernel(self, inputs: _ActorInputs, grad: bool):
        """The clipped objective, logged statistics and (if ``grad``) the actor's gradients,
        without autograd."""
        x, action, prev_log_prob, advantage, inv_var, log_norm, entropy = inputs
        low, high = (float(b) for b in self._clip_bounds)
        actor = self._actor
        with torch.no_grad():
            n = x.shape[0]
            hidden, loc = _mlp_forward(x, actor.params, actor.activation)
            diff = action - loc
            log_prob = (diff * diff).mul_(inv_var).sum(-1).mul_(-0.5).sub_(log_norm)
            log_weight = log_prob - prev_log_prob
            weight = log_weight.exp()
            clipped = log_weight.clamp(low, high)
            gain1 = weight * advantage
            gain2 = clipped.exp().mul_(advantage)
            unclipped = gain1 <= gain2  # where the min takes the unclipped term (ties included)
            objective = -torch.minimum(gain1, gain2).mean()
            stats = {
                "clip_fraction": (clipped != log_weight).to(loc.dtype).mean(),
                "kl_approx": (prev_log_prob - log_prob).mean(),
                "_log_weight": log_weight,
            }
            if self.log_importance_stats:
                stats["max_ratio"], stats["mean_ratio"] = weight.max(), weight.mean()
            if self.entropy_bonus:  # state-independent scale: a constant, no gradient
                stats["entropy"] = entropy.mean()
                stats["loss_entropy"] = -self.entropy_coeff * stats["entropy"]
            if not grad:
                return objective, stats, None
            # d objective / d log_weight, then / d loc (d log_prob / d loc = (a - loc) / var)
            d_log_weight = torch.where(unclipped, gain1, 0.0).mul_(-1.0 / n)
            d_loc = diff.mul_(inv_var).mul_(d_log_weight.unsqueeze(-1))
            grads = _mlp_backward(x, hidden, d_loc, actor.params, actor.activation)
            return objective, stats, grads

    def _critic_kernel(self, inputs: _CriticInputs, grad: bool):
        """critic_coeff times the value loss, the residual and (if ``grad``) the critic's
        gradients, without autograd."""
        x, target = inputs
        critic = self._critic
        with torch.no_grad():
            n = x.shape[0]
            hidden, value = _mlp_forward(x, critic.params, critic.activation)
            value = value.reshape(-1)
            residual = value - target
            # critic_coeff before the mean, as ClipPPOLoss (loss_critic, then the mean) has it
            loss = self._value_loss(residual).mul_(self._critic_coeff()).mean()
            if not grad:
                return loss, residual, None
            d_value = self._value_grad(residual, 1.0 / n)
            grads = _mlp_backward(
                x, hidden, d_value.unsqueeze(-1), critic.params, critic.activation
            )
            return loss, residual, grads
