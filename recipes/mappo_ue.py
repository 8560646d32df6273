"""PPO-UE in TorchRL's multi-agent PPO (MAPPO / IPPO) on VMAS.

    python recipes/mappo_ue.py                                 # MAPPO-UE on navigation, U = 0.96
    python recipes/mappo_ue.py model.algorithm=ippo            # IPPO-UE
    python recipes/mappo_ue.py ue.uncertainty=1.0              # plain MAPPO, exactly
    python recipes/mappo_ue.py hydra.run.dir=DIR resume=true   # continue a run from its checkpoint

Shaped like TorchRL's ``sota-implementations/multiagent/mappo_ippo.py``: a ``VmasEnv``, a
``MultiAgentMLP`` actor and critic, a ``Collector`` whose ``postproc`` expands the env's done
flags to the agents (:class:`recipes.builders.agent_dones.AgentDones`) and runs the gate's
``ThresholdScheduler``, ``ClipPPOLoss`` on the agents' keys with its GAE, epochs of minibatches
from a ``ReplayBuffer``. The gate makes one explore decision per (env, agent) state and ranks
τ over the batch's agent states (docs/algorithm.md, rule 14). The run directory holds
``config.yaml``, ``metrics.csv`` (PU and τ per iteration), ``test.csv``, ``provenance.csv`` and
``checkpoint.pt``, as recipes/ppo_ue.py's does.
"""

from __future__ import annotations

import gc

if __name__ == "__main__":
    gc.disable()  # the imports below without cyclic collections (settle.resume_collections)

import math
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import Compose
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from recipes.builders.agent_dones import AgentDones
from recipes.builders.settle import resume_collections
from recipes.builders.vmas_factories import episode_returns, make_env, make_models
from recipes.checks.mappo_ue_config import validate_mappo
from recipes.evaluation.seeds import first_test_seed
from recipes.evaluation.vmas_episodes import TestEpisodes
from recipes.runs import lifecycle, records
from recipes.runs.ending import next_commands, sweep_job
from recipes.runs.files import (
    CSVTable,
    save_checkpoint,
    set_rng_state,
)
from recipes.runs.guards import require_finite
from recipes.runs.quiet import silence_known_noise
from torchrl_ue import ThresholdScheduler, UncertaintyGate

if __name__ == "__main__":
    resume_collections()  # the imported heap frozen, the cyclic collector on again

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
CHECKPOINT = "checkpoint.pt"
# what a checkpoint's networks and buffers are shaped by: a resume must agree on each
STRUCTURAL_KEYS = ("env.name", "env.n_agents", "model", "collector.frames_per_batch", "ue.gate")


