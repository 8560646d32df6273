"""A finished (or checkpointed) run as a policy: its actor, its env, its test settings.

    from recipes.evaluation.trained import load_run
    run = load_run("outputs/Hopper-v5/u0.96_seed0_...")     # the recipe's or the trainer app's
    env = run.make_env(num_envs=4, seed=run.test_seed)      # built as the run built its own
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(run.horizon, run.actor)

The run's own config decides the architecture: :func:`load_run` rebuilds the actor with the
run's builders (``recipes.builders.factories``) and loads the trained weights (observation
normalisation included: it sits inside the actor) from the checkpoint, through the gate's
``state_dict`` the run saved. Two run layouts are read:

- ``recipes/ppo_ue.py``: ``checkpoint.pt`` and the resolved ``config.yaml``;
- ``recipes/mappo_ue.py``: the same two files, with the VMAS env and the multi-agent actor
  (``family == "vmas"``; its env is a ``VmasEnv``, its actor reads ``("agents",
  "observation")``);
- ``recipes/ppo_ue_trainer.py``: TorchRL's trainer checkpoint ``trainer.pt`` and the resolved
  ``config.yaml`` (``.hydra/config.yaml`` in a run Hydra wrote its config into).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from torchrl.modules import ProbabilisticActor

from recipes.builders.factories import make_env, make_models
from recipes.builders.vector_env import SyncGymEnv
from recipes.evaluation.seeds import first_test_seed
from recipes.runs.files import CheckpointError, load_checkpoint, read_checkpoint
from torchrl_ue import UncertaintyGate

RECIPE_CHECKPOINT, RECIPE_CONFIG = "checkpoint.pt", "config.yaml"
TRAINER_CHECKPOINT, TRAINER_CONFIG = "trainer.pt", "config.yaml"
TRAINER_HYDRA_CONFIG = ".hydra/config.yaml"  # where Hydra kept a trainer run's config before
# the trainer app's test episodes when its config has no ``test`` group
TRAINER_TEST_EPISODES = 10


class RunLoadError(ValueError):
    """A run directory that holds no usable trained policy; the message is one line."""


@dataclass
class TrainedRun:
    """A trained policy and what is needed to run it as its run did.

    Attributes:
        run_dir: the run directory.
        app: ``"recipe"`` (``recipes/ppo_ue.py``) or ``"trainer"`` (``recipes/ppo_ue_trainer.py``).
        checkpoint: the file the weights came from.
        frames: frames the policy was trained on.
        actor: the trained :class:`~torchrl.modules.ProbabilisticActor` (CPU, eval mode); under
            ``ExplorationType.DETERMINISTIC`` it takes the deterministic action.
        env_name: the gymnasium id.
        horizon: the run's test horizon (steps).
        episodes: the run's number of test episodes.
        test_seed: the run's test seed: sub-env ``i`` of its test episodes is seeded
            ``test_seed + i``.
        test_blocks: how many blocks of side-by-side episodes the run's test episodes were
            split into (``eval.workers``): a block's size changes the float rounding of the
            batched forward, so repeating its evaluation exactly takes the same blocks.
        model_config: the env and policy groups the actor was built from (recipe-shaped).
        config: the run's whole config, resolved where it can be.
    """

    run_dir: Path
    app: str
    checkpoint: Path
    frames: int
    actor: ProbabilisticActor
    env_name: str
    horizon: int
    episodes: int
    test_seed: int
    test_blocks: int
    model_config: DictConfig
    config: dict[str, Any]
    family: str = "gym"  # "gym": a gymnasium vector env; "vmas": a VmasEnv (multi-agent)
    observation_key: str | tuple[str, ...] = "observation"

    def make_env(
        self,
        num_envs: int = 1,
        horizon: int | None = None,
        seed: int | None = None,
        **render: Any,
    ) -> SyncGymEnv:
        """The run's env (``num_envs`` side by side, episodes cut at ``horizon``, the run's test
        horizon by default), built as the run built its own; ``render`` goes to
        :func:`recipes.builders.factories.make_env` (``render_mode``, ``render_size``)."""
        steps = self.horizon if horizon is None else int(horizon)
        if self.family == "vmas":
            from recipes.builders import vmas_factories

            env_cfg = OmegaConf.merge(self.model_config.env, {"max_steps": steps})
            return vmas_factories.make_env(env_cfg, num_envs, 0 if seed is None else seed)
        return make_env(self.env_name, num_envs, steps, seed=seed, **render)

    def run_block(self, policy, start: int, stop: int, horizon: int, seed: int, *, on_step=None):
        """``(returns, lengths)`` of test episodes ``[start, stop)`` of ``policy`` side by side,
        seeded as the run seeds its own (``recipes.evaluation.episodes.run_block`` or, for a
        VMAS run, ``recipes.evaluation.vmas_episodes.run_vmas_block``)."""
        if self.family == "vmas":
            from recipes.evaluation.vmas_episodes import run_vmas_block

            env_cfg = self.model_config.env
            return run_vmas_block(env_cfg, policy, start, stop, horizon, seed, on_step=on_step)
        from recipes.evaluation.episodes import run_block

        return run_block(self.env_name, policy, start, stop, horizon, seed, on_step=on_step)


def load_actor(run_dir: str | Path) -> ProbabilisticActor:
    """The trained actor of a run directory (see :func:`load_run`)."""
    return load_run(run_dir).actor


def load_run(run_dir: str | Path) -> TrainedRun:
    """Reads a run directory of ``recipes/ppo_ue.py`` or ``recipes/ppo_ue_trainer.py``.

    Raises:
        RunLoadError: no run there, a missing or unreadable checkpoint or config, or a
            checkpoint whose weights do not fit the actor its config builds (one line).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunLoadError(f"{run_dir} is not a directory.")
    if (run_dir / RECIPE_CHECKPOINT).exists():
        return _load_recipe_run(run_dir)
    if (run_dir / TRAINER_CHECKPOINT).exists():
        return _load_trainer_run(run_dir)
    raise RunLoadError(
        f"{run_dir} holds no {RECIPE_CHECKPOINT} (recipes/ppo_ue.py) and no "
        f"{TRAINER_CHECKPOINT} (recipes/ppo_ue_trainer.py): no trained policy to load."
    )


