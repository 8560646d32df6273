"""PPO-UE through TorchRL's own config-driven trainer (``torchrl.trainers.algorithms.PPOTrainer``).

    python recipes/ppo_ue_trainer.py                                    # Walker2d-v5, U = 0.96
    python recipes/ppo_ue_trainer.py trainer.uncertainty=1.0            # plain PPO
    python recipes/ppo_ue_trainer.py env.name=Hopper-v5 trainer.total_frames=200_000

Shaped like TorchRL's ``sota-implementations/ppo_trainer/train.py``: importing
``torchrl_ue.trainers`` registers ``trainer=ppo_ue`` / ``a2c_ue`` / ``reinforce_ue`` in Hydra's
ConfigStore, ``configs/ppo_ue_trainer.yaml`` fills them in, and the trainer does the rest
(collection with the gate, the scheduler as postproc, GAE, epochs, the weight update that
carries τ and the snapshot, logging of PU and τ, checkpoints). The recipe
(``recipes/ppo_ue.py``) is the project's own loop over the same components.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig

import torchrl_ue.trainers  # noqa: F401  (registers the trainer configs)
from recipes.checks.ppo_ue_config import ConfigError
from recipes.checks.trainer_config import validate_trainer
from recipes.evaluation.trained import next_commands

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
HYDRA_FILES = {".hydra", "ppo_ue_trainer.log"}  # what Hydra writes into a run dir at start


@hydra.main(config_path=CONFIGS, config_name="ppo_ue_trainer", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        validate_trainer(cfg)
    except ConfigError as err:
        # a refused config leaves no run behind: only what Hydra wrote before this call
        if run_dir.is_dir() and {p.name for p in run_dir.iterdir()} <= HYDRA_FILES:
            shutil.rmtree(run_dir)
        print(err, file=sys.stderr)
        raise SystemExit(2) from None
    trainer = instantiate(cfg.trainer)
    trainer.train()
    print(next_commands(run_dir, logs=run_dir / cfg.trainer.logger.exp_name, plot=False))


if __name__ == "__main__":
    main()
