"""The critic's epochs of a PPO update in a second process, beside the actor's.

In ``ClipPPOLoss`` the actor and the critic share no parameter: the clipped objective moves the
actor, the value loss the critic, each is clipped on its own (the recipe clips per network) and
Adam is per parameter. So the update's epochs can run as two independent streams. In one
process, one after the other at two intra-op threads, the second core idles through the small
per-epoch ops; :class:`CriticProcess` runs the critic's epochs in a second process at one
thread while the trainer runs the actor's at one: the same arithmetic as the sequential update
at one thread (``tests/test_critic_process.py`` compares the parameters bit for bit), in about
three quarters of the time of the sequential update at two threads (``benchmarks/update.py
--threads 2 --fused --critic-process``: 213 -> 162 ms; `docs/performance.md`).

The process builds its own actor, critic and loss from the run's config (as the evaluation
workers do), gets the critic's state (weights and normaliser statistics) and the batch's
observations and value targets with each update, and sends the critic's weights back; its Adam
state stays there (:meth:`CriticProcess.optimizer_state` for checkpoints). It ends when the
trainer closes it or is gone.
"""

from __future__ import annotations

import contextlib
import io
import multiprocessing
import traceback

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from epochs import minibatches
from lean_optim import adam_step, clip_grad_norm_, zero_grad
from torchrl_ue.activations import set_tanh_kernel, tanh_kernel

CRITIC_LOSSES = ("clip_ppo",)


def unsupported(cfg: DictConfig) -> str:
    """Why the critic's epochs cannot run in their own process with this config ('' if they can).

    They can where the loss's critic term is separate from its actor terms: ``loss=clip_ppo``
    with a positive ``critic_coeff`` (the KL-penalty loss keeps an adaptive coefficient, A2C and
    REINFORCE are left sequential).
    """
    if cfg.loss.name not in CRITIC_LOSSES:
        return f"loss.name={cfg.loss.name} (only {', '.join(CRITIC_LOSSES)})"
    if not float(cfg.loss.get("critic_coeff", 0.0)) > 0:
        return "loss.critic_coeff=0 (no critic term)"
    return ""


def wanted(cfg: DictConfig) -> bool:
    """``optim.critic_process``: true, false, or auto (where supported and threads.train >= 2)."""
    setting = cfg.optim.critic_process
    if setting == "auto":
        return not unsupported(cfg) and int(cfg.threads.train) >= 2
    return bool(setting)


def _to_numpy(state: dict) -> dict:
    return {k: v.detach().cpu().numpy().copy() for k, v in state.items()}


def _build(config: dict, fused: bool):
    """The process's loss (for ``loss_critic``) and critic, built from the run's config."""
    from factories import make_loss, make_models

    cfg = OmegaConf.create(config)
    cfg.loss.fused = fused  # as the trainer's loss resolved it (no second "auto" message)
    actor, critic, _ = make_models(cfg)
    loss = make_loss(cfg.loss, actor, critic)
    loss.log_explained_variance = False  # loss_critic's third output, never read here
    return loss, critic


def _critic_loss_and_gradients(loss_module, batch) -> torch.Tensor:
    """``loss_critic(batch)[0].mean()``, detached, its gradients in the critic's ``.grad``
    (:meth:`~torchrl_ue.FusedClipPPOLoss.critic_forward_backward` without autograd's graph
    where the loss has it)."""
    fused = getattr(loss_module, "critic_forward_backward", None)
    if fused is not None:
        return fused(batch)
    loss = loss_module.loss_critic(batch)[0].mean()
    loss.backward()
    return loss.detach()


def critic_epochs(loss_module, critic, optim, batch, orders, minibatch_size, max_grad_norm):
    """The critic's share of the recipe's epochs: ``loss_critic`` (mean-reduced, as
    ``ClipPPOLoss.forward`` has it), backward, clip, Adam step, per minibatch of each epoch's
    ``order``. Returns the loss of every step as floats; stops at a non-finite one, before its
    step, and returns it last."""
    params = list(critic.parameters())
    values: list[float] = []
    for order in orders:
        for mb in minibatches(batch, minibatch_size, order):
            zero_grad(optim)
            values.append(_critic_loss_and_gradients(loss_module, mb).item())
            if not np.isfinite(values[-1]):
                return values
            clip_grad_norm_(params, max_grad_norm)
            adam_step(optim)
    return values


