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

import gc

if __name__ == "__main__":
    gc.disable()  # the imports below without cyclic collections (settle.resume_collections)

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import torchrl_ue.trainers  # noqa: F401  (registers the trainer configs)
from recipes.builders.settle import resume_collections
from recipes.checks.trainer_config import validate_trainer
from recipes.evaluation.trainer_hooks import TEST_TABLE
from recipes.runs import lifecycle
from recipes.runs.ending import next_commands
from recipes.runs.files import CheckpointError, CSVTable, read_checkpoint

if __name__ == "__main__":
    resume_collections()  # the imported heap frozen, the cyclic collector on again

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
CHECKPOINT = "trainer.pt"
# the keys a resume may change: they do not change what the run learns
FREE_KEYS = ("trainer.progress_bar", "trainer.log_interval", "trainer.save_trainer_interval",
             "trainer.total_frames", "trainer.collector.total_frames")  # fmt: skip
GROUPS = {"trainer": "trainer"}
# what shapes the checkpoint's tensors: a resume must agree on each
STRUCTURAL_KEYS = (
    "env.name",
    "frames_per_batch",
    "policy.hidden",
    "policy.activation",
    "policy.distribution",
    "policy.std",
    "critic.hidden",
    "critic.activation",
)


def read_trainer_checkpoint(run_dir: Path):
    """The trainer's checkpoint (``trainer.pt``), the run's saved config and its frames."""

    def read(path: Path) -> tuple[dict, dict, int]:
        state = read_checkpoint(path)
        if not isinstance(state, dict) or "ue_gate" not in state:
            raise CheckpointError(f"{path} holds no ue_gate state: not a PPO-UE trainer checkpoint")
        saved = run_dir / lifecycle.CONFIG_FILE
        if not saved.exists():
            raise CheckpointError(
                f"{saved} is missing: the run's config is what a resume continues"
            )
        frames = int(state.get("state", {}).get("collected_frames", 0))
        return state, OmegaConf.to_container(OmegaConf.load(saved), resolve=True), frames

    return read


@hydra.main(config_path=CONFIGS, config_name="ppo_ue_trainer", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    with lifecycle.start(
        cfg,
        run_dir,
        validate=validate_trainer,
        checkpoint=CHECKPOINT,
        horizons=lambda c: [],
        structural=STRUCTURAL_KEYS,
        free=FREE_KEYS,
        groups=GROUPS,
        overrides=HydraConfig.get().overrides.task,
        config_dir=CONFIGS,
        total_frames=lambda c: int(c.trainer.total_frames),
        read_state=read_trainer_checkpoint(run_dir),
    ) as begun:
        trainer = instantiate(begun.cfg.trainer)
        if begun.state is not None:
            try:
                trainer.load_from_file(run_dir / CHECKPOINT, weights_only=False)
            except (KeyError, RuntimeError, ValueError) as err:
                begun.refuse(f"error: cannot resume from {run_dir / CHECKPOINT}: {err}")
        tests = CSVTable(run_dir / TEST_TABLE)
        begun.accept({tests: "frames"})
        trainer.train()
    print(next_commands(run_dir, logs=run_dir / begun.cfg.trainer.logger.exp_name, plot=False))


if __name__ == "__main__":
    main()
