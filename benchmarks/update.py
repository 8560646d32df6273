"""The cost of one PPO update (the epochs over one 2,048-frame batch), split into its parts,
with the recipe's own builders and gradient step, against the update's bare arithmetic.

    python benchmarks/update.py --setting standard    # 10 epochs x 32 minibatches of 64
    python benchmarks/update.py --setting paper --threads 2   # 80 full-batch epochs

Rows, each over ``--updates`` updates after one warm-up update (where a compile happens):

- ``eager, split``: the recipe's step, ``recipes.builders.update.make_update``, unrolled so that each part
  can be timed with ``time.perf_counter`` around it: ``loss(batch)`` and the sum of its
  ``loss_*`` terms, ``zero_grad()``, ``backward()``, ``clip_grad_norm_`` per network,
  ``Adam(fused=True).step()`` (on a GPU each timestamp waits for the device);
- ``eager``, ``compile.loss``, ``compile.step``: ``make_update`` itself, the loss module
  compiled or the step compiled (as the recipe's keys do), timed per update;
- ``compile.step, whole``: ``torch.compile`` of the whole eager ``make_update``, ``zero_grad()``
  and Adam's step inside the compiled function (the same graphs and numbers as ``compile.step``;
  Dynamo runs those two eagerly through frames of their own);
- ``arithmetic``: the same actor and critic networks' forward on the minibatch, a scalar of
  their outputs, ``backward()`` and the same Adam step: the matrix work of an update without
  the loss's distributions, ratios, clipping and diagnostics (a floor, not a loss);
- ``recipe loop``: the recipe's own epochs (``recipes.builders.update.train_epochs``: a
  permutation per epoch, the loss's entries gathered once, the minibatches, the compiled step,
  the loss check, the logged means) over a batch that carries every entry a collected batch
  does, against the same compiled step over the loop's own minibatches made beforehand: the
  loop's cost beyond the step's (the target: at most 1.15x).

``--whole`` prints one JSON line: ``compile.step`` against the whole step compiled, alternating
in one process, and whether their parameters stayed bit-identical.

``--json`` prints one JSON line instead: the compiled step's and the recipe loop's ms per
update (``benchmarks/throughput.py`` reads it); ``--eager`` makes that step the eager one. After
their compiles both are timed with the guards narrowed, as a run's trainer times them from its
third iteration (``compile.narrow_guards``); ``--all-guards`` times them with every guard.

Prints milliseconds per update, median over updates, and the warm-up update's seconds.
"""

from __future__ import annotations

import contextlib
import json
import statistics
import time

import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from recipes.builders.factories import make_loss, make_models, resolve_device
from recipes.builders.settle import narrow_compiled_guards
from recipes.builders.update import (
    make_optimizer,
    make_update,
    minibatch_keys,
    train_epochs,
)
from recipes.builders.update import minibatches as minibatches_of
from recipes.checks import cli
from recipes.ppo_ue import CONFIGS
from recipes.runs.guards import require_finite

BATCH = 2048
PARTS = ("forward", "zero_grad", "backward", "clip", "step")


def build(setting: str, device: torch.device, seed: int = 0):
    """The recipe's config, actor, critic and loss on ``device``, and a batch shaped like a
    real one."""
    with initialize_config_dir(CONFIGS, version_base="1.3"):
        cfg = compose("config", overrides=[f"experiment={setting}"])
    torch.manual_seed(seed)
    actor, critic, _ = make_models(cfg, device=device)
    loss = make_loss(cfg.loss, actor, critic)
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(BATCH, 17, generator=g).to(device)
    with torch.no_grad():
        td = actor(TensorDict({"observation": obs}, [BATCH], device=device))
        noise = torch.randn(td["loc"].shape, generator=g).to(device)
        batch = TensorDict(
            {
                "observation": obs,
                "action": td["loc"] + td["scale"] * noise,
                "advantage": torch.randn(BATCH, 1, generator=g).to(device),
                "value_target": torch.randn(BATCH, 1, generator=g).to(device),
            },
            [BATCH],
            device=device,
        )
        batch["action_log_prob"] = actor.get_dist(batch.clone()).log_prob(batch["action"])
    return cfg, actor, critic, loss, batch


