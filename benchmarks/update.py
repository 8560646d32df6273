"""The cost of one PPO update of ``experiment=paper`` (80 epochs over a full 2,048-frame batch),
split into its parts, against a plain-PyTorch floor of the same arithmetic.

    python benchmarks/update.py                     # 1 thread (the sweep's setting), 5 updates each
    python benchmarks/update.py --threads 2 --updates 3 --compile
    python benchmarks/update.py --versus tanh_torch     # FastTanh against nn.Tanh
    python benchmarks/update.py --threads 2 --fused     # FusedClipPPOLoss against ClipPPOLoss
    python benchmarks/update.py --threads 2 --fused --critic-process
    python benchmarks/update.py --fused --autograd      # this epoch body against session 8's

Variants, alternated update by update, on the same synthetic batch (the cost of the
arithmetic does not depend on the values) and the recipe's own models:

- ``recipe``: the recipe's epoch body (``ClipPPOLoss`` forward, sum of the loss terms,
  finiteness guard, backward, grad clip per network, Adam, the per-epoch logging reads);
- ``recipe, compiled loss``: the same with ``torch.compile(loss_module)`` (``--compile``);
- ``recipe, fused loss``: the same epoch body with ``FusedClipPPOLoss`` (``--fused``; the
  recipe's default, ``loss.fused=auto``), on copies of the same models, its gradients from
  ``forward_backward``; with ``--autograd`` also session 8's body (``forward`` and
  ``backward()``, torch's ``zero_grad`` / ``clip_grad_norm_`` / ``Adam.step``);
- ``plain torch``: the same networks, loss and optimiser written as bare tensor code
  (no TensorDict, no distribution object): the floor any library pays;
- ``recipe, fused loss, critic process`` (``--critic-process``): the recipe's default update,
  the actor's epochs here at one thread and the critic's in a
  :class:`critic_process.CriticProcess` at one (whatever ``--threads`` says).

Prints ms per update (median, min, max) and, for the recipe, the split of an epoch into
loss and gradients / clip / step / logging reads.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

from epochs import loss_and_gradients, loss_sum  # noqa: E402
from factories import make_actor, make_critic, make_env, make_loss, make_obs_norm  # noqa: E402
from guards import require_finite  # noqa: E402
from lean_optim import adam_step, clip_grad_norm_, zero_grad  # noqa: E402

BATCH = 2048


def build(seed: int = 0, activation: str = "tanh", fused: bool = False):
    cfg = OmegaConf.load(ROOT / "configs" / "config.yaml")
    for key in ("defaults", "hydra"):  # the groups are merged by hand below
        cfg.pop(key)
    for part in ("env/walker2d.yaml", "loss/clip_ppo.yaml", "experiment/paper.yaml"):
        extra = OmegaConf.load(ROOT / "configs" / part)
        if part.startswith(("env", "loss")):
            extra = OmegaConf.create({part.split("/")[0]: extra})
        cfg = OmegaConf.merge(cfg, extra)
    cfg.policy.activation = cfg.critic.activation = activation
    cfg.loss.fused = fused
    torch.manual_seed(seed)
    env = make_env("Walker2d-v5", 1, 512)
    obs_norm = make_obs_norm(env)
    actor = make_actor(cfg.policy, env, obs_norm)
    critic = make_critic(cfg.critic, env, obs_norm)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.full_action_spec_unbatched["action"].shape[-1]
    env.close()
    loss = make_loss(cfg.loss, actor, critic)
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(BATCH, obs_dim, generator=g)
    with torch.no_grad():
        td = actor(TensorDict({"observation": obs}, [BATCH]))
    batch = TensorDict(
        {
            "observation": obs,
            "action": td["loc"] + td["scale"] * torch.randn(BATCH, act_dim, generator=g),
            "advantage": torch.randn(BATCH, 1, generator=g),
            "value_target": torch.randn(BATCH, 1, generator=g),
        },
        [BATCH],
    )
    with torch.no_grad():
        dist = actor.get_dist(batch.clone())
        batch["action_log_prob"] = dist.log_prob(batch["action"])
    return cfg, actor, critic, loss, batch


def recipe_update(cfg, actor, critic, loss_module, batch, optim, timings=None, autograd=False):
    """The epoch body of recipes/ppo_ue.py, optionally timing its parts; ``autograd``: session
    8's body instead (the loss's forward then ``backward()`` even where it has
    ``forward_backward``, torch's own ``zero_grad``, ``clip_grad_norm_`` and ``Adam.step``)."""
    clip_groups = [list(actor.parameters()), list(critic.parameters())]
    keys = [k for k in ("loss_objective", "loss_critic", "kl_approx", "clip_fraction", "entropy")]
    clock = time.perf_counter
    clip = torch.nn.utils.clip_grad_norm_ if autograd else clip_grad_norm_
    step = (lambda o: o.step()) if autograd else adam_step
    for _ in range(cfg.optim.epochs):
        t0 = clock()
        if autograd:
            optim.zero_grad()
            terms = loss_module(batch)
            loss_sum(terms).backward()
        else:
            zero_grad(optim)
            terms = loss_and_gradients(loss_module, batch)
        require_finite(0, "loss", loss_sum(terms).detach())
        t1 = clock()
        for params in clip_groups:
            clip(params, cfg.optim.max_grad_norm)
        t2 = clock()
        step(optim)
        t3 = clock()
        for key in keys:
            if key in terms.keys():
                terms[key].detach().mean().item()
        t4 = clock()
        if timings is not None:
            for name, dt in zip(
                ("loss and gradients", "clip", "step", "logging reads"),
                (t1 - t0, t2 - t1, t3 - t2, t4 - t3),
            ):
                timings[name] = timings.get(name, 0.0) + dt


