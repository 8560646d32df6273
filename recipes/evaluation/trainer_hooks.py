"""Hooks that give TorchRL's trainer (``recipes/ppo_ue_trainer.py``) the recipe's returns.

:class:`EpisodeReturns` logs the return of the training episodes that finished in each batch
(``train_return``, ``train_episodes``), read from ``("next", "episode_reward")``, which the
project's env keeps as TorchRL's ``RewardSum`` does. :class:`TestEpisodes` runs deterministic
test episodes every ``interval`` frames and at the end, with the code of
``recipes/evaluate.py`` (``recipes.evaluation.episodes.run_block``), logs ``test_return_mean`` /
``test_return_std`` and appends the rows to ``RUN_DIR/test.csv`` in the recipe's columns. Both
are ``TrainerHookBase`` hooks: ``trainer.hooks`` in ``configs/ppo_ue_trainer.yaml`` lists them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.trainers import TrainerHookBase

from recipes.evaluation.episodes import run_block
from recipes.evaluation.seeds import first_test_seed
from recipes.runs.files import CSVTable
from recipes.runs.records import next_due, test_row

TEST_TABLE = "test.csv"  # the test episodes' rows, in the recipe's columns


class EpisodeReturns(TrainerHookBase):
    """A ``pre_steps_log`` hook: the mean return and the number of the batch's finished
    training episodes (nothing for a batch in which none finished)."""

    def __call__(self, batch: TensorDictBase) -> dict[str, Any] | None:
        done = batch["next", "done"].squeeze(-1)
        if not done.any():
            return None
        returns = batch["next", "episode_reward"].squeeze(-1)[done]
        return {
            "train_return": returns.mean().item(),
            "train_episodes": int(done.sum()),
            "log_pbar": True,
        }

    def register(self, trainer, name: str = "episode_returns") -> None:
        trainer.register_op("pre_steps_log", self)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        pass


class TestEpisodes(TrainerHookBase):
    """A ``post_steps_log`` hook: ``episodes`` deterministic test episodes of ``env_name`` cut
    at ``max_steps``, seeded as the recipe seeds its own (sub-env ``i``:
    ``first_test_seed(seed) + i``), every ``interval`` frames and after the last batch.

    Args:
        env_name: the gymnasium id.
        episodes: test episodes per evaluation.
        max_steps: the test horizon.
        interval: frames between evaluations.
        seed: the run's seed.
        run_dir: where ``test.csv`` is written.
    """

    __test__ = False  # not a pytest test class, whatever its name

    def __init__(
        self,
        env_name: str,
        episodes: int,
        max_steps: int,
        interval: int,
        seed: int,
        run_dir: str | Path,
    ) -> None:
        self.env_name, self.episodes, self.max_steps = env_name, int(episodes), int(max_steps)
        self.interval, self.seed = int(interval), first_test_seed(seed)
        self.table = CSVTable(Path(run_dir) / TEST_TABLE)
        self.next_test = self.interval
        self.trainer = None

    def register(self, trainer, name: str = "test_episodes") -> None:
        self.trainer = trainer
        trainer.register_op("post_steps_log", self)
        trainer.register_module(name, self)

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> None:
        trainer = self.trainer
        frames = trainer.collected_frames
        if frames < self.next_test and frames < trainer.total_frames:
            return None
        self.next_test = next_due(self.next_test, frames, self.interval)
        returns = run_block(
            self.env_name, trainer.gate.actor, 0, self.episodes, self.max_steps, self.seed
        )[0]
        row = test_row(frames, returns, self.max_steps)
        self.table.write(row)
        if trainer.logger is not None:
            for key in ("test_return_mean", "test_return_std"):
                trainer.logger.log_scalar(key, row[key], step=frames)
        return None

    def state_dict(self) -> dict[str, Any]:
        return {"next_test": self.next_test}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.next_test = int(state_dict["next_test"])