def as_collected(batch: TensorDict) -> TensorDict:
    """``batch`` with the other entries a collected batch holds (the ``next`` entries, the
    gate's, the distribution's parameters, the collector's trajectory ids): what the recipe's
    loop must leave behind when it gathers a minibatch."""
    n = batch.numel()
    full = batch.clone()
    full["next"] = TensorDict(
        {
            "observation": batch["observation"].clone(),
            "reward": torch.zeros(n, 1),
            "done": torch.zeros(n, 1, dtype=torch.bool),
            "terminated": torch.zeros(n, 1, dtype=torch.bool),
            "truncated": torch.zeros(n, 1, dtype=torch.bool),
            "episode_reward": torch.zeros(n, 1),
            "step_count": torch.zeros(n, 1, dtype=torch.int64),
            "state_value": torch.zeros(n, 1),
        },
        [n],
    )
    for key, value in {
        "loc": batch["action"].clone(),
        "scale": torch.ones_like(batch["action"]),
        "state_value": torch.zeros(n, 1),
        "ue_ratio": torch.zeros(n),
        "ue_explore": torch.ones(n, dtype=torch.bool),
        "ue_batch": torch.zeros(n, dtype=torch.int64),
        ("collector", "traj_ids"): torch.zeros(n, dtype=torch.int64),
        "step_count": torch.zeros(n, 1, dtype=torch.int64),
        "episode_reward": torch.zeros(n, 1),
        "done": torch.zeros(n, 1, dtype=torch.bool),
        "terminated": torch.zeros(n, 1, dtype=torch.bool),
        "truncated": torch.zeros(n, 1, dtype=torch.bool),
    }.items():
        full[key] = value.to(batch.device)
    return full


def recipe_loop(cfg, loss_module, step, batch):
    """One update as the recipe runs it: ``train_epochs`` over the collected-like batch."""
    keys = minibatch_keys(loss_module)
    flat = as_collected(batch)

    def update():
        train_epochs(
            step,
            flat,
            epochs=cfg.optim.epochs,
            minibatch_size=cfg.optim.minibatch_size,
            keys=keys,
            check=require_finite_loss,
        )

    return update


def require_finite_loss(loss: torch.Tensor) -> None:
    require_finite(0, "loss", loss)


def minibatches(cfg, batch):
    """One update's minibatches: ``epochs`` passes over fixed shuffles of the batch."""
    size = cfg.optim.minibatch_size
    g = torch.Generator().manual_seed(0)
    return [
        batch[idx.to(batch.device)] if size < BATCH else batch
        for _ in range(cfg.optim.epochs)
        for idx in (torch.randperm(BATCH, generator=g).split(size) if size < BATCH else [None])
    ]


def split_update(cfg, actor, critic, loss_fn, optim, batches, timings: dict[str, float]) -> None:
    """The recipe's gradient step unrolled, each part timed."""
    clip_groups = [list(actor.parameters()), list(critic.parameters())]
    sync = torch.cuda.synchronize if batches[0].device.type == "cuda" else (lambda: None)
    clock = time.perf_counter
    for batch in batches:
        t0 = clock()
        terms = loss_fn(batch)
        loss = sum(v for k, v in terms.items() if k.startswith("loss_"))
        sync()
        t1 = clock()
        optim.zero_grad()
        t2 = clock()
        loss.backward()
        sync()
        t3 = clock()
        for params in clip_groups:
            torch.nn.utils.clip_grad_norm_(params, cfg.optim.max_grad_norm)
        sync()
        t4 = clock()
        optim.step()
        sync()
        t5 = clock()
        for part, (a, b) in zip(PARTS, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5))):
            timings[part] += b - a