def plain_update(cfg, actor, critic, batch, optim):
    """The same update as bare tensor code: the floor."""
    loc_net = actor.module[0].module  # Sequential(obs_norm, mlp, scale)
    value_net = critic.module
    obs, action = batch["observation"], batch["action"]
    old_logp = batch["action_log_prob"]
    adv = batch["advantage"].squeeze(-1)
    target = batch["value_target"]
    clip = float(cfg.loss.clip_epsilon)
    params = [list(actor.parameters()), list(critic.parameters())]
    for _ in range(cfg.optim.epochs):
        loc, scale = loc_net(obs)
        logp = torch.distributions.Normal(loc, scale, validate_args=False).log_prob(action).sum(-1)
        ratio = (logp - old_logp).exp()
        a = (adv - adv.mean()) / adv.std().clamp_min(1e-6)
        objective = -torch.min(ratio * a, ratio.clamp(1 - clip, 1 + clip) * a).mean()
        critic_loss = float(cfg.loss.critic_coeff) * (value_net(obs) - target).pow(2).mean()
        optim.zero_grad()
        (objective + critic_loss).backward()
        for group in params:
            torch.nn.utils.clip_grad_norm_(group, cfg.optim.max_grad_norm)
        optim.step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--compile", action="store_true", help="also time a compiled loss")
    parser.add_argument(
        "--activation", default="tanh", help="policy/critic activation (tanh, tanh_torch, ...)"
    )
    parser.add_argument("--versus", default=None, help="a second activation, alternated")
    parser.add_argument("--fused", action="store_true", help="also time FusedClipPPOLoss")
    parser.add_argument(
        "--autograd",
        action="store_true",
        help="with --fused: also session 8's epoch body (forward + backward(), torch's optimizer "
        "calls)",
    )
    parser.add_argument(
        "--critic-process",
        action="store_true",
        help="also time the recipe's default: the critic's epochs in a second process",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    cfg, actor, critic, loss_module, batch = build(activation=args.activation)
    optim = torch.optim.Adam(
        loss_module.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True
    )
    variants = {
        f"recipe ({args.activation})": lambda: recipe_update(
            cfg, actor, critic, loss_module, batch, optim
        ),
        f"plain torch ({args.activation})": lambda: plain_update(cfg, actor, critic, batch, optim),
    }
    if args.versus:  # the same with another activation, alternated with the above
        cfg2, actor2, critic2, loss2, batch2 = build(activation=args.versus)
        optim2 = torch.optim.Adam(
            loss2.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True
        )
        variants[f"recipe ({args.versus})"] = lambda: recipe_update(
            cfg2, actor2, critic2, loss2, batch2, optim2
        )
        variants[f"plain torch ({args.versus})"] = lambda: plain_update(
            cfg2, actor2, critic2, batch2, optim2
        )
    if args.fused:
        cfg3, actor3, critic3, loss3, batch3 = build(activation=args.activation, fused=True)
        optim3 = torch.optim.Adam(
            loss3.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True
        )
        variants[f"recipe ({args.activation}), fused loss"] = lambda: recipe_update(
            cfg3, actor3, critic3, loss3, batch3, optim3
        )
        if args.autograd:
            variants[f"recipe ({args.activation}), fused loss, session 8's epoch"] = lambda: (
                recipe_update(cfg3, actor3, critic3, loss3, batch3, optim3, autograd=True)
            )
    critic_process = None
    if args.critic_process:
        from critic_process import CriticProcess
        from epochs import epoch_orders

        cfg4, actor4, critic4, _, batch4 = build(activation=args.activation, fused=True)
        actor_loss = make_loss(cfg4.loss, actor4, critic4, critic_term=False)
        optim4 = torch.optim.Adam(
            actor4.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True
        )
        critic_process = CriticProcess(cfg4, critic4, fused=True)

        def apart() -> None:
            threads = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                orders = epoch_orders(BATCH, cfg4.optim.epochs, cfg4.optim.minibatch_size)
                critic_process.start(batch4, orders, lr=cfg4.optim.lr)
                recipe_update(cfg4, actor4, critic4, actor_loss, batch4, optim4)
                critic_process.wait()
            finally:
                torch.set_num_threads(threads)

        variants[f"recipe ({args.activation}), fused loss, critic process"] = apart
    if args.compile:
        compiled = torch.compile(loss_module)
        start = time.perf_counter()
        recipe_update(cfg, actor, critic, compiled, batch, optim)
        print(f"compile + first update: {time.perf_counter() - start:.1f} s")
        variants[f"recipe ({args.activation}), compiled loss"] = lambda: recipe_update(
            cfg, actor, critic, compiled, batch, optim
        )
    for fn in variants.values():  # warm-up
        fn()
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(args.updates):
        for name, fn in variants.items():
            start = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - start) * 1e3)
    if critic_process is not None:
        critic_process.close()
    split: dict[str, float] = {}
    recipe_update(cfg, actor, critic, loss_module, batch, optim, timings=split)

    print(
        f"\n{torch.get_num_threads()} thread(s), {args.updates} updates of "
        f"{cfg.optim.epochs} epochs x {BATCH} samples\n"
    )
    print("| variant | ms/update median | min | max |\n|---|---:|---:|---:|")
    for name, values in times.items():
        print(
            f"| {name} | {statistics.median(values):.0f} | {min(values):.0f} | {max(values):.0f} |"
        )
    whole = sum(split.values())
    print(f"\n| recipe ({args.activation}) epoch part | ms/update | share |\n|---|---:|---:|")
    for name, value in split.items():
        print(f"| {name} | {value * 1e3:.0f} | {value / whole:.0%} |")


if __name__ == "__main__":
    main()
