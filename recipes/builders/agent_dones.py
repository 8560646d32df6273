"""The env's done flags in the agents' group, where a multi-agent loss and GAE read them.

VMAS (through TorchRL's ``VmasEnv``) writes ``("next", "done")`` and ``("next",
"terminated")`` once per env, of shape ``[*batch, 1]``, while each agent has its own reward,
``("next", "agents", "reward")`` of shape ``[*batch, n_agents, 1]``. TorchRL's MAPPO/IPPO recipe
(``sota-implementations/multiagent``) therefore expands the flags to the reward's shape in the
collector's ``postproc`` and points ``ClipPPOLoss.set_keys(done=..., terminated=...)`` at them;
:class:`AgentDones` does that as a stock ``Transform``, and composes with the gate's
``ThresholdScheduler`` in a ``Compose`` in either order (neither reads what the other writes).
"""

from __future__ import annotations

from collections.abc import Sequence

from tensordict import TensorDictBase
from torchrl.envs import Transform


class AgentDones(Transform):
    """Copies ``("next", key)`` for each of ``done_keys`` to ``("next", *group, key)``, expanded
    to the shape of ``("next", *reward_key)`` (``group``: the reward key's group).

    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"next": {"done": torch.tensor([[True], [False]]),
    ...                           "agents": TensorDict({"reward": torch.zeros(2, 3, 1)}, [2, 3])}},
    ...                 batch_size=[2])
    >>> AgentDones(done_keys=["done"])(td)["next", "agents", "done"].shape
    torch.Size([2, 3, 1])
    """

    def __init__(
        self,
        reward_key: tuple[str, ...] = ("agents", "reward"),
        done_keys: Sequence[str] = ("done", "terminated"),
    ) -> None:
        super().__init__()
        if not isinstance(reward_key, tuple) or len(reward_key) < 2:
            raise ValueError(
                f"reward_key must be a nested key like ('agents', 'reward'), got {reward_key!r}"
            )
        self.reward_key = reward_key
        self.done_keys = tuple(done_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = tensordict.get(("next", *self.reward_key)).shape
        group = self.reward_key[:-1]
        for key in self.done_keys:
            flag = tensordict.get(("next", key))  # [*batch, 1]
            # one flag per agent: [*batch, 1] -> [*batch, 1, 1] -> [*batch, n_agents, 1]
            tensordict.set(("next", *group, key), flag.unsqueeze(-2).expand(shape))
        return tensordict
