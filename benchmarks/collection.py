"""One collector worker's batch split into the layers it is built of, each layer timed on top
of the one below it, in one process, after a warm-up, with the recipe's own builders.

    python benchmarks/collection.py                  # experiment=standard: 1,024 frames of 4 envs
    python benchmarks/collection.py --envs 8 --json  # one JSON line

Layers, each stepping its own copy of the same vector env (``make_env``: Walker2d-v5 sub-envs
in gymnasium's ``SyncVectorEnv``) for ``--frames`` frames, the four alternating batch by batch:

- ``gymnasium``: ``SyncVectorEnv.step`` alone, finished sub-envs reset through its
  ``reset_mask``; actions drawn from a standard normal, what the recipe's initial policy draws
  (the floor ``benchmarks/throughput.py`` sets collection against);
- ``TorchRL env``: ``SyncGymEnv.step_and_maybe_reset`` with the same kind of actions set in the
  carried TensorDict: the conversions to tensors, ``EnvBase.step``, ``step_mdp`` and the partial
  resets;
- ``compiled gate``: the recipe's policy (``CompiledOnInputs`` over ``UncertaintyGate``, as
  ``compile.policy`` builds it, its guards narrowed as a worker's are after its first batch)
  choosing each step's actions before that env step;
- ``Collector``: TorchRL's ``Collector`` over the same env and policy, as ``make_collector``
  configures it: its per-step bookkeeping (trajectory ids, the step written into its buffer).

Beside them, in the same rotation, what ``SyncGymEnv`` stands for: ``GymWrapper`` over the same
vector env with ``DoubleToFloat``, ``StepCounter`` and ``RewardSum`` (the same keys and values,
``tests/test_vector_env.py``) stepped as the ``TorchRL env`` layer is.

Prints ms per batch and µs per step (medians over ``--batches``) and what each layer adds.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from torchrl.collectors import Collector
from torchrl.envs import Compose, DoubleToFloat, GymWrapper, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from recipes.builders.compiled_policy import CompiledOnInputs
from recipes.builders.factories import make_env, make_models
from recipes.builders.settle import narrow_compiled_guards
from recipes.checks import cli
from recipes.ppo_ue import CONFIGS
from torchrl_ue import UncertaintyGate

LAYERS = ("gymnasium", "TorchRL env", "compiled gate", "Collector")
# timed beside the layers, in their rotation: the stock TorchRL env stack SyncGymEnv replaces
STOCK_ENV = "GymWrapper + transforms"


def stock_env(name: str, envs: int, horizon: int, seed: int) -> TransformedEnv:
    """``GymWrapper`` with the three transforms whose outputs ``SyncGymEnv`` gives itself, over
    the vector env ``make_env`` builds (the same sub-envs, TorchRL resetting them), so that
    only the TorchRL layer differs."""
    venv = make_env(name, envs, horizon).venv
    env = TransformedEnv(
        GymWrapper(venv, device="cpu"), Compose(DoubleToFloat(), StepCounter(), RewardSum())
    )
    env.set_seed(seed)
    return env


def layers(envs: int, frames: int, seed: int = 0) -> tuple[dict, int]:
    """``({layer: a function that collects one batch of frames}, steps a batch)``, built as the
    recipe builds a worker of ``experiment=standard``."""
    with initialize_config_dir(CONFIGS, version_base="1.3"):
        cfg = compose("config", overrides=["experiment=standard", "env=walker2d"])
    name, horizon = cfg.env.name, int(cfg.env.max_episode_steps)
    torch.manual_seed(seed)
    actor, _, _ = make_models(cfg, critic=False)
    policy = CompiledOnInputs(UncertaintyGate(actor, eps=cfg.ue.eps), mode=cfg.compile.mode)
    steps = frames // envs
    rng = np.random.default_rng(seed)

    venv = make_env(name, envs, horizon, seed=seed).venv
    action_dim = venv.single_action_space.shape[-1]

    def gymnasium() -> None:
        for _ in range(steps):
            _, _, terminated, truncated, _ = venv.step(rng.standard_normal((envs, action_dim)))
            done = terminated | truncated
            if done.any():
                venv.reset(options={"reset_mask": done})

    def stepping(act: Callable, make: Callable = make_env) -> Callable[[], None]:
        """A batch of ``step_and_maybe_reset`` on an env of its own (``make``'s), ``act``
        setting each step's action in the carried TensorDict."""
        env = make(name, envs, horizon, seed=seed)
        carried = env.reset()

        def batch() -> None:
            nonlocal carried
            for _ in range(steps):
                _, carried = env.step_and_maybe_reset(act(carried))

        return batch

    def normal_actions(tensordict):
        return tensordict.set("action", torch.randn(envs, action_dim))

    collector = Collector(
        lambda: make_env(name, envs, horizon, seed=seed),
        policy,
        frames_per_batch=steps * envs,
        total_frames=-1,
        env_device="cpu",
        policy_device="cpu",
        storing_device="cpu",
        auto_register_policy_transforms=False,
    )
    batches = iter(collector)

    def collect() -> None:
        next(batches)

    runs = (gymnasium, stepping(normal_actions), stepping(policy), collect)
    return {**dict(zip(LAYERS, runs)), STOCK_ENV: stepping(normal_actions, stock_env)}, steps


def measure(envs: int, frames: int, batches: int) -> dict:
    """Median seconds per batch of each layer, the layers alternating batch by batch."""
    runs, steps = layers(envs, frames)
    seconds = {layer: [] for layer in runs}
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for run in runs.values():  # the gate's one trace, the first resets, the first writes
            run()
            run()
        with narrow_compiled_guards():
            for _ in tqdm(range(batches), desc="batches", unit="round", delay=1):
                for layer, run in runs.items():
                    start = time.perf_counter()
                    run()
                    seconds[layer].append(time.perf_counter() - start)
    return {
        "envs": envs,
        "steps": steps,
        "batches": batches,
        "ms_per_batch": {k: 1e3 * statistics.median(v) for k, v in seconds.items()},
    }


def main() -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=cli.count, default=4, help="sub-envs of the worker")
    parser.add_argument("--frames", type=cli.count, default=1024, help="frames per batch")
    parser.add_argument("--batches", type=cli.count, default=15)
    parser.add_argument("--json", action="store_true", help="one JSON line")
    args = parser.parse_args()
    if args.frames < args.envs:
        parser.error(f"--frames ({args.frames}) is less than --envs ({args.envs})")
    torch.set_num_threads(1)
    result = measure(args.envs, args.frames, args.batches)
    if args.json:
        print(json.dumps(result))
        return
    ms, steps = result["ms_per_batch"], result["steps"]
    floor = ms["gymnasium"]
    print(
        f"\none collector worker: {steps} steps of {args.envs} Walker2d-v5 envs a batch, one "
        f"thread; medians of {args.batches} batches"
    )
    print("| layer | ms a batch | µs a step | added, µs a step | against gymnasium |")
    print("|---|---:|---:|---:|---:|")
    below = 0.0
    for layer in LAYERS:
        added = "" if layer == "gymnasium" else f"{1e3 * (ms[layer] - below) / steps:.0f}"
        print(
            f"| {layer} | {ms[layer]:.1f} | {1e3 * ms[layer] / steps:.0f} | {added} "
            f"| {ms[layer] / floor:.2f}x |"
        )
        below = ms[layer]
    stock = ms[STOCK_ENV]
    print(
        f"\ninstead of SyncGymEnv, {STOCK_ENV} (DoubleToFloat, StepCounter, RewardSum): "
        f"{stock:.1f} ms a batch, {stock / ms['TorchRL env']:.2f}x the TorchRL env layer, "
        f"{stock / floor:.2f}x gymnasium"
    )
    print("\nThe whole run's phases against their floors: python benchmarks/throughput.py")


if __name__ == "__main__":
    main()
