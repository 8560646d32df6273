"""PPO-UE on MuJoCo: TorchRL Collector + UncertaintyGate + ThresholdScheduler + GAE + ClipPPOLoss.

    python recipes/ppo_ue.py                                   # the paper's Walker2d-v5 run, U = 0.96
    python recipes/ppo_ue.py ue.uncertainty=1.0                # plain PPO, same settings
    python recipes/ppo_ue.py experiment=smoke loss=a2c         # a few seconds, another loss
    python recipes/ppo_ue.py hydra.run.dir=DIR resume=true     # continue a run from its checkpoint

Per iteration: collect a batch with the gate (the scheduler runs as the
collector's postproc: PU of the batch, next threshold, snapshot of the policy)
-> GAE -> epochs of updates -> log -> evaluate -> checkpoint.
"""

from __future__ import annotations

import math
import os
import sys
import time
import traceback
from pathlib import Path

import hydra
import pandas  # noqa: F401 - imported by tensordict at the first module call (note below)
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from torchrl.objectives.value import GAE
from torchrl.record.loggers import get_logger
from tqdm import tqdm

# pandas: tensordict imports it at a process's first TensorDictModule call, in the trainer the
# first GAE (~0.1 s inside the first update); imported above with the others instead.
RECIPES = str(Path(__file__).resolve().parent)
sys.path.insert(0, RECIPES)
# Launcher workers (joblib, submitit) unpickle the helpers by module name: let them find them.
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [RECIPES, os.environ.get("PYTHONPATH")]))
from config_checks import ConfigError, validate  # noqa: E402
from critic_process import CriticProcess, CriticProcessError, wanted  # noqa: E402
from epochs import epoch_orders, loss_and_gradients, loss_sum, minibatches  # noqa: E402
from evaluation import Evaluator  # noqa: E402
from factories import (  # noqa: E402
    make_collector,
    make_loss,
    make_models,
    policy_sync,
    scale_schedule,
)
from guards import NonFiniteError, require_finite  # noqa: E402
from lean_optim import adam_step, clip_grad_norm_, zero_grad  # noqa: E402
from run_io import (  # noqa: E402
    CheckpointError,
    CSVTable,
    check_compatible,
    finished_by_tables,
    load_checkpoint,
    provenance,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_ue import FusedClipPPOLoss, ThresholdScheduler, UncertaintyGate  # noqa: E402

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
CHECKPOINT = "checkpoint.pt"
FAILED = "FAILED"
DIAGNOSTICS = ("kl_approx", "clip_fraction", "entropy")


class RunFailed(SystemExit):
    """The exit of a run stopped with a one-line message (config error, bad checkpoint, NaN)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(status)
        self.message = message


def fail(message, run_dir: Path, status: int = 2) -> None:
    """One line on stderr and an exit status; removes the run dir if Hydra just made it empty."""
    if run_dir.is_dir() and not any(run_dir.iterdir()):
        run_dir.rmdir()
    print(message, file=sys.stderr)
    raise RunFailed(status, str(message))


@hydra.main(config_path=CONFIGS, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if HydraConfig.get().mode != RunMode.MULTIRUN:
        train(cfg, run_dir)
        return
    # In a sweep one failed run must not stop the others: it leaves a FAILED marker, which
    # recipes/report.py lists, and the launcher moves on.
    try:
        train(cfg, run_dir)
    except BaseException as err:  # noqa: BLE001 - SystemExit from fail() included
        if isinstance(err, SystemExit) and err.code in (0, None):
            return
        if isinstance(err, KeyboardInterrupt):
            raise
        run_dir.mkdir(parents=True, exist_ok=True)
        detail = err.message if isinstance(err, RunFailed) else traceback.format_exc()
        (run_dir / FAILED).write_text(f"{detail}\n")
        print(
            f"run {run_dir} failed: {detail.strip().splitlines()[-1]}",
            file=sys.stderr,
        )


def train(cfg: DictConfig, run_dir: Path) -> None:
    try:
        validate(cfg)
        has_checkpoint = (run_dir / CHECKPOINT).exists()
        if cfg.resume is False and has_checkpoint:
            raise ConfigError("resume", False, f"{run_dir} already holds a run; pass resume=true")
        if cfg.resume is True and not has_checkpoint:
            raise ConfigError("resume", True, f"{run_dir} holds no {CHECKPOINT} to resume from")
    except ConfigError as err:
        fail(err, run_dir)
    if cfg.resume == "auto" and not has_checkpoint:
        horizons = [cfg.eval.max_steps, *cfg.eval.final_horizons]
        if finished_by_tables(run_dir, cfg.collector.total_frames, horizons):
            print(f"{run_dir}: already complete (by its CSVs), nothing to do")
            return
    state = None
    if has_checkpoint and cfg.resume:  # read and vet it before anything in the run dir changes
        try:
            state = load_checkpoint(run_dir / CHECKPOINT)
            check_compatible(state.get("config", {}), OmegaConf.to_container(cfg, resolve=True))
            written_apart = "critic_optim" in state
            if written_apart != wanted(cfg):
                raise CheckpointError(
                    f"it was written with the critic's epochs {'in' if written_apart else 'not in'}"
                    f" their own process; set optim.critic_process={str(written_apart).lower()}"
                )
        except CheckpointError as err:
            fail(f"error: cannot resume from {run_dir / CHECKPOINT}: {err}", run_dir)
        if state["frames"] >= cfg.collector.total_frames:
            print(f"{run_dir}: already complete ({state['frames']} frames), nothing to do")
            return
    (run_dir / FAILED).unlink(missing_ok=True)  # a relaunched run starts with a clean slate
    torch.set_num_threads(cfg.threads.train)
    torch.manual_seed(cfg.seed)
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)

    # ---- models, gate, loss -------------------------------------------------------------
    actor, critic, obs_norm = make_models(cfg)  # obs_norm: shared, inside both models
    std_schedule = scale_schedule(actor)  # None when the std is learned
    gate = UncertaintyGate(actor, eps=cfg.ue.eps)
    scheduler = ThresholdScheduler(gate, uncertainty=cfg.ue.uncertainty)
    # The critic's epochs in their own process (optim.critic_process): the trainer's loss then
    # holds the actor's terms only, and the process the critic's (recipes/critic_process.py).
    separate_critic = wanted(cfg)
    # the loss gets the bare actor: the gate stays on the collector
    loss_module = make_loss(cfg.loss, actor, critic, critic_term=not separate_critic)
    advantage = GAE(
        gamma=cfg.advantage.gamma,
        lmbda=cfg.advantage.lmbda,
        value_network=critic,
        average_gae=False,
    )
    trained = actor.parameters() if separate_critic else loss_module.parameters()
    optim = torch.optim.Adam(  # fused: one kernel for all parameters (~2x faster step on CPU)
        trained, lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True
    )
    # Clipped per network: one global norm would let the critic's (unnormalised-return) gradient
    # shrink the actor's step.
    clip_groups = [list(actor.parameters())]
    if not separate_critic:
        clip_groups.append(list(critic.parameters()))
    critic_epochs = (
        CriticProcess(cfg, critic, fused=isinstance(loss_module, FusedClipPPOLoss))
        if separate_critic
        else None
    )
    # the update's intra-op threads: one of them goes to the critic process when there is one
    train_threads = max(1, cfg.threads.train - 1) if separate_critic else cfg.threads.train
    epochs, minibatch_size = cfg.optim.epochs, cfg.optim.minibatch_size
    max_grad_norm = float(cfg.optim.max_grad_norm)  # read once: DictConfig access is slow per epoch

    # ---- resume -------------------------------------------------------------------------
    frames, iteration, wall_before = 0, 0, 0.0
    next_eval, next_ckpt = cfg.eval.interval, cfg.checkpoint.interval
    metrics, tests = CSVTable(run_dir / "metrics.csv"), CSVTable(run_dir / "test.csv")
    starts = CSVTable(run_dir / "provenance.csv")  # one row per start: commit, machine, versions
    if state is None:  # a fresh run: drop CSVs left by a run killed before its first checkpoint
        metrics.clear()
        tests.clear()
        starts.clear()
    else:
        try:
            gate.load_state_dict(state["gate"])
            critic.load_state_dict(state["critic"])
            loss_module.load_state_dict(state["loss"])
            scheduler.load_state_dict(state["scheduler"])
            optim.load_state_dict(state["optim"])
            if critic_epochs is not None:
                critic_epochs.load_optimizer_state(state["critic_optim"])
        except (KeyError, RuntimeError, ValueError) as err:
            if critic_epochs is not None:  # a sweep goes on in this process: do not leave it
                critic_epochs.close()
            fail(f"error: cannot resume from {run_dir / CHECKPOINT}: {err}", run_dir)
        frames, iteration, wall_before = state["frames"], state["iteration"], state["wall_time"]
        next_eval, next_ckpt = state["next_eval"], state["next_ckpt"]
        metrics.truncate("iteration", iteration)
        tests.truncate("frames", frames)
        set_rng_state(state["rng"])
    starts.write(provenance(frames))
    logger = get_logger(
        cfg.logger.backend,
        logger_name=str(run_dir / "logs"),
        experiment_name=cfg.logger.project,
    )

    def guarded_schedule(batch):
        """The collector's postproc: stop at a non-finite value, then the scheduler
        (PU_k, tau_{k+1} from the batch's ratios, snapshot of theta_k) before the update."""
        for name, key in (
            ("observations", "observation"),
            ("rewards", ("next", "reward")),
            ("action distance ratios", gate.ratio_key),
        ):
            require_finite(iteration + 1, name, batch[key])
        return scheduler(batch)

    total = int(cfg.collector.total_frames)
    collector = make_collector(
        cfg.env,
        cfg.collector,
        gate,
        total_frames=total - frames,
        postproc=guarded_schedule,
        seed=cfg.seed + iteration,  # a resumed run does not replay the same env seeds
    )
    # after each update: weights, tau, snapshot, statistics to the workers (a no-op where they
    # share the trainer's memory)
    sync_policy = policy_sync(collector, gate)

    def checkpoint() -> None:
        save_checkpoint(
            run_dir / CHECKPOINT,
            {
                "frames": frames,
                "iteration": iteration,
                "wall_time": wall_before + time.perf_counter() - start,
                "next_eval": next_eval,
                "next_ckpt": next_ckpt,
                "gate": gate.state_dict(),
                "critic": critic.state_dict(),
                "loss": loss_module.state_dict(),
                "scheduler": scheduler.state_dict(),
                "optim": optim.state_dict(),
                **(
                    {"critic_optim": critic_epochs.optimizer_state()}
                    if critic_epochs is not None
                    else {}
                ),
                "rng": rng_state(),
                "config": OmegaConf.to_container(cfg, resolve=True),
            },
        )

    # the same test episodes at every evaluation, over eval.workers processes
    test_episodes = Evaluator(cfg, seed=cfg.seed + 1_000_003)

    def run_evaluation(horizon: int) -> None:
        returns = test_episodes(gate, actor, horizon)  # the gate is transparent here
        row = {
            "frames": frames,
            "test_return_mean": returns.mean().item(),
            "test_return_std": returns.std().item() if returns.numel() > 1 else 0.0,
            "test_episodes": returns.numel(),
            "horizon": horizon,
        }
        tests.write(row)
        if horizon == cfg.eval.max_steps:
            logger.log_scalar("test_return", row["test_return_mean"], step=frames)
        bar.write(
            f"frames {frames}: test return (horizon {horizon}) "
            f"{row['test_return_mean']:.1f} ± {row['test_return_std']:.1f}"
        )

    # ---- training loop ------------------------------------------------------------------
    bar = tqdm(total=total, initial=frames, unit="frames", dynamic_ncols=True)
    try:
        if critic_epochs is not None:  # its start-up is set-up, as the collector workers' is:
            critic_epochs.wait_ready()  # the first update would otherwise wait for it
        start = time.perf_counter()
        tick = resumed = start  # resumed: when the loop went back to the collector
        torch.set_num_threads(cfg.threads.collect)
        for data in collector:
            collected = time.perf_counter()
            torch.set_num_threads(train_threads)
            iteration += 1
            frames += data.numel()
            done = data["next", "done"].squeeze(-1)
            episode_returns = data["next", "episode_reward"].squeeze(-1)[done]

            if cfg.optim.anneal_lr:
                for group in optim.param_groups:
                    group["lr"] = cfg.optim.lr * (1 - (frames - data.numel()) / total)

            with torch.no_grad():
                advantage(data)
            flat = data.reshape(-1)
            orders = epoch_orders(flat.numel(), epochs, minibatch_size)
            if critic_epochs is not None:  # the critic's epochs start in the other process
                critic_epochs.start(flat, orders, lr=optim.param_groups[0]["lr"])
            logged: dict[str, list[torch.Tensor]] = {}  # read once after the epochs
            steps = 0
            for order in orders:
                for batch in minibatches(flat, minibatch_size, order):
                    zero_grad(optim)  # optim.zero_grad(), lighter
                    terms = loss_and_gradients(loss_module, batch)  # gradients in .grad
                    require_finite(iteration, "loss", loss_sum(terms))  # before the step
                    for params in clip_groups:
                        clip_grad_norm_(params, max_grad_norm)
                    adam_step(optim)  # optim.step(), lighter
                    for key, value in terms.items():
                        if key.startswith("loss_") or key in DIAGNOSTICS:
                            logged.setdefault(key, []).append(value.mean() if value.ndim else value)
                    steps += 1
            # summed in step order, as floats: the same sums as reading each step's value
            sums = {key: sum(torch.stack(v).tolist()) for key, v in logged.items()}
            if critic_epochs is not None:
                for value in critic_epochs.wait():  # the critic's loss at each step
                    require_finite(iteration, "critic loss", torch.tensor(value))
                    sums["loss_critic"] = sums.get("loss_critic", 0.0) + value
            updated = time.perf_counter()
            if std_schedule is not None:
                std_schedule.step(data.numel())
            if obs_norm is not None:  # after the epochs: the loss saw the batch's own statistics
                obs_norm.update_(data["observation"])
            sync_policy()

            now = time.perf_counter()
            stats = scheduler.stats
            row = {
                "iteration": iteration,
                "frames": frames,
                "train_return": episode_returns.mean().item() if done.any() else math.nan,
                "train_episodes": int(done.sum()),
                "uncertainty": stats["uncertainty"],
                "tau": stats["tau"],
                "next_tau": stats["next_tau"],
                "posterior_uncertainty": stats["posterior_uncertainty"],
                "explore_fraction": stats["explore_fraction"],
                "ratio_median": stats["ratio_median"],
                "ratio_q90": stats["ratio_q90"],
                **{key: value / steps for key, value in sorted(sums.items())},
                "lr": optim.param_groups[0]["lr"],
                "fps": data.numel() / (now - tick),
                # seconds of this iteration in collection (with the postproc), in GAE +
                # epochs, and in the rest (statistics, weights to the workers)
                "time_collect": collected - resumed,
                "time_update": updated - collected,
                "time_sync": now - updated,
                "wall_time": wall_before + now - start,
            }
            tick = now
            metrics.write(row)
            for key, value in row.items():
                if key not in ("iteration", "frames"):
                    logger.log_scalar(key, value, step=frames)
            bar.update(data.numel())
            bar.set_postfix(
                fps=f"{row['fps']:.0f}",
                ret=f"{row['train_return']:.1f}",
                pu=f"{row['posterior_uncertainty']:.3f}",
            )

            finished = frames >= total
            if frames >= next_eval or finished:
                run_evaluation(cfg.eval.max_steps)
                for horizon in cfg.eval.final_horizons if finished else ():
                    run_evaluation(horizon)
                while next_eval <= frames:
                    next_eval += cfg.eval.interval
            if frames >= next_ckpt or finished:
                while next_ckpt <= frames:
                    next_ckpt += cfg.checkpoint.interval
                checkpoint()
            torch.set_num_threads(cfg.threads.collect)
            resumed = time.perf_counter()
    except NonFiniteError as err:
        fail(err, run_dir, status=3)
    except CriticProcessError as err:
        fail(f"error: iteration {iteration}: {err}", run_dir, status=1)
    finally:
        bar.close()
        collector.shutdown()
        test_episodes.close()
        if critic_epochs is not None:
            critic_epochs.close()


if __name__ == "__main__":
    main()