def _read_config(path: Path) -> DictConfig:
    if not path.exists():
        raise RunLoadError(f"{path} is missing: the run's config is needed to rebuild its actor.")
    try:
        cfg = OmegaConf.load(path)
    except (OSError, ValueError, OmegaConfBaseException) as err:
        raise RunLoadError(
            f"{path} is unreadable ({type(err).__name__}: {_first_line(err)})."
        ) from None
    if not isinstance(cfg, DictConfig):
        raise RunLoadError(f"{path} is not a run config.")
    return cfg


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _build_actor(model_cfg: DictConfig, gate_state: Any, checkpoint: Path) -> ProbabilisticActor:
    """The actor the config builds, with the weights of the gate's saved state."""
    try:
        actor = make_models(model_cfg, critic=False)[0]
    except Exception as err:  # an env id, a distribution or an activation this code lacks
        raise RunLoadError(
            f"cannot rebuild the actor of {checkpoint.parent} from its config "
            f"({type(err).__name__}: {_first_line(err)})."
        ) from None
    gate = UncertaintyGate(actor)
    try:
        gate.load_state_dict(gate_state)
    except (RuntimeError, KeyError, TypeError, AttributeError) as err:
        raise RunLoadError(
            f"{checkpoint} does not fit the actor its run's config builds (another version or "
            f"config?): {_first_line(err)}"
        ) from None
    return actor.eval()


def _load_recipe_run(run_dir: Path) -> TrainedRun:
    checkpoint = run_dir / RECIPE_CHECKPOINT
    try:
        state = load_checkpoint(checkpoint)
    except CheckpointError as err:
        raise RunLoadError(_first_line(err)) from None
    cfg = _read_config(run_dir / RECIPE_CONFIG)
    if "gate" not in state and "policy" in state and "model" in cfg:
        return _load_mappo_run(run_dir, checkpoint, state, cfg)
    if "gate" not in state:
        raise RunLoadError(f"{checkpoint} holds no gate state: not a recipe checkpoint.")
    try:
        model_cfg = OmegaConf.create(
            {"env": OmegaConf.to_container(cfg.env), "policy": OmegaConf.to_container(cfg.policy)}
        )
        horizon, episodes, seed = int(cfg.eval.max_steps), int(cfg.eval.episodes), int(cfg.seed)
        blocks = int(cfg.eval.workers)
    except (OmegaConfBaseException, AttributeError, TypeError, ValueError) as err:
        raise RunLoadError(f"{run_dir / RECIPE_CONFIG} is not a recipe config: {err}") from None
    return TrainedRun(
        run_dir=run_dir,
        app="recipe",
        checkpoint=checkpoint,
        frames=int(state["frames"]),
        actor=_build_actor(model_cfg, state["gate"], checkpoint),
        env_name=str(cfg.env.name),
        horizon=horizon,
        episodes=episodes,
        test_seed=first_test_seed(seed),
        test_blocks=blocks,
        model_config=model_cfg,
        config=OmegaConf.to_container(cfg, resolve=True),
    )