def arithmetic_step(actor, critic, optim):
    """The networks' forward and backward and the Adam step, nothing of the loss."""

    def step(batch):
        out = actor.get_dist_params(batch.select("observation").clone())  # loc, scale
        value = critic(batch.select("observation").clone())
        (out["loc"].sum() + value["state_value"].sum()).backward()
        optim.step()
        optim.zero_grad()

    return step


def timed(step, batches, updates: int, sync) -> tuple[float, list[float]]:
    """``(warm-up seconds, seconds per update)`` of ``step`` over ``batches``."""
    start = time.perf_counter()
    for batch in batches:
        step(batch)
    sync()
    warm = time.perf_counter() - start
    runs = []
    for _ in range(updates):
        start = time.perf_counter()
        for batch in batches:
            step(batch)
        sync()
        runs.append(time.perf_counter() - start)
    return warm, runs


def recipe_step(cfg, actor, critic, loss_fn, optim, compile_kwargs: dict | None):
    """``make_update`` as the recipe builds it: one clip group per network, the config's norm."""
    clip_groups = [list(actor.parameters()), list(critic.parameters())]
    return make_update(
        loss_fn, optim, clip_groups, cfg.optim.max_grad_norm, compile_kwargs=compile_kwargs
    )


def compiled_step(args, device):
    """``compile.step`` as the recipe builds it (eager with ``--eager``: a machine without a C++
    compiler), with its config, loss and batch."""
    cfg, actor, critic, loss, batch = build(args.setting, device)
    optim = make_optimizer(loss.parameters(), lr=3e-4, eps=1e-5, tensor_lr=not args.eager)
    step = recipe_step(cfg, actor, critic, loss, optim, None if args.eager else {})
    return cfg, loss, step, batch


def loop_against_step(args, device, sync) -> dict[str, float]:
    """The recipe loop and the compiled step it calls, timed in the same process, alternating:
    ms per update, median of ``--updates``. The step runs over the minibatches the loop would
    take, made beforehand (the same entries and structure, so the same compiled graph)."""
    cfg, loss, step, batch = compiled_step(args, device)
    keys = minibatch_keys(loss)
    collected = as_collected(batch)
    ready = [
        minibatch
        for _ in range(cfg.optim.epochs)
        for minibatch in minibatches_of(collected, cfg.optim.minibatch_size, keys)
    ]
    loop = recipe_loop(cfg, loss, step, batch)
    timed(step, ready, 1, sync)  # the compile first
    timed(lambda _: loop(), [None], 1, sync)
    steps, loops = [], []
    narrowed = not args.all_guards and not args.eager
    with narrow_compiled_guards() if narrowed else contextlib.nullcontext():
        for _ in range(args.updates):  # alternating: a drifting machine favours neither
            steps += timed(step, ready, 1, sync)[1]
            loops += timed(lambda _: loop(), [None], 1, sync)[1]
    return {
        "steps": len(ready),
        "step_ms": 1e3 * statistics.median(steps),
        "loop_ms": 1e3 * statistics.median(loops),
        "narrowed_guards": narrowed,
    }


def step_against_whole(args, device, sync) -> dict[str, float | bool]:
    """``compile.step`` (the gradient computation compiled, ``zero_grad`` and Adam's step
    eager) against ``torch.compile`` of the whole eager step, in one process, alternating over
    the same minibatches from the same initial weights: ms per update, median of
    ``--updates``, and whether both left bit-identical parameters."""
    steps, losses = {}, {}
    for name in ("compile.step", "compile.step, whole"):
        torch.manual_seed(0)
        cfg, actor, critic, loss, batch = build(args.setting, device)
        optim = make_optimizer(loss.parameters(), lr=3e-4, eps=1e-5, tensor_lr=True)
        whole = name == "compile.step, whole"
        step = recipe_step(cfg, actor, critic, loss, optim, None if whole else {})
        steps[name] = (torch.compile(step) if whole else step, minibatches(cfg, batch))
        losses[name] = loss
    for step, batches in steps.values():
        timed(step, batches, 1, sync)  # the compiles, and one update each from the same start
    times = {name: [] for name in steps}
    for i in range(args.updates):
        for name in sorted(steps, reverse=bool(i % 2)):
            step, batches = steps[name]
            times[name] += timed(step, batches, 1, sync)[1]
    a, b = (list(loss.parameters()) for loss in losses.values())
    return {
        **{f"{name} ms": 1e3 * statistics.median(t) for name, t in times.items()},
        "identical parameters": all(torch.equal(x, y) for x, y in zip(a, b)),
    }


