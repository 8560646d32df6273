"""PPO-UE on MuJoCo: TorchRL Collector + UncertaintyGate + ThresholdScheduler + GAE + ClipPPOLoss.

    python recipes/ppo_ue.py                                   # the paper's Walker2d-v5 run, U = 0.96
    python recipes/ppo_ue.py ue.uncertainty=1.0                # plain PPO, same settings
    python recipes/ppo_ue.py experiment=smoke objective=a2c         # a few seconds, another loss
    python recipes/ppo_ue.py hydra.run.dir=DIR resume=true     # continue a run from its checkpoint

Per iteration: collect a batch with the gate (the scheduler runs as the
collector's postproc: PU of the batch, next threshold, snapshot of the policy)
-> GAE -> epochs of updates -> log -> evaluate -> checkpoint.
"""

from __future__ import annotations

import gc

if __name__ == "__main__":
    gc.disable()  # the imports below without cyclic collections (settle.resume_collections)

import multiprocessing
import multiprocessing.forkserver
import sys

from recipes.builders.worker_preload import WORKER_PRELOAD
from recipes.runs.cores import available_cores

if (
    __name__ == "__main__"
    and multiprocessing.get_start_method(allow_none=True) is None
    and "forkserver" in multiprocessing.get_all_start_methods()  # not on Windows
):
    # MultiSyncCollector's workers fork from a server process that imports torch, TorchRL and
    # the envs while this process imports the same, instead of each spawned worker importing
    # them again after the trainer has. Unlike plain fork, the workers do not inherit the
    # trainer's threads or open files. Set only when run as a script in a process that has not
    # chosen a start method yet (importing TorchRL chooses spawn): an importer keeps its own.
    multiprocessing.set_start_method("forkserver")
    multiprocessing.set_forkserver_preload(WORKER_PRELOAD)
    if available_cores() > 1 and not {"-m", "--multirun"} & set(sys.argv[1:]):
        # a single run on several cores gets several workers by default: the server starts
        # now and imports on another core while this process imports, so the workers are
        # ready sooner (docs/performance.md); on one core, or in a sweep's launcher, _train
        # starts it, and only for a run with workers
        multiprocessing.forkserver.ensure_running()

import copy
import time
from functools import partial
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from torchrl.objectives.value import GAE

