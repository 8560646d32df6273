"""A collector's policy compiled on the tensors it reads, not on the collector's whole carrier.

TorchRL's ``Collector(compile_policy=...)`` compiles the policy on the TensorDict the collector
carries from step to step. That carrier changes structure after the first step (the env's reset
lacks the policy's outputs, every later step's input carries them), and Dynamo guards on the
number of entries of a TensorDict the policy writes into, so each collector traces the policy
twice; and the collector clones a compiled policy's outputs at every step. Here the compiled
callable is TorchRL's ``compile_with_warmup`` (what ``compile_policy`` uses, eager at the
first call, the collector's construction) applied to a function of the policy's ``in_keys``
entries as tensors, which builds their TensorDict, runs the policy and returns its
``out_keys`` entries as a tuple: every step's input is the same, so the policy traces once,
and Dynamo's call neither flattens a TensorDict argument nor rebuilds a TensorDict result. The
outputs are then set into the carrier. The graph is the one the collector's ``compile_policy``
traces for every step after the first, and the batches are the same to the last bit
(``tests/test_compiled_policy.py``); ``docs/performance.md`` has what it saves.

In collector workers the recipe defers the compile (``deferred``): a worker collects its first
batch eagerly and compiles in a thread while it waits for the trainer's first update, the one
stretch of a run's start in which a core is idle.
"""

from __future__ import annotations

import threading
import weakref

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl import compile_with_warmup
from torchrl.envs.utils import exploration_type, set_exploration_type

# the deferred policies this process has called (each collector worker: its own copy)
_DEFERRED: weakref.WeakSet = weakref.WeakSet()


def start_deferred_compiles(batch=None) -> None:
    """Each deferred :class:`CompiledOnInputs` this process has called begins compiling in a
    thread of its own, on the inputs of its last call (a collector's ``post_collect_hook``:
    after a worker's first batch, while the worker waits for the trainer's update)."""
    for policy in list(_DEFERRED):
        policy.start_compile()


def finish_deferred_compiles() -> bool:
    """Waits for the compiles :func:`start_deferred_compiles` began; ``True`` where one was
    waited for (a collector's ``pre_collect_hook``, before the batch's rollout sets its
    exploration type: the compile sets the one its inputs were collected under)."""
    return any([policy.finish_compile() for policy in list(_DEFERRED)])


class CompiledOnInputs(TensorDictModuleBase):
    """``policy`` compiled by ``torch.compile`` on its ``in_keys`` entries (:meth:`outputs`);
    its ``out_keys`` are then written into the input, which it returns (what the policy itself
    does).

    Compiling is lazy (at the first call, in the process that calls it: each collector worker
    compiles its own copy, which is pickled without the compiled callable), and the first call
    runs eagerly, as ``Collector(compile_policy=...)`` does (``compile_with_warmup``).

    With ``deferred``, every call runs eagerly until :meth:`start_compile` (through
    :func:`start_deferred_compiles`, a collector's ``post_collect_hook``) compiles it in a
    thread, on a copy of the last call's inputs, under that call's exploration type and
    autograd modes, the global random state restored after it (the throwaway call draws
    nothing the run sees); the next call waits for that thread (:meth:`finish_compile`) and
    runs the compiled code. A collector worker's first batch is then the eager policy's (the
    compiled graph rounds some operations differently in the last bits), and its one trace
    runs while the worker waits for the trainer's first update instead of before its first
    batch.

    Args:
        policy (TensorDictModuleBase): the policy, with ``in_keys`` and ``out_keys``.
        deferred (bool, optional): compile between batches (above). Defaults to ``False``.
        **compile_kwargs: ``torch.compile``'s keyword arguments (``mode`` ...).
    """

    def __init__(
        self, policy: TensorDictModuleBase, *, deferred: bool = False, **compile_kwargs
    ) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)
        self.deferred = deferred
        self.compile_kwargs = compile_kwargs
        self.compiled = None  # a function (not a module): made at the first call
        self.last_call = None  # deferred: the last eager call's arguments
        self.compiling = None  # deferred: the thread that compiles, and what it raised

    def __getstate__(self):
        state = dict(self.__dict__)
        # a closure over compiled code, a thread: each process compiles anew
        state.update(compiled=None, last_call=None, compiling=None)
        return state

    def register_collector(self, collector) -> None:
        """Passes TorchRL's ``Collector`` registration on to the policy, where it has one."""
        register = getattr(self.policy, "register_collector", None)
        if register is not None:
            register(collector)

    def outputs(self, batch_size, device, *inputs) -> tuple:
        """The policy's ``out_keys`` (``None`` for one it does not write) on a TensorDict of
        its ``in_keys`` made from ``inputs``: the compiled function, whose inputs and outputs
        are then tensors (a TensorDict argument costs Dynamo's call its flattening, a
        TensorDict result its rebuilding)."""
        tensordict = TensorDict(
            dict(zip(self.in_keys, inputs)), batch_size=batch_size, device=device
        )
        tensordict = self.policy(tensordict)
        return tuple(tensordict.get(key, None) for key in self.out_keys)

    def start_compile(self) -> None:
        """Compiles in a thread on the last call's inputs (deferred, not yet compiled)."""
        if self.compiled is not None or self.last_call is None:
            return
        call, self.last_call = self.last_call, None  # its tensors are the collector's
        batch_size, device, inputs, explore, grad, inference = call
        args = (batch_size, device, *[value.clone() for value in inputs])
        self.compiled = torch.compile(self.outputs, **self.compile_kwargs)
        raised = []

        def compile_once():
            try:
                # a thread starts with its own autograd modes: the call's, or Dynamo's guards
                # on them send the next call to a second trace
                with (
                    torch.random.fork_rng(devices=[]),
                    set_exploration_type(explore),
                    torch.inference_mode(inference),
                    torch.set_grad_enabled(grad),
                ):
                    self.compiled(*args)
            except BaseException as err:  # noqa: BLE001 - re-raised where the policy runs
                raised.append(err)

        thread = threading.Thread(target=compile_once, name="compile-policy", daemon=True)
        self.compiling = (thread, raised)
        thread.start()

    def finish_compile(self) -> bool:
        """Waits for :meth:`start_compile`'s thread; ``True`` where there was one. What the
        compile raised is raised here."""
        if self.compiling is None:
            return False
        (thread, raised), self.compiling = self.compiling, None
        thread.join()
        if raised:
            raise raised[0]
        return True

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = [tensordict.get(key) for key in self.in_keys]
        if self.deferred and self.compiled is None:
            _DEFERRED.add(self)
            self.last_call = (
                tensordict.batch_size, tensordict.device, inputs, exploration_type(),
                torch.is_grad_enabled(), torch.is_inference_mode_enabled(),
            )  # fmt: skip
            values = self.outputs(tensordict.batch_size, tensordict.device, *inputs)
        else:
            if self.compiled is None:
                self.compiled = compile_with_warmup(self.outputs, warmup=1, **self.compile_kwargs)
            self.finish_compile()
            values = self.compiled(tensordict.batch_size, tensordict.device, *inputs)
        for key, value in zip(self.out_keys, values):
            if value is not None:
                tensordict.set(key, value)
        return tensordict