def main() -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--setting", choices=["standard", "paper"], default="standard")
    parser.add_argument("--updates", type=cli.count, default=5)
    parser.add_argument("--threads", type=cli.count, default=1)
    parser.add_argument("--device", type=cli.device, default="cpu")
    parser.add_argument("--json", action="store_true", help="only the loop against the step")
    parser.add_argument("--eager", action="store_true", help="--json with the eager step")
    parser.add_argument(
        "--all-guards", action="store_true", help="--json checking every guard of the step"
    )
    parser.add_argument(
        "--whole", action="store_true", help="compile.step against the whole step compiled"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    if args.whole:
        print(json.dumps(step_against_whole(args, device, sync)))
        return
    if args.json:
        print(json.dumps(loop_against_step(args, device, sync)))
        return

    cfg, actor, critic, loss, batch = build(args.setting, device)
    batches = minibatches(cfg, batch)
    print(
        f"one update of experiment={args.setting}: {cfg.optim.epochs} epochs x "
        f"{len(batches) // cfg.optim.epochs} minibatch(es) of {cfg.optim.minibatch_size}, "
        f"{args.threads} thread(s), {device}; ms per update, median of {args.updates}"
    )
    print("| variant | " + " | ".join(PARTS) + " | total | warm-up update (s) |")
    print("|---|" + "---:|" * (len(PARTS) + 2))
    optim = make_optimizer(loss.parameters(), lr=3e-4, eps=1e-5, tensor_lr=False)
    split_update(cfg, actor, critic, loss, optim, batches, dict.fromkeys(PARTS, 0.0))
    runs = []
    for _ in range(args.updates):
        timings = dict.fromkeys(PARTS, 0.0)
        split_update(cfg, actor, critic, loss, optim, batches, timings)
        runs.append(timings)
    med = {p: 1e3 * statistics.median(r[p] for r in runs) for p in PARTS}
    total = 1e3 * statistics.median(sum(r.values()) for r in runs)
    print(f"| eager, split | {' | '.join(f'{med[p]:.1f}' for p in PARTS)} | {total:.1f} | |")

    blank = " | ".join("" for _ in PARTS)
    for name in ("eager", "compile.loss", "compile.step", "compile.step, whole", "arithmetic"):
        cfg, actor, critic, loss, batch = build(args.setting, device)
        batches = minibatches(cfg, batch)
        optim = make_optimizer(loss.parameters(), lr=3e-4, eps=1e-5, tensor_lr=True)
        if name == "arithmetic":
            step = arithmetic_step(actor, critic, optim)
        else:
            loss_fn = torch.compile(loss) if name == "compile.loss" else loss
            step = recipe_step(
                cfg, actor, critic, loss_fn, optim, {} if name == "compile.step" else None
            )
            step = torch.compile(step) if name == "compile.step, whole" else step
        warm, times = timed(step, batches, args.updates, sync)
        print(f"| {name} | {blank} | {1e3 * statistics.median(times):.1f} | {warm:.1f} |")
    both = loop_against_step(args, device, sync)
    print(
        f"| recipe loop (train_epochs) | {blank} | {both['loop_ms']:.1f} | |\n\n"
        f"The recipe loop against its compiled step over ready minibatches, alternating in "
        f"this process: {both['loop_ms']:.1f} ms against {both['step_ms']:.1f} ms "
        f"({both['loop_ms'] / both['step_ms']:.2f}x; target <= 1.15x)."
    )


if __name__ == "__main__":
    main()