from recipes.builders.compiler_backend import load_backend_in_thread
from recipes.builders.factories import (
    make_collector,
    make_loss,
    make_models,
    resolve_device,
    scale_schedule,
    trainer_settle,
)
from recipes.builders.settle import resume_collections
from recipes.builders.update import (
    make_optimizer,
    make_update,
    minibatch_keys,
    set_lr,
    train_epochs,
)
from recipes.checks.ppo_ue_config import validate
from recipes.checks.toolkit import ConfigError, config_store_clashes, renamed_group_override
from recipes.evaluation.episodes import Evaluator
from recipes.evaluation.seeds import first_test_seed
from recipes.evaluation.video import (
    VideoUnavailable,
    check_rendering,
    log_clip,
    make_logger,
    record_episodes,
)
from recipes.runs import lifecycle, records
from recipes.runs.ending import next_commands, sweep_job
from recipes.runs.files import (
    STRUCTURAL_KEYS,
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


def main() -> None:
    """The recipe's entry point: refuses, in one line, a process whose Hydra ConfigStore holds
    options of the recipe's own config groups, then composes the config and runs."""
    clashes = config_store_clashes(CONFIGS)
    if clashes:
        print(
            f"config error: Hydra's ConfigStore in this process holds {', '.join(clashes)} "
            "(registered by TorchRL's trainer configs, e.g. on importing torchrl_ue.trainers), "
            "which Hydra would merge into the recipe's groups of those names: run "
            "recipes/ppo_ue.py in a process that does not import them.",
            file=sys.stderr,
        )
        raise SystemExit(2)
    renamed = renamed_group_override(sys.argv[1:])
    if renamed:
        print(renamed, file=sys.stderr)
        raise SystemExit(2)
    run()


@hydra.main(config_path=CONFIGS, config_name="config", version_base="1.3")
def run(cfg: DictConfig) -> None:
    """One run, or one run of a sweep (Hydra composes ``cfg``)."""
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if HydraConfig.get().mode != RunMode.MULTIRUN:
        train(cfg, run_dir)
        return
    sweep_job(train, cfg, run_dir)


# the keys a resume may change: they do not change what the run learns (docs/README,
# "Reliability"); collector.total_frames extends (or shortens) the run's frame budget
FREE_KEYS = ("threads", "logger", "eval.workers", "eval.video", "eval.video_steps",
             "eval.video_size", "checkpoint.interval", "collector.total_frames")  # fmt: skip
# the recipe's config groups and the package each fills (experiment: the whole config)
GROUPS = {"env": "env", "objective": "loss", "log": "logger", "experiment": ""}


def train(cfg: DictConfig, run_dir: Path) -> None:
    silence_known_noise()  # in every process that trains, sweep workers included
    with lifecycle.start(
        cfg,
        run_dir,
        validate=validate,
        checkpoint=CHECKPOINT,
        horizons=lambda c: [c.eval.max_steps, *c.eval.final_horizons],
        structural=STRUCTURAL_KEYS,
        free=FREE_KEYS,
        groups=GROUPS,
        overrides=HydraConfig.get().overrides.task,
        config_dir=CONFIGS,
    ) as begun:
        _train(begun)


def _train(begun: lifecycle.RunStart) -> None:
    cfg, run_dir, state = begun.cfg, begun.run_dir, begun.state
    if cfg.eval.video:  # a machine that cannot render stops now, not at the first evaluation
        try:
            check_rendering(cfg.env.name)
        except VideoUnavailable as err:
            begun.refuse(ConfigError("eval.video", True, str(err)))
    if cfg.collector.workers > 1 and multiprocessing.get_start_method() == "forkserver":
        # where the preamble did not start it already (one core, a sweep job): the server
        # imports the envs and TorchRL while this process builds the models, not after (a run
        # with one worker never starts it)
        multiprocessing.forkserver.ensure_running()
    device = resolve_device(cfg.device)
    torch.set_num_threads(cfg.threads.train)
    torch.manual_seed(cfg.seed)

    # ---- models, gate, loss -------------------------------------------------------------
    actor, critic, obs_norm = make_models(cfg, device=device)  # obs_norm: shared, in both
    std_schedule = scale_schedule(actor)  # None when the std is learned
    gate = UncertaintyGate(actor, eps=cfg.ue.eps)  # tau and the snapshot on the actor's device
    scheduler = ThresholdScheduler(gate, uncertainty=cfg.ue.uncertainty, window=cfg.ue.window)
    loss_module = make_loss(
        cfg.loss, actor, critic
    )  # the bare actor: the gate stays on the collector
    advantage = GAE(
        gamma=cfg.advantage.gamma,
        lmbda=cfg.advantage.lmbda,
        value_network=critic,
        average_gae=False,
        device=device,
    )
    optim = make_optimizer(
        loss_module.parameters(),
        lr=cfg.optim.lr,
        eps=cfg.optim.adam_eps,
        tensor_lr=cfg.compile.step and cfg.optim.anneal_lr,
    )
    compile_kwargs = {"mode": cfg.compile.mode}

    # ---- resume -------------------------------------------------------------------------
    total = int(cfg.collector.total_frames)
    progress = records.Progress(state, total, cfg.eval.interval, cfg.checkpoint.interval)
    if state is not None:
        try:
            gate.load_state_dict(state["gate"])
            critic.load_state_dict(state["critic"])
            loss_module.load_state_dict(state["loss"])
            scheduler.load_state_dict(state["scheduler"])
            optim.load_state_dict(state["optim"])
        except (KeyError, RuntimeError, ValueError) as err:
            begun.refuse(f"error: cannot resume from {run_dir / CHECKPOINT}: {err}")
        set_rng_state(state["rng"])
    # the first write: FAILED gone, config.yaml, the CSVs cleared (a fresh run: rows of a run
    # killed before its first checkpoint) or cut back to the checkpoint, a provenance row
    metrics, tests = CSVTable(run_dir / "metrics.csv"), CSVTable(run_dir / "test.csv")
    begun.accept({metrics: "iteration", tests: "frames"})
    logger = make_logger(cfg.logger.backend, run_dir, cfg.logger.project, video=cfg.eval.video)

    def guarded_schedule(batch):
        """The collector's postproc: stop at a non-finite value, then the scheduler
        (PU_k, tau_{k+1} from the batch's ratios, snapshot of theta_k) before the update."""
        for name, key in (
            ("observations", "observation"),
            ("rewards", ("next", "reward")),
            ("action distance ratios", gate.ratio_key),
        ):
            require_finite(progress.iteration + 1, name, batch[key])
        return scheduler(batch)

    # the trainer's compiled step needs torch.compile's backend (about 0.6 s of imports): with
    # workers, it loads in a thread while the collector's construction waits on them
    compiles_here = cfg.compile.step or cfg.compile.loss or cfg.compile.advantage
    backend = load_backend_in_thread() if compiles_here and int(cfg.collector.workers) > 1 else None
    collector = make_collector(
        cfg.env,
        cfg.collector,
        gate,
        total_frames=total - progress.frames,
        postproc=guarded_schedule,
        seed=cfg.seed + progress.iteration,  # a resumed run does not replay the same env seeds
        compile_policy=compile_kwargs if cfg.compile.policy else False,
        narrow_guards=cfg.compile.narrow_guards,
    )
    if backend is not None:
        backend.join()

    # ---- the gradient step --------------------------------------------------------------
    # Clipped per network: one global norm would let the critic's (unnormalised-return) gradient
    # shrink the actor's step.
    clip_groups = [list(actor.parameters()), list(critic.parameters())]
    # compile.step compiles its forward, backward and clips, compile.loss only the loss's forward
    update = make_update(
        torch.compile(loss_module, **compile_kwargs) if cfg.compile.loss else loss_module,
        optim,
        clip_groups,
        cfg.optim.max_grad_norm,
        compile_kwargs=compile_kwargs if cfg.compile.step else None,
    )
    batch_keys = minibatch_keys(loss_module)  # what a minibatch carries to the loss
    advantage_fn = (
        torch.compile(advantage, **compile_kwargs) if cfg.compile.advantage else advantage
    )

    # the same test episodes at every evaluation, over eval.workers processes
    test_episodes = Evaluator(cfg, seed=first_test_seed(cfg.seed))

    def run_evaluation(horizon: int) -> None:
        returns = test_episodes(actor, horizon)  # deterministic: the gate is not involved
        row = records.test_row(progress.frames, returns, horizon)
        tests.write(row)
        if horizon == cfg.eval.max_steps:
            logger.log_scalar("test_return", row["test_return_mean"], step=progress.frames)
            if cfg.eval.video:  # a clip of test episode 0, through the run's logger
                cpu_actor = actor if device.type == "cpu" else copy.deepcopy(actor).cpu()
                (clip,), fps = record_episodes(
                    cpu_actor,
                    cfg.env.name,
                    horizon,
                    first_test_seed(cfg.seed),
                    max_steps=cfg.eval.video_steps,
                    size=cfg.eval.video_size,
                )
                log_clip(logger, "test_episode", clip, fps, step=progress.frames)
        bar.write(
            f"frames {progress.frames}: test return (horizon {horizon}) "
            f"{row['test_return_mean']:.1f} ± {row['test_return_std']:.1f}"
        )

    # ---- training loop ------------------------------------------------------------------
    # the models, the compiled step and the collector exist after the first iteration, and
    # whatever this process compiles has met every input it gets after the second (a compiled
    # GAE re-traces at the second batch), unless the collector's compiled policy runs in this
    # process (trainer_settle); the stance is restored when the loop ends
    settle = trainer_settle(
        cfg.compile.policy, int(cfg.collector.workers), cfg.compile.narrow_guards
    )
    with begun.training(progress, collector.shutdown, test_episodes.close) as bar, settle:
        tick = resumed = progress.started  # resumed: when the loop went back to the collector
        torch.set_num_threads(cfg.threads.collect)
        for here, data in enumerate(collector, start=1):  # here: this process's iterations
            collected = time.perf_counter()
            torch.set_num_threads(cfg.threads.train)
            progress.advance(data.numel())
            data = data.to(device)
            done = data["next", "done"].squeeze(-1)

            if cfg.optim.anneal_lr:
                set_lr(optim, cfg.optim.lr * (1 - (progress.frames - data.numel()) / total))

            with torch.no_grad():
                advantage_fn(data)
            advantaged = time.perf_counter()
            terms = train_epochs(
                update,
                data.reshape(-1),
                epochs=cfg.optim.epochs,
                minibatch_size=cfg.optim.minibatch_size,
                keys=batch_keys,
                check=partial(require_finite, progress.iteration, "loss"),
            )
            updated = time.perf_counter()
            if std_schedule is not None:
                std_schedule.step(data.numel())
            if obs_norm is not None:  # after the epochs: the loss saw the batch's own statistics
                obs_norm.update_(data["observation"])
            # weights, tau, snapshot, std and statistics to the collector's copy of the policy
            collector.update_policy_weights_()

            now = time.perf_counter()
            # seconds of this iteration in collection (with the postproc), in GAE + epochs
            # (GAE alone: time_advantage), and in the rest (statistics, weights to the collector)
            row = progress.row(
                data["next", "episode_reward"].squeeze(-1)[done],
                scheduler.stats,
                terms,
                lr=optim.param_groups[0]["lr"],
                fps=data.numel() / (now - tick),
                now=now,
                collect=collected - resumed,
                update=updated - collected,
                advantage=advantaged - collected,
                sync=now - updated,
            )
            tick = now
            metrics.write(row)
            for key, value in row.items():
                if key not in ("iteration", "frames"):
                    logger.log_scalar(key, value, step=progress.frames)
            bar.update(data.numel())
            bar.set_postfix(
                fps=f"{row['fps']:.0f}",
                ret=f"{row['train_return']:.1f}",
                pu=f"{row['posterior_uncertainty']:.3f}",
            )

            if progress.evaluation_due():
                run_evaluation(cfg.eval.max_steps)
                for horizon in cfg.eval.final_horizons if progress.finished else ():
                    run_evaluation(horizon)
            if progress.checkpoint_due():
                state = records.checkpoint_state(
                    cfg,
                    progress,
                    gate=gate.state_dict(),
                    critic=critic.state_dict(),
                    loss=loss_module.state_dict(),
                    scheduler=scheduler.state_dict(),
                    optim=optim.state_dict(),
                )
                save_checkpoint(run_dir / CHECKPOINT, state)
            if here == 2:
                settle(data)
            torch.set_num_threads(cfg.threads.collect)
            resumed = time.perf_counter()
    print(next_commands(run_dir, logs=run_dir / "logs"))


if __name__ == "__main__":
    main()