def _serve(conn, config: dict, fused: bool, kernel: str) -> None:
    """The process's loop: one request at a time until ``None`` or the trainer is gone."""
    torch.set_num_threads(1)
    set_tanh_kernel(kernel)  # the trainer's FastTanh kernel, not one measured again here
    loss_module, critic = _build(config, fused)
    keys = (critic.in_keys[0], loss_module.tensor_keys.value_target)
    optim = torch.optim.Adam(
        critic.parameters(), lr=config["optim"]["lr"], eps=config["optim"]["adam_eps"], fused=True
    )
    settings = (int(config["optim"]["minibatch_size"]), float(config["optim"]["max_grad_norm"]))
    conn.send(("ready",))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):  # the trainer is gone
            return
        if request is None:
            return
        kind, *args = request
        try:
            if kind == "update":
                state, columns, orders, lr = args
                critic.load_state_dict({k: torch.from_numpy(v) for k, v in state.items()})
                for group in optim.param_groups:
                    group["lr"] = lr
                batch = TensorDict(
                    {k: torch.from_numpy(v) for k, v in zip(keys, columns, strict=True)},
                    batch_size=[len(columns[0])],
                )
                orders = [None if o is None else torch.from_numpy(o) for o in orders]
                values = critic_epochs(loss_module, critic, optim, batch, orders, *settings)
                reply = ("done", values, _to_numpy(dict(critic.named_parameters())))
            elif kind == "get_optim":
                buffer = io.BytesIO()
                torch.save(optim.state_dict(), buffer)
                reply = ("optim", buffer.getvalue())
            elif kind == "set_optim":
                optim.load_state_dict(torch.load(io.BytesIO(args[0]), weights_only=False))
                reply = ("ok",)
            else:
                raise ValueError(f"unknown request {kind!r}")
        except Exception:  # noqa: BLE001 - sent to the trainer, which raises it
            reply = ("error", traceback.format_exc())
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):  # the trainer is gone
            return


@contextlib.contextmanager
def _default_start_method_spawn():
    """A spawned child's bootstrap sets the parent's default start method; in a joblib (loky)
    launcher worker that is "loky", which a fresh interpreter does not know: spawn meanwhile."""
    method = multiprocessing.get_start_method(allow_none=True)
    if method in (None, "spawn", "fork", "forkserver"):
        yield
        return
    multiprocessing.set_start_method("spawn", force=True)
    try:
        yield
    finally:
        multiprocessing.set_start_method(method, force=True)


class CriticProcessError(RuntimeError):
    """The critic process failed or ended."""


class CriticProcess:
    """The critic's epochs of each update in a second process.

    Args:
        cfg: the run's config (env, policy, critic, loss and optim groups are read).
        critic: the trainer's critic; :meth:`wait` writes the process's weights into it.
        fused: whether the trainer's loss is :class:`~torchrl_ue.FusedClipPPOLoss`.

    Per update: :meth:`start` with the batch (after GAE) and the epochs' orders, then the
    actor's epochs in the trainer, then :meth:`wait` for the critic's losses. :meth:`close`
    ends the process.
    """

    def __init__(self, cfg: DictConfig, critic, *, fused: bool) -> None:
        self.critic = critic
        self._busy = False
        config = OmegaConf.to_container(cfg, resolve=True)
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        # started now: its imports and models overlap the first collection
        self._process = context.Process(
            target=_serve,
            args=(child, config, fused, tanh_kernel()),
            daemon=True,
            name="critic-epochs",
        )
        with _default_start_method_spawn():
            self._process.start()
        child.close()  # so that a dead process reads as EOF here
        self._ready = False

    def _receive(self, expected: str):
        try:
            reply = self._conn.recv()
        except (EOFError, OSError):
            self._process.join(timeout=5)
            raise CriticProcessError(
                f"the critic process ended unexpectedly (exit code {self._process.exitcode})"
            ) from None
        if reply[0] == "error":
            raise CriticProcessError(f"the critic process failed:\n{reply[1]}")
        if reply[0] != expected:
            raise CriticProcessError(f"the critic process answered {reply[0]!r}, not {expected!r}")
        return reply[1:]

    def wait_ready(self) -> None:
        """Blocks until the process has built its models (its start-up: imports, the models);
        raises :class:`CriticProcessError` if it died on the way."""
        if not self._ready:
            self._receive("ready")
            self._ready = True

    def _request(self, *request) -> None:
        self.wait_ready()
        self._conn.send(request)

    def start(self, batch, orders, *, lr: float, value_key="value_target") -> None:
        """Sends the critic's state and the batch; the process starts its epochs."""
        obs_key = self.critic.in_keys[0]
        columns = [batch.get(obs_key), batch.get(value_key)]
        state = _to_numpy(self.critic.state_dict())
        self._request(
            "update",
            state,
            [c.detach().numpy() for c in columns],
            [None if o is None else o.numpy() for o in orders],
            float(lr),
        )
        self._busy = True

    @torch.no_grad()
    def wait(self) -> list[float]:
        """The critic loss of every step; the process's weights are now the critic's."""
        values, params = self._receive("done")
        self._busy = False
        for name, p in self.critic.named_parameters():
            p.copy_(torch.from_numpy(params[name]))
        return values

    def optimizer_state(self) -> bytes:
        """The process's Adam state (``torch.save`` bytes), for a checkpoint."""
        self._request("get_optim")
        return self._receive("optim")[0]

    def load_optimizer_state(self, state: bytes) -> None:
        self._request("set_optim", state)
        self._receive("ok")

    def close(self) -> None:
        if self._process.is_alive():
            try:
                if self._busy:  # a run stopped mid-update: let the process finish its reply
                    self._conn.poll(30)
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=5)
        self._conn.close()
