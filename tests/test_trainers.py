"""PPO-UE through TorchRL's config-driven trainers: PPOTrainer, A2CTrainer, ReinforceTrainer.

``torchrl_ue.trainers`` imports TorchRL's trainer configs, which register ``logger/csv``,
``loss/a2c`` and others in Hydra's global ConfigStore; the recipe's own config groups of those
names would then be merged with TorchRL's schemas. So this module imports it inside each test
and restores the ConfigStore afterwards, and the other tests of the worker process never see it.
"""

from __future__ import annotations

import copy
import csv
import importlib
import subprocess
import sys
from functools import partial
from pathlib import Path

import pytest
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.objectives import A2CLoss, ClipPPOLoss, ReinforceLoss
from torchrl.record.loggers import CSVLogger

from recipes.builders.factories import make_actor_for as build_actor
from recipes.builders.factories import make_critic_for as build_critic
from recipes.builders.factories import make_env
from tests.test_collection import expected_tau
from torchrl_ue import ThresholdScheduler, UncertaintyGate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def ue():
    """``torchrl_ue.trainers``, with Hydra's ConfigStore as it was before, after the test."""
    repo = ConfigStore.instance().repo
    saved = copy.deepcopy(repo)
    yield importlib.import_module("torchrl_ue.trainers")
    repo.clear()
    repo.update(saved)


FRAMES, BATCHES = 64, 5
LOSSES = {"ppo": ClipPPOLoss, "a2c": A2CLoss, "reinforce": ReinforceLoss}
ENVS = {"pendulum": ("Pendulum-v1", 200), "hopper": ("Hopper-v5", 1000)}
POLICY = OmegaConf.create(
    {"hidden": [16], "activation": "tanh", "head_gain": 1.0, "distribution": "normal",
     "std": "learned", "log_std_init": 0.0}
)  # fmt: skip
CRITIC = OmegaConf.create({"hidden": [16], "activation": "tanh"})


def trainer_for(ue, algorithm, env, tmp_path, *, collector_cls=Collector, seed=0, **kwargs):
    name, horizon = ENVS[env]
    torch.manual_seed(seed)
    make = partial(make_env, name, 2, horizon, seed=seed)
    collector = partial(
        collector_cls,
        make if collector_cls is Collector else [make, make],
        frames_per_batch=FRAMES,
        total_frames=FRAMES * BATCHES,
        auto_register_policy_transforms=False,
    )
    loss_kwargs = {} if algorithm == "reinforce" else {"critic_coeff": 0.5}
    return ue.make_ue_trainer(
        algorithm,
        uncertainty=0.5,
        actor_network=partial(build_actor, name, horizon, POLICY),
        critic_network=partial(build_critic, name, horizon, CRITIC),
        collector=collector,
        loss_module=partial(LOSSES[algorithm], **loss_kwargs),
        optimizer=partial(torch.optim.Adam, lr=1e-2),
        frame_skip=1,
        optim_steps_per_batch=1,
        num_epochs=2,
        progress_bar=False,
        logger=CSVLogger("ue", log_dir=str(tmp_path)),
        log_interval=0,
        **kwargs,
    )


def record_batches(trainer) -> list[dict]:
    """Checks each collected batch as the trainer receives it (tau_k from the scheduler)."""
    seen = []

    def check(batch):
        stats = trainer.threshold_scheduler.stats
        seen.append(
            {
                "k": stats["k"],
                "tau": stats["tau"],
                "mask_matches": torch.equal(batch["ue_explore"], batch["ue_ratio"] >= stats["tau"]),
                "stamps": batch["ue_batch"].unique().tolist(),
                "next_tau_ranked": trainer.gate.tau.item()
                == pytest.approx(expected_tau(batch["ue_ratio"], "0.5")),
            }
        )
        return batch

    trainer.register_op("batch_process", check)
    return seen


def logged(tmp_path: Path, name: str) -> list[float]:
    files = list(tmp_path.rglob(f"{name}.csv"))
    assert files, f"{name} never reached the logger"
    with files[0].open() as f:
        return [float(row[1]) for row in csv.reader(f) if row]