def _load_mappo_run(run_dir: Path, checkpoint: Path, state: dict, cfg: DictConfig) -> TrainedRun:
    """A ``recipes/mappo_ue.py`` run: the VMAS env and the multi-agent actor its config builds,
    loaded through the gate (or, with ``ue.gate=false``, the bare actor) it trained with."""
    from recipes.builders import vmas_factories

    try:
        env = vmas_factories.make_env(cfg.env, 1, 0)
        try:
            actor = vmas_factories.make_models(cfg, env)[0]
        finally:
            env.close()
        holder = UncertaintyGate(actor, eps=float(cfg.ue.eps)) if cfg.ue.gate else actor
        horizon, episodes, seed = int(cfg.eval.max_steps), int(cfg.eval.episodes), int(cfg.seed)
    except (OmegaConfBaseException, AttributeError, TypeError, ValueError) as err:
        raise RunLoadError(
            f"{run_dir / RECIPE_CONFIG} is not a mappo_ue.py config: {err}"
        ) from None
    try:
        holder.load_state_dict(state["policy"])
    except (RuntimeError, KeyError, TypeError, AttributeError) as err:
        raise RunLoadError(
            f"{checkpoint} does not fit the actor its run's config builds: {_first_line(err)}"
        ) from None
    return TrainedRun(
        run_dir=run_dir,
        app="mappo",
        checkpoint=checkpoint,
        frames=int(state["frames"]),
        actor=actor.eval(),
        env_name=str(cfg.env.name),
        horizon=horizon,
        episodes=episodes,
        test_seed=first_test_seed(seed),
        test_blocks=1,  # its test episodes run side by side in one VMAS env
        model_config=OmegaConf.create({"env": OmegaConf.to_container(cfg.env, resolve=True)}),
        config=OmegaConf.to_container(cfg, resolve=True),
        family="vmas",
        observation_key=("agents", "observation"),
    )


def _load_trainer_run(run_dir: Path) -> TrainedRun:
    checkpoint = run_dir / TRAINER_CHECKPOINT
    try:
        state = read_checkpoint(checkpoint)
    except CheckpointError as err:
        raise RunLoadError(str(err)) from None
    if not isinstance(state, dict) or "ue_gate" not in state:
        raise RunLoadError(f"{checkpoint} holds no ue_gate state: not a PPO-UE trainer checkpoint.")
    config = run_dir / TRAINER_CONFIG
    cfg = _read_config(config if config.exists() else run_dir / TRAINER_HYDRA_CONFIG)
    try:
        env = cfg.env
        policy = OmegaConf.to_container(cfg.policy, resolve=True)
        test = cfg.get("test") or {}
        horizon = int(test.get("max_steps") or env.max_episode_steps)
        episodes = int(test.get("episodes") or TRAINER_TEST_EPISODES)
        seed = int(cfg.trainer.seed)
        frames = int(state.get("state", {}).get("collected_frames", 0))
        model_cfg = OmegaConf.create(
            {
                "env": {
                    "name": str(env.name),
                    "num_envs": 1,
                    "max_episode_steps": int(env.max_episode_steps),
                    "normalize_obs": False,  # the trainer app's models have none
                },
                "policy": policy,
            }
        )
    except (OmegaConfBaseException, AttributeError, TypeError, ValueError) as err:
        raise RunLoadError(
            f"{run_dir / TRAINER_CONFIG} is not a recipes/ppo_ue_trainer.py config: "
            f"{_first_line(err)}"
        ) from None
    return TrainedRun(
        run_dir=run_dir,
        app="trainer",
        checkpoint=checkpoint,
        frames=frames,
        actor=_build_actor(model_cfg, state["ue_gate"], checkpoint),
        env_name=str(env.name),
        horizon=horizon,
        episodes=episodes,
        test_seed=first_test_seed(seed),
        test_blocks=1,  # recipes/evaluation/trainer_hooks.TestEpisodes steps all episodes side by side
        model_config=model_cfg,
        config=OmegaConf.to_container(cfg, resolve=False),
    )