@hydra.main(config_path=CONFIGS, config_name="mappo_ue", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """One run, or one run of a sweep (Hydra composes ``cfg``)."""
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if HydraConfig.get().mode == RunMode.MULTIRUN:
        sweep_job(train, cfg, run_dir)
    else:
        train(cfg, run_dir)


# the keys a resume may change: they do not change what the run learns
FREE_KEYS = ("threads", "checkpoint.interval", "collector.total_frames")
GROUPS: dict[str, str] = {}  # the config has no groups of its own


def train(cfg: DictConfig, run_dir: Path) -> None:
    silence_known_noise()
    with lifecycle.start(
        cfg,
        run_dir,
        validate=validate_mappo,
        checkpoint=CHECKPOINT,
        horizons=lambda c: [c.eval.max_steps],
        structural=STRUCTURAL_KEYS,
        free=FREE_KEYS,
        groups=GROUPS,
        overrides=HydraConfig.get().overrides.task,
        config_dir=CONFIGS,
    ) as begun:
        _train(begun)


def _train(begun: lifecycle.RunStart) -> None:
    cfg, run_dir, state = begun.cfg, begun.run_dir, begun.state
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    batch_size = int(cfg.collector.frames_per_batch)
    total = int(cfg.collector.total_frames)
    progress = records.Progress(state, total, cfg.eval.interval, cfg.checkpoint.interval)
    num_envs = batch_size // int(cfg.env.max_steps)
    # a resume: other env seeds
    env = make_env(cfg.env, num_envs, seed=cfg.seed + progress.iteration)

    # ---- models, gate, loss -------------------------------------------------------------
    actor, critic = make_models(cfg, env)
    gate = scheduler = None
    if cfg.ue.gate:
        gate = UncertaintyGate(actor, eps=cfg.ue.eps)
        scheduler = ThresholdScheduler(gate, uncertainty=cfg.ue.uncertainty, window=cfg.ue.window)
    loss_module = ClipPPOLoss(
        actor_network=actor,  # the bare actor: the gate stays on the collector
        critic_network=critic,
        clip_epsilon=cfg.loss.clip_epsilon,
        entropy_coeff=cfg.loss.entropy_coeff,
        normalize_advantage=False,
    )
    loss_module.set_keys(
        reward=env.reward_key,
        action=env.action_key,
        sample_log_prob=("agents", "action_log_prob"),
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    loss_module.make_value_estimator(
        ValueEstimators.GAE, gamma=cfg.loss.gamma, lmbda=cfg.loss.lmbda
    )
    optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(batch_size),
        sampler=SamplerWithoutReplacement(),
        batch_size=int(cfg.optim.minibatch_size),
    )

    # ---- resume -------------------------------------------------------------------------
    if state is not None:
        try:
            (gate or actor).load_state_dict(state["policy"])
            critic.load_state_dict(state["critic"])
            optim.load_state_dict(state["optim"])
            if scheduler is not None:
                scheduler.load_state_dict(state["scheduler"])
        except (KeyError, RuntimeError, ValueError) as err:
            begun.refuse(f"error: cannot resume from {run_dir / CHECKPOINT}: {err}")
    metrics, tests = CSVTable(run_dir / "metrics.csv"), CSVTable(run_dir / "test.csv")
    begun.accept({metrics: "iteration", tests: "frames"})

    # the collector's postproc: the done flags to the agents, then the scheduler (PU_k,
    # tau_{k+1} ranked from the batch's agent states, snapshot of theta_k); either order works
    expand_and_schedule = Compose(
        AgentDones(env.reward_key, ("done", "terminated")),
        *([scheduler] if scheduler is not None else []),
    )

    def postproc(batch):
        """Stop at a non-finite value before the update, then ``expand_and_schedule``."""
        step = progress.iteration + 1
        require_finite(step, "observations", batch["agents", "observation"])
        require_finite(step, "rewards", batch.get(("next", *env.reward_key)))
        if gate is not None:
            require_finite(step, "action distance ratios", batch[gate.ratio_key])
        return expand_and_schedule(batch)

    collector = Collector(
        env,
        gate or actor,
        frames_per_batch=batch_size,
        total_frames=batch_size * math.ceil((total - progress.frames) / batch_size),
        postproc=postproc,
        auto_register_policy_transforms=False,  # the actor needs no env transform
    )
    # after construction: the collector runs its policy once there, where the gate samples
    # and the bare actor does not; seeded here, U = 1 and no gate draw the same numbers
    torch.manual_seed(cfg.seed + progress.iteration)
    if state is not None:
        set_rng_state(state["rng"])
    test_episodes = TestEpisodes(cfg.env, cfg.eval.episodes, first_test_seed(cfg.seed))

    # ---- training loop ------------------------------------------------------------------
    with begun.training(progress, collector.shutdown) as bar:
        tick = progress.started
        for data in collector:
            collected = time.perf_counter()
            progress.advance(data.numel())
            with torch.no_grad():
                loss_module.value_estimator(
                    data,
                    params=loss_module.critic_network_params,
                    target_params=loss_module.target_critic_network_params,
                )
            buffer.extend(data.reshape(-1))
            sums: dict[str, float] = {}
            steps = 0
            for _ in range(cfg.optim.epochs):
                for _ in range(batch_size // cfg.optim.minibatch_size):
                    terms = loss_module(buffer.sample())
                    loss = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                    require_finite(progress.iteration, "loss", loss)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(
                        loss_module.parameters(), cfg.optim.max_grad_norm
                    )
                    optim.step()
                    optim.zero_grad()
                    for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy"):
                        sums[key] = sums.get(key, 0.0) + terms[key].item()
                    steps += 1
            updated = time.perf_counter()
            collector.update_policy_weights_()

            now = time.perf_counter()
            row = progress.row(
                episode_returns(data),
                scheduler.stats if scheduler is not None else None,
                {key: value / steps for key, value in sorted(sums.items())},
                lr=optim.param_groups[0]["lr"],
                fps=data.numel() / (now - tick),
                now=now,
                collect=collected - tick,
                update=updated - collected,
            )
            tick = now
            metrics.write(row)
            bar.update(data.numel())
            bar.set_postfix(
                ret=f"{row['train_return']:.3f}", pu=f"{row['posterior_uncertainty']:.3f}"
            )

            if progress.evaluation_due():
                test = test_episodes(actor)
                tests.write(records.test_row(progress.frames, test, cfg.eval.max_steps))
                bar.write(
                    f"frames {progress.frames}: test return {test.mean():.3f} ± {test.std():.3f}"
                )
            if progress.checkpoint_due():
                state = records.checkpoint_state(
                    cfg,
                    progress,
                    policy=(gate or actor).state_dict(),
                    critic=critic.state_dict(),
                    optim=optim.state_dict(),
                    scheduler=scheduler.state_dict() if scheduler is not None else None,
                )
                save_checkpoint(run_dir / CHECKPOINT, state)
            if progress.finished:
                break
    print(next_commands(run_dir, video=False))  # VMAS renders through pyglet: a display


if __name__ == "__main__":
    main()