@pytest.mark.parametrize("env", sorted(ENVS))
@pytest.mark.parametrize("algorithm", ["a2c", "ppo", "reinforce"])
def test_each_trainer_runs_ppo_ue_and_logs_pu_and_tau(ue, algorithm, env, tmp_path):
    trainer = trainer_for(ue, algorithm, env, tmp_path)
    assert trainer.loss_module.actor_network is trainer.gate.actor  # one actor, trained and gated
    assert trainer.threshold_scheduler.gate is trainer.gate
    actor_before = [p.detach().clone() for p in trainer.gate.actor.parameters()]
    seen = record_batches(trainer)
    trainer.train()
    assert [s["k"] for s in seen] == list(range(BATCHES))
    assert all(s["mask_matches"] and s["next_tau_ranked"] for s in seen)
    assert [s["stamps"] for s in seen] == [[k] for k in range(BATCHES)]
    # batches 0 and 1 explore everywhere (rule 6); tau moves from batch 2 on
    assert seen[0]["tau"] == seen[1]["tau"] == 0.0 and seen[2]["tau"] > 0.0
    assert any(not torch.equal(p, q) for p, q in zip(trainer.gate.actor.parameters(), actor_before))
    pu = logged(tmp_path, "ue_posterior_uncertainty")
    taus = logged(tmp_path, "ue_tau")
    assert len(pu) == len(taus) == BATCHES and max(taus) > 0.0
    assert pu[:2] == [1.0, 1.0] and all(0.0 <= x <= 1.0 for x in pu)


def test_multi_process_collector_gets_the_whole_gate_after_each_batch(ue, tmp_path):
    trainer = trainer_for(ue, "ppo", "pendulum", tmp_path, collector_cls=MultiSyncCollector)
    seen = record_batches(trainer)
    trainer.train()
    # workers gated with the trainer's tau_k and k: only if the weight update carried them
    assert all(s["mask_matches"] for s in seen) and seen[2]["tau"] > 0.0
    assert [s["stamps"] for s in seen] == [[k] for k in range(BATCHES)]


def test_the_trainers_checkpoint_restores_tau_snapshot_and_counters(ue, tmp_path):
    path = tmp_path / "trainer.pt"
    trainer = trainer_for(
        ue, "ppo", "pendulum", tmp_path, save_trainer_file=path, save_trainer_interval=1
    )
    trainer.train()
    gate, sched = trainer.gate, trainer.threshold_scheduler
    fresh = trainer_for(ue, "ppo", "pendulum", tmp_path / "fresh", seed=1)
    assert float(fresh.gate.tau) == 0.0 and int(fresh.threshold_scheduler.k) == 0
    fresh.load_from_file(path)
    assert float(fresh.gate.tau) == float(gate.tau) > 0.0
    assert int(fresh.gate.k) == int(gate.k) == BATCHES
    assert int(fresh.threshold_scheduler.k) == int(sched.k) == BATCHES
    for p, q in zip(fresh.gate.prev_actor.parameters(), gate.prev_actor.parameters()):
        assert torch.equal(p, q)
    fresh.collector.shutdown()


def test_a_loss_on_another_actor_is_refused(ue, tmp_path):
    name, horizon = ENVS["pendulum"]
    gate = UncertaintyGate(build_actor(name, horizon, POLICY))
    other = build_actor(name, horizon, POLICY)
    critic = build_critic(name, horizon, CRITIC)
    sched = ThresholdScheduler(gate, 0.9)
    collector = Collector(
        partial(make_env, name, 2, horizon), gate, frames_per_batch=FRAMES, total_frames=FRAMES,
        postproc=sched, auto_register_policy_transforms=False,
    )  # fmt: skip
    loss = ClipPPOLoss(other, critic)
    kwargs = {"total_frames": FRAMES, "frame_skip": 1, "optim_steps_per_batch": 1,
              "optimizer": torch.optim.Adam(loss.parameters())}  # fmt: skip
    try:
        with pytest.raises(ValueError, match="another actor.*actor_network=gate.actor"):
            ue.PPOUETrainer(
                gate=gate, scheduler=sched, collector=collector, loss_module=loss, **kwargs
            )
        with pytest.raises(ValueError, match="another gate"):
            ue.PPOUETrainer(
                gate=gate,
                scheduler=ThresholdScheduler(UncertaintyGate(other), 0.9),
                collector=collector,
                loss_module=ClipPPOLoss(gate.actor, critic),
                **kwargs,
            )
    finally:
        collector.shutdown()


