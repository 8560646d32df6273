"""A collector's policy compiled on the entries it reads, not on the collector's whole carrier.

TorchRL's ``Collector(compile_policy=...)`` compiles the policy on the TensorDict the collector
carries from step to step. That carrier changes structure after the first step (the env's reset
lacks the policy's outputs, every later step's input carries them), and Dynamo guards on the
number of entries of a TensorDict the policy writes into, so each collector traces the policy
twice; and the collector clones a compiled policy's outputs at every step. Here the compiled
callable is TorchRL's ``compile_with_warmup`` (what ``compile_policy`` uses, eager at the
first call, the collector's construction) applied to the policy, called on a selection of the
policy's ``in_keys``: every step's input has the same entries, so the policy traces once, and
its outputs are written back into the carrier with ``TensorDict.update``. The graph is the one
the collector's ``compile_policy`` traces for every step after the first, and the batches are
the same to the last bit (``tests/test_compiled_policy.py``); ``docs/performance.md`` has what
it saves.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl import compile_with_warmup


class CompiledOnInputs(TensorDictModuleBase):
    """``policy`` compiled by ``torch.compile`` and run on ``tensordict.select(*in_keys)``; its
    ``out_keys`` are then written into the input, which it returns (what the policy itself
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

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.compiled is None:
            self.compiled = compile_with_warmup(self.policy, warmup=1, **self.compile_kwargs)
        outputs = self.compiled(tensordict.select(*self.in_keys))
        return tensordict.update(outputs, keys_to_update=self.out_keys)
