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
"""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl import compile_with_warmup


class CompiledOnInputs(TensorDictModuleBase):
    """``policy`` compiled by ``torch.compile`` on its ``in_keys`` entries (:meth:`outputs`);
    its ``out_keys`` are then written into the input, which it returns (what the policy itself
    does).

    Compiling is lazy (at the first call, in the process that calls it: each collector worker
    compiles its own copy, which is pickled without the compiled callable), and the first call
    runs eagerly, as ``Collector(compile_policy=...)`` does (``compile_with_warmup``).

    Args:
        policy (TensorDictModuleBase): the policy, with ``in_keys`` and ``out_keys``.
        **compile_kwargs: ``torch.compile``'s keyword arguments (``mode`` ...).
    """

    def __init__(self, policy: TensorDictModuleBase, **compile_kwargs) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)
        self.compile_kwargs = compile_kwargs
        self.compiled = None  # a function (not a module): made at the first call

    def __getstate__(self):
        state = dict(self.__dict__)
        state["compiled"] = None  # a closure over compiled code: each process compiles anew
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

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.compiled is None:
            self.compiled = compile_with_warmup(self.outputs, warmup=1, **self.compile_kwargs)
        inputs = [tensordict.get(key) for key in self.in_keys]
        values = self.compiled(tensordict.batch_size, tensordict.device, *inputs)
        for key, value in zip(self.out_keys, values):
            if value is not None:
                tensordict.set(key, value)
        return tensordict