REGISTERED = """
from hydra.core.config_store import ConfigStore
repo = ConfigStore.instance().repo["trainer"]
assert not any(name.endswith("_ue.yaml") for name in repo)  # TorchRL's alone, before
import torchrl_ue.trainers
for name in ("ppo_ue.yaml", "a2c_ue.yaml", "reinforce_ue.yaml"):
    node = repo[name].node
    assert node.uncertainty == 0.96 and node.eps == 1e-8, name
    assert node._target_.startswith("torchrl_ue.trainers.make_"), name
print(sorted(name for name in repo if name.startswith(("ppo", "a2c", "reinforce"))))
"""


def test_importing_the_module_registers_the_configs_in_torchrls_trainer_group():
    done = subprocess.run(
        [sys.executable, "-c", "import torchrl.trainers.algorithms.configs\n" + REGISTERED],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    names = done.stdout.strip().splitlines()[-1]
    for name in ("ppo.yaml", "ppo_ue.yaml", "a2c.yaml", "a2c_ue.yaml", "reinforce_ue.yaml"):
        assert repr(name) in names


def test_the_hydra_entry_point_trains_through_ppo_trainer(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable, "recipes/ppo_ue_trainer.py", "env.name=Pendulum-v1",
        "env.max_episode_steps=200", "env.num_envs=2", "frames_per_batch=128",
        "minibatch_size=64", "trainer.optim_steps_per_batch=2", "trainer.num_epochs=1",
        "trainer.total_frames=512", "trainer.log_interval=0", "trainer.progress_bar=false",
        f"hydra.run.dir={out}",
    ]  # fmt: skip
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    pu = logged(out, "ue_posterior_uncertainty")
    assert len(pu) == 4 and logged(out, "ue_tau")[2] > 0.0
    assert (out / "trainer.pt").exists()


BOTH_APPS = """
import runpy, sys
recipe_argv, trainer_argv = sys.argv[1:3], sys.argv[3:]

def run(script, argv):
    sys.argv = [script, *argv]
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as exit_info:
        assert exit_info.code in (0, None), (script, exit_info.code)

run("recipes/ppo_ue.py", [recipe_argv[0] + "/first", *recipe_argv[1:]])   # before the trainer app
run("recipes/ppo_ue_trainer.py", trainer_argv)                          # registers TorchRL's configs
run("recipes/ppo_ue.py", [recipe_argv[0] + "/second", *recipe_argv[1:]])  # and after it
print("both apps ran")
"""


def test_the_recipe_and_the_trainer_app_share_one_process_in_either_order(tmp_path):
    recipe = [f"hydra.run.dir={tmp_path}/recipe", "experiment=smoke"]
    trainer = [
        "env.name=Pendulum-v1", "env.max_episode_steps=200", "env.num_envs=2",
        "frames_per_batch=128", "minibatch_size=64", "trainer.optim_steps_per_batch=2",
        "trainer.num_epochs=1", "trainer.total_frames=256", "trainer.progress_bar=false",
        "test.episodes=2", "test.max_steps=20", f"hydra.run.dir={tmp_path}/trainer",
    ]  # fmt: skip
    cmd = [sys.executable, "-c", BOTH_APPS, *recipe, *trainer]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().endswith("both apps ran")
    for order in ("first", "second"):
        config = (tmp_path / "recipe" / order / "config.yaml").read_text()
        assert "name: clip_ppo" in config and "backend: csv" in config  # the recipe's own
        assert len((tmp_path / "recipe" / order / "metrics.csv").read_text().splitlines()) == 5
    assert (tmp_path / "trainer" / "trainer.pt").exists()
