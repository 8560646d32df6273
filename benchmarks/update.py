"""The cost of one PPO update of ``experiment=paper`` (80 epochs over a full 2,048-frame batch),
split into its parts, with the recipe's own builders and epoch body.

    python benchmarks/update.py                       # eager ClipPPOLoss, 1 thread
    python benchmarks/update.py --threads 2 --compile # also torch.compile of the loss

The epoch body is the recipe's: ``loss(batch)``, the sum of the ``loss_*`` terms,
``zero_grad()``, ``backward()``, ``clip_grad_norm_`` per network, ``Adam(fused=True).step()``.
Each part is timed with ``time.perf_counter`` around it (the CPU runs synchronously; on a GPU
each timestamp waits for the device), over ``--updates`` updates after one warm-up update (the
compile, when asked for, happens there). Prints milliseconds per update, median over updates.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from recipes.factories import make_loss, make_models, resolve_device
from recipes.ppo_ue import CONFIGS

BATCH = 2048
PARTS = ("forward", "zero_grad", "backward", "clip", "step")


def build(device: torch.device, seed: int = 0):
    """The recipe's actor, critic and loss on ``device``, and a batch shaped like a real one."""
    with initialize_config_dir(CONFIGS, version_base="1.3"):
        cfg = compose("config", overrides=["experiment=paper"])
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


def update(cfg, actor, critic, loss_fn, batch, optim, timings: dict[str, float]) -> None:
    clip_groups = [list(actor.parameters()), list(critic.parameters())]
    sync = torch.cuda.synchronize if batch.device.type == "cuda" else (lambda: None)
    clock = time.perf_counter
    for _ in range(cfg.optim.epochs):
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--compile", action="store_true", help="also torch.compile(loss)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    variants = {
        "ClipPPOLoss": False,
        **({"ClipPPOLoss, torch.compile": True} if args.compile else {}),
    }
    print(
        f"one update of experiment=paper: 80 epochs x {BATCH} samples, {args.threads} thread(s), "
        f"{device}; ms per update, median of {args.updates}"
    )
    print("| variant | " + " | ".join(PARTS) + " | total |")
    print("|---|" + "---:|" * (len(PARTS) + 1))
    for name, compiled in variants.items():
        cfg, actor, critic, loss, batch = build(device)
        loss_fn = torch.compile(loss) if compiled else loss
        optim = torch.optim.Adam(
            loss.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True
        )
        started = time.perf_counter()
        update(cfg, actor, critic, loss_fn, batch, optim, dict.fromkeys(PARTS, 0.0))  # warm-up
        warm_up = time.perf_counter() - started
        runs = []
        for _ in range(args.updates):
            timings = dict.fromkeys(PARTS, 0.0)
            update(cfg, actor, critic, loss_fn, batch, optim, timings)
            runs.append(timings)
        med = {p: 1e3 * statistics.median(r[p] for r in runs) for p in PARTS}
        total = 1e3 * statistics.median(sum(r.values()) for r in runs)
        cells = " | ".join(f"{med[p]:.1f}" for p in PARTS)
        print(f"| {name} | {cells} | {total:.1f} |   (warm-up update {warm_up:.1f} s)")


if __name__ == "__main__":
    main()
