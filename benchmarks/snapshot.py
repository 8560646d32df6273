"""What the snapshot's forward costs the compiled gate, and what one vmapped forward of both
networks would save: the actor's network and its snapshot's, as the recipe builds them for a
worker of ``experiment=standard``, compiled as the collector's policy is, one thread.

    python benchmarks/snapshot.py                  # 4 observations: one worker's vector step
    python benchmarks/snapshot.py --envs 8 --json  # one JSON line

``UncertaintyGate`` runs the actor (its network, then the distribution) and, for the action
distance ratio, the snapshot's network on the same observations. Timed here, each compiled,
alternating, guards narrowed as a worker's are:

- ``actor``: the actor's network alone (what a PPO policy without the gate runs);
- ``actor, then snapshot``: both networks one after the other, what the gate runs;
- ``vmap, stacked once``: both in one ``torch.vmap`` of ``torch.func.functional_call`` over
  parameters stacked beforehand (``torch.func.stack_module_state``): the saving a gate whose
  actor and snapshot kept their parameters in one stacked storage would see;
- ``vmap, stacked each call``: the same, the parameters stacked inside the call, as a gate must
  do when the trainer updates the actor's own parameters in place.

Also whether each vmapped call's outputs are bitwise those of the two forwards.
"""

from __future__ import annotations

import contextlib
import copy
import json
import statistics
import time

import torch
from hydra import compose, initialize_config_dir
from torch.func import functional_call, stack_module_state
from tqdm import tqdm

from recipes.builders.factories import make_models
from recipes.builders.settle import narrow_compiled_guards
from recipes.checks import cli
from recipes.ppo_ue import CONFIGS

VARIANTS = ("actor", "actor, then snapshot", "vmap, stacked once", "vmap, stacked each call")


def networks(seed: int = 0) -> tuple[torch.nn.Module, torch.nn.Module, int]:
    """The standard actor's network (observation norm, MLP, state-independent scale) and a
    snapshot of it one update behind (its parameters moved a little); the observation size."""
    with initialize_config_dir(CONFIGS, version_base="1.3"):
        cfg = compose("config", overrides=["experiment=standard", "env=walker2d"])
    torch.manual_seed(seed)
    actor, _, _ = make_models(cfg, critic=False)
    net = actor.module[0].module.requires_grad_(False)  # a worker's copy needs no gradients
    snapshot = copy.deepcopy(net)
    with torch.no_grad():
        for p in snapshot.parameters():
            p.add_(0.01 * torch.randn_like(p))
    obs_dim = next(m for m in net.modules() if isinstance(m, torch.nn.Linear)).in_features
    return net, snapshot, obs_dim


def variants(net: torch.nn.Module, snapshot: torch.nn.Module) -> dict:
    """``{variant: f(observation) -> (loc, scale[, the snapshot's loc])}``, uncompiled."""
    skeleton = copy.deepcopy(net).to("meta")  # functional_call's module: no storage of its own
    stacked = stack_module_state([net, snapshot])

    def both(params, buffers, observation):
        def one(p, b):
            return functional_call(skeleton, (p, b), (observation,))

        loc, scale = torch.vmap(one)(params, buffers)
        return loc[0], scale[0], loc[1]

    def actor(observation):
        return net(observation)

    def actor_then_snapshot(observation):
        loc, scale = net(observation)
        return loc, scale, snapshot(observation)[0]

    def vmap_stacked_once(observation):
        return both(*stacked, observation)

    def vmap_stacked_each_call(observation):
        return both(*stack_module_state([net, snapshot]), observation)

    runs = (actor, actor_then_snapshot, vmap_stacked_once, vmap_stacked_each_call)
    return dict(zip(VARIANTS, runs, strict=True))


def measure(envs: int, calls: int, repeats: int, compiled: bool = True) -> dict:
    """Median µs per call of each variant (``repeats`` rounds of ``calls`` calls, the variants
    alternating round by round) and whether the vmapped outputs are bitwise the two forwards'."""
    net, snapshot, obs_dim = networks()
    runs = variants(net, snapshot)
    if compiled:
        runs = {name: torch.compile(run) for name, run in runs.items()}
    observation = torch.randn(envs, obs_dim)
    micros = {name: [] for name in runs}
    with torch.no_grad():
        reference = runs["actor, then snapshot"](observation)
        bitwise = {
            name: all(map(torch.equal, runs[name](observation), reference)) for name in VARIANTS[2:]
        }
        for run in runs.values():  # the compiles, then a warm-up
            for _ in range(max(1, calls // 5)):
                run(observation)
        with narrow_compiled_guards() if compiled else contextlib.nullcontext():
            for _ in tqdm(range(repeats), desc="rounds", unit="round", delay=1):
                for name, run in runs.items():
                    start = time.perf_counter()
                    for _ in range(calls):
                        run(observation)
                    micros[name].append(1e6 * (time.perf_counter() - start) / calls)
    return {
        "envs": envs,
        "compiled": compiled,
        "us_per_call": {name: statistics.median(v) for name, v in micros.items()},
        "bitwise_equal": bitwise,
    }


def main() -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=cli.count, default=4, help="observations a call")
    parser.add_argument("--calls", type=cli.count, default=1000, help="calls a round")
    parser.add_argument("--repeats", type=cli.count, default=15, help="rounds")
    parser.add_argument("--eager", action="store_true", help="uncompiled (no C++ compiler)")
    parser.add_argument("--json", action="store_true", help="one JSON line")
    args = parser.parse_args()
    torch.set_num_threads(1)
    result = measure(args.envs, args.calls, args.repeats, compiled=not args.eager)
    if args.json:
        print(json.dumps(result))
        return
    us = result["us_per_call"]
    kind = "eager" if args.eager else "compiled"
    print(
        f"\nthe actor's and the snapshot's networks on {args.envs} observations, {kind}, one "
        f"thread; medians of {args.repeats} rounds of {args.calls} calls"
    )
    print("| variant | µs a call | beyond the actor alone, µs | bitwise the gate's two forwards |")
    print("|---|---:|---:|---|")
    for name in VARIANTS:
        same = result["bitwise_equal"].get(name)
        print(
            f"| {name} | {us[name]:.1f} | {us[name] - us['actor']:.1f} "
            f"| {'' if same is None else 'yes' if same else 'no'} |"
        )
    print("\nOne worker's batch split into its layers: python benchmarks/collection.py")


if __name__ == "__main__":
    main()
