"""PPO-UE (Proximal Policy Optimization via Uncertainty-Aware Exploration) as TorchRL components.

- :class:`UncertaintyGate`: the exploration wrapper around a ``ProbabilisticActor``.
- :class:`ThresholdScheduler`: the collector ``postproc`` that sets the next threshold.
- :class:`AnnealedNormalScale`: the paper's linearly annealed, non-learned exploration std.
- :mod:`torchrl_ue.functional`: the formulas (ratio, threshold, posterior uncertainty).
- :mod:`torchrl_ue.trainers`: PPO-UE in TorchRL's PPO / A2C / REINFORCE trainers (import it to
  register ``trainer=ppo_ue`` and the others in Hydra's ConfigStore).
"""

from torchrl_ue import functional
from torchrl_ue.gate import UncertaintyGate
from torchrl_ue.scale import AnnealedNormalScale
from torchrl_ue.scheduler import ThresholdScheduler

__all__ = [
    "AnnealedNormalScale",
    "ThresholdScheduler",
    "UncertaintyGate",
    "functional",
]

__version__ = "0.1.0"
