"""End-to-end runs of recipes/ppo_ue.py on the smoke experiment (MuJoCo Walker2d-v5)."""

from __future__ import annotations

import math

import pytest
import torch
import yaml

from tests.recipe_helpers import (  # noqa: F401
    ROOT,
    TIME_COLUMNS,
    read_csv,
    recipe_module,
    run_recipe,
    run_recipe_here,
    run_sweep,
)


@pytest.mark.parametrize("loss", ["clip_ppo", "klpen_ppo", "a2c", "reinforce"])
def test_smoke_run_writes_all_outputs(tmp_path, loss):
    run_recipe_here(tmp_path, f"objective={loss}")
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2, 3, 4]
    assert [int(r["frames"]) for r in metrics] == [256, 512, 768, 1024]
    for column in (
        "train_return",
        "train_episodes",
        "uncertainty",
        "tau",
        "posterior_uncertainty",
        "explore_fraction",
        "ratio_median",
        *sorted(TIME_COLUMNS),
    ):
        assert column in metrics[0], column
    for row in metrics:  # the phases add up to (at most) the iteration's wall time
        phases = sum(float(row[c]) for c in ("time_collect", "time_update", "time_sync"))
        assert 0 < phases <= 256 / float(row["fps"]) * 1.001
        assert 0 < float(row["time_advantage"]) < float(row["time_update"])  # GAE, in update
    loss_columns = [c for c in metrics[0] if c.startswith("loss_")]
    assert loss_columns
    for row in metrics:
        assert all(math.isfinite(float(row[c])) for c in loss_columns)
        assert float(row["uncertainty"]) == 0.96
        assert 0.0 <= float(row["posterior_uncertainty"]) <= 1.0
    # docs/algorithm.md rule 6: batch 0 is plain PPO, the gate engages from the second threshold on
    assert float(metrics[0]["tau"]) == 0.0 and float(metrics[0]["posterior_uncertainty"]) == 1.0
    assert float(metrics[2]["tau"]) > 0.0
    assert float(metrics[1]["next_tau"]) == float(metrics[2]["tau"])

    tests = read_csv(tmp_path / "test.csv")
    assert [int(r["frames"]) for r in tests] == [512, 1024]
    assert all(int(r["test_episodes"]) == 2 and int(r["horizon"]) == 64 for r in tests)
    assert all(math.isfinite(float(r["test_return_mean"])) for r in tests)
    assert all(float(r["test_return_std"]) > 0 for r in tests)  # 2 episodes, 2 seeds

    config = yaml.safe_load((tmp_path / "config.yaml").read_text())
    assert config["loss"]["name"] == loss and config["env"]["name"] == "Walker2d-v5"
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert state["frames"] == 1024 and state["iteration"] == 4
    assert int(state["scheduler"]["k"]) == 4
    assert (tmp_path / "logs").is_dir()  # the TorchRL logger's own output


def test_the_tensorboard_logger_gets_pu_and_the_test_return(tmp_path):
    pytest.importorskip("tensorboard")  # the tensorboard extra, part of test
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_recipe_here(tmp_path, "log=tensorboard")
    (events,) = {p.parent for p in (tmp_path / "logs").rglob("events.out.tfevents.*")}
    scalars = EventAccumulator(str(events)).Reload()
    pu = scalars.Scalars("posterior_uncertainty")
    assert [e.step for e in pu] == [256, 512, 768, 1024] and pu[0].value == 1.0
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [e.value for e in pu] == pytest.approx(
        [float(r["posterior_uncertainty"]) for r in metrics]
    )
    assert [e.step for e in scalars.Scalars("test_return")] == [512, 1024]


def test_a_window_of_batches_ranks_tau_and_is_checkpointed(tmp_path):
    run_recipe_here(tmp_path, "ue.window=3")
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert state["scheduler"]["window_ratios"].shape == (2, 256)  # batches 3 and 4
    assert state["config"]["ue"]["window"] == 3
    metrics = read_csv(tmp_path / "metrics.csv")
    assert float(metrics[2]["tau"]) > 0.0 and metrics[1]["next_tau"] == metrics[2]["tau"]


def test_resume_continues_the_run_and_appends(tmp_path):
    run_recipe_here(tmp_path, "collector.total_frames=512", "policy.annealing_frames=1024")
    first = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    run_recipe_here(
        tmp_path, "collector.total_frames=1024", "policy.annealing_frames=1024", "resume=true"
    )
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2, 3, 4]
    assert [int(r["frames"]) for r in metrics] == [256, 512, 768, 1024]
    # the resumed batch was gated with the threshold the checkpoint held
    assert float(metrics[2]["tau"]) == pytest.approx(first["gate"]["tau"].item(), rel=1e-5)
    assert [int(r["frames"]) for r in read_csv(tmp_path / "test.csv")] == [512, 1024]
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert int(state["scheduler"]["k"]) == 4 and state["frames"] == 1024
    starts = read_csv(tmp_path / "provenance.csv")  # one row per start, at the frames it began
    assert [int(r["frames"]) for r in starts] == [0, 512]
    assert all(r["commit"] and r["torch"] == torch.__version__ and r["cpu"] for r in starts)
    assert all(r["head"] == r["commit"] for r in starts)  # nothing was committed in between


def test_refuses_to_overwrite_an_existing_run(tmp_path):
    run_recipe_here(
        tmp_path, "collector.total_frames=256", "eval.interval=256", "checkpoint.interval=256"
    )
    before = (tmp_path / "metrics.csv").read_text()
    proc = run_recipe_here(tmp_path, "collector.total_frames=256", check=False)
    assert proc.returncode != 0 and "resume=true" in proc.stderr
    assert (tmp_path / "metrics.csv").read_text() == before


def test_two_collector_workers_with_shared_normalisation(tmp_path):
    run_recipe_here(tmp_path, "collector.workers=2")
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["frames"]) for r in metrics] == [256, 512, 768, 1024]
    # workers gated with the trainer's threshold: the explore fraction is the PU it reports
    for row in metrics:
        assert float(row["explore_fraction"]) == pytest.approx(float(row["posterior_uncertainty"]))
    assert float(metrics[2]["posterior_uncertainty"]) < 1.0
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    actor_count = [v for k, v in state["gate"].items() if k.endswith("count") and "prev" not in k]
    critic_count = [v for k, v in state["critic"].items() if k.endswith("count")]
    assert actor_count[0].item() == critic_count[0].item() == 1024  # one shared normaliser


def test_pendulum_with_learned_std_and_tanh_normal(tmp_path):
    run_recipe_here(
        tmp_path,
        "env=pendulum",
        "policy.std=learned",
        "policy.distribution=tanh_normal",
        "device=cpu",
    )
    metrics = read_csv(tmp_path / "metrics.csv")
    assert len(metrics) == 4
    assert all(math.isfinite(float(r["loss_objective"])) for r in metrics)


def test_same_seed_gives_identical_csvs(tmp_path):
    from tests.recipe_helpers import TIME_COLUMNS as time_columns

    tables = []
    for name in ("a", "b"):
        run_recipe_here(tmp_path / name)
        metrics = [
            {k: v for k, v in row.items() if k not in time_columns}
            for row in read_csv(tmp_path / name / "metrics.csv")
        ]
        tables.append((metrics, read_csv(tmp_path / name / "test.csv")))
    assert tables[0] == tables[1]
    assert len(tables[0][0]) == 4 and len(tables[0][1]) == 2


def test_minibatches_full_batch_is_the_batch_itself_else_a_partition():
    from tensordict import TensorDict

    from recipes.builders.update import minibatches

    flat = TensorDict({"x": torch.arange(10)}, batch_size=[10])
    state = torch.get_rng_state()
    (whole,) = list(minibatches(flat, 10))
    assert whole is flat  # no copy for full-batch epochs
    assert torch.equal(torch.get_rng_state(), state)  # and no draw from the RNG
    parts = list(minibatches(flat, 4))
    assert [p.numel() for p in parts] == [4, 4, 2]
    assert sorted(torch.cat([p["x"] for p in parts]).tolist()) == list(range(10))


def test_minibatches_are_the_per_step_gathers_of_one_permutation_with_the_loss_keys():
    # gathered once per epoch and sliced: the same samples, in the same order, as indexing the
    # batch with each slice of the epoch's one randperm, carrying only what the loss reads
    from hydra import compose, initialize_config_dir
    from tensordict import TensorDict

    from recipes.builders.factories import make_loss, make_models
    from recipes.builders.update import minibatch_keys, minibatches

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=standard"])
    actor, critic, _ = make_models(cfg)
    loss = make_loss(cfg.loss, actor, critic)
    keys = minibatch_keys(loss)
    assert {"observation", "action", "action_log_prob", "advantage", "value_target"} <= set(keys)
    assert "ue_ratio" not in keys and ("next", "episode_reward") not in keys
    flat = TensorDict(
        {key: torch.randn(70, 3) for key in [*keys, "ue_ratio", ("next", "episode_reward")]},
        batch_size=[70],
    )
    torch.manual_seed(5)
    parts = list(minibatches(flat, 16, keys))
    torch.manual_seed(5)
    expected = [flat[idx] for idx in torch.randperm(70).split(16)]
    assert [p.numel() for p in parts] == [16, 16, 16, 16, 6]
    for part, want in zip(parts, expected, strict=True):
        assert set(part.keys(True, True)) == set(keys)
        for key in keys:
            assert torch.equal(part[key], want[key])


def test_provenance_names_the_loaded_code_not_a_later_checkout(monkeypatch):
    # a sweep worker imports the recipe once and keeps running that code after new commits:
    # `commit` is what the process loaded, `head` what the checkout holds at this start
    from recipes.runs import files as run_io

    monkeypatch.setattr(run_io, "_checked_out", lambda: "later00")
    row = run_io.provenance(4096)
    assert row["commit"] == run_io.LOADED_COMMIT != "later00"
    assert row["head"] == "later00" and row["frames"] == 4096


def _smoke_cfg(*overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        return compose("config", overrides=["experiment=smoke", *overrides])


@pytest.mark.parametrize(
    "loss, expected",
    [
        ("clip_ppo", "ClipPPOLoss"),
        ("klpen_ppo", "KLPENPPOLoss"),
        ("a2c", "A2CLoss"),
        ("reinforce", "ReinforceLoss"),
    ],
)
def test_the_losses_are_torchrls_own(loss, expected):
    import torchrl.objectives

    from recipes.builders.factories import make_loss, make_models

    cfg = _smoke_cfg(f"objective={loss}")
    actor, critic, _ = make_models(cfg)
    module = make_loss(cfg.loss, actor, critic)
    assert type(module) is getattr(torchrl.objectives, expected)
    assert module.actor_network is actor  # the bare actor, never the gate


def test_device_auto_is_cuda_when_present_else_cpu():
    from recipes.builders.factories import resolve_device

    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected
    assert resolve_device("cpu") == torch.device("cpu")


def test_models_are_built_on_the_requested_device():
    from recipes.builders.factories import make_models

    device = "cuda" if torch.cuda.is_available() else "cpu"
    actor, critic, norm = make_models(_smoke_cfg(), device=device)
    for module in (actor, critic, norm):
        assert {t.device.type for t in module.state_dict().values()} == {device}


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("workers", [1, 2])
def test_smoke_run_on_cuda_with_cpu_collection(tmp_path, workers):
    run_recipe(tmp_path, "device=cuda", f"collector.workers={workers}")
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["frames"]) for r in metrics] == [256, 512, 768, 1024]
    assert float(metrics[2]["posterior_uncertainty"]) < 1.0  # tau reached the CPU collector
    for row in metrics:
        assert float(row["explore_fraction"]) == pytest.approx(float(row["posterior_uncertainty"]))


@pytest.mark.parametrize(
    "keys, compiled",
    [
        ((), set()),
        (("compile.step=true",), {"step"}),
        (("compile.advantage=true", "compile.loss=true"), {"advantage", "loss"}),
    ],
)
def test_each_compile_key_compiles_its_part_and_nothing_else(
    recipe_module,  # noqa: F811
    tmp_path,
    monkeypatch,
    keys,
    compiled,
):
    from tests.recipe_helpers import run_in_process

    seen = set()

    def spy(target, **kwargs):  # records what the recipe hands torch.compile; runs it eagerly
        name = getattr(target, "__name__", type(target).__name__)
        seen.add({"gradients": "step", "GAE": "advantage", "ClipPPOLoss": "loss"}.get(name, name))
        return target

    compile_for_real = torch.compile
    monkeypatch.setattr(torch, "compile", spy)
    code, stderr = run_in_process(recipe_module, tmp_path, "collector.total_frames=512", *keys)
    assert code in (0, None), stderr[-2000:]
    assert seen == compiled
    # the run narrowed its guards after its second iteration and restored them at its end: what
    # this process compiles next (a sweep's next job) recompiles as usual
    fresh = compile_for_real(lambda x: x - 1, backend="eager")
    assert fresh(torch.zeros(2)).shape == (2,) and fresh(torch.zeros(3)).shape == (3,)


COMPILE_COMMON = ("collector.total_frames=512", "optim.anneal_lr=true")


@pytest.fixture(scope="module")
def eager_run(tmp_path_factory):
    """The eager run both compiled runs are compared with (made once per worker). Annealed:
    the compiled update reads Adam's tensor learning rate, set in place."""
    run_dir = tmp_path_factory.mktemp("eager")
    run_recipe_here(run_dir, *COMPILE_COMMON)
    return read_csv(run_dir / "metrics.csv")


@pytest.mark.xdist_group("compiled_update")
@pytest.mark.parametrize(
    "compiled_keys",
    [("compile.loss=true",), ("compile.step=true",)],
    ids=["loss", "step"],
)
def test_compiled_update_trains_like_the_eager_one(tmp_path, eager_run, compiled_keys):
    run_recipe(tmp_path / "compiled", *COMPILE_COMMON, *compiled_keys)  # a process of its own
    eager = eager_run
    compiled = read_csv(tmp_path / "compiled" / "metrics.csv")
    assert len(eager) == len(compiled) == 2
    for a, b in zip(eager, compiled):  # same batches (the first one bit for bit), other rounding
        assert float(a["loss_objective"]) == pytest.approx(float(b["loss_objective"]), abs=1e-3)
        assert float(a["loss_critic"]) == pytest.approx(float(b["loss_critic"]), rel=1e-3)
        assert float(a["lr"]) == pytest.approx(float(b["lr"]), rel=1e-6)
    assert float(eager[1]["lr"]) == pytest.approx(3e-4 * (1 - 256 / 512))
    assert eager[0]["train_return"] == compiled[0]["train_return"]


@pytest.mark.xdist_group("compiled_update")
@pytest.mark.parametrize(
    "compiled_keys",
    [
        # the standard shape: step and policy compiled, two workers, an evaluation before the
        # trainer settles (it adds to tensordict's tensorclass memo, which a guard of the
        # step counts)
        ("compile.step=true", "compile.policy=true", "collector.workers=2"),
        ("compile.step=true", "objective=a2c"),  # another loss
    ],
    ids=["step+policy", "a2c"],
)
def test_narrowed_guards_change_no_value(tmp_path, compiled_keys):
    """From the trainer's third iteration (a worker's second batch) the compiled code checks
    only the guards between its traces: the run is the same as with every guard checked.

    One process runs both as a two-job sweep (Hydra's basic launcher runs its jobs in turn in
    its own process): job 0 narrowed, as a user's run is from a fresh process; job 1 with every
    guard checked, which re-checks in full whatever traces job 0 left (the stance restored at
    job 0's end: a sweep's next job compiles as usual)."""
    run_sweep(tmp_path, "experiment=smoke", "hydra.sweep.subdir=${hydra.job.num}",
              "compile.narrow_guards=true,false", "optim.anneal_lr=true",
              "collector.total_frames=1024", *compiled_keys)  # fmt: skip
    runs = {}
    for job, narrow in (("0", True), ("1", False)):
        config = yaml.safe_load((tmp_path / job / "config.yaml").read_text())
        assert config["compile"]["narrow_guards"] is narrow
        runs[narrow] = [
            {k: v for k, v in row.items() if k not in TIME_COLUMNS}
            for row in read_csv(tmp_path / job / "metrics.csv")
        ]
    assert len(runs[True]) == 4 and runs[True] == runs[False]
    assert runs[True][3]["lr"] != runs[True][2]["lr"]  # annealed after the trainer settled
    tests = [read_csv(tmp_path / job / "test.csv") for job in ("0", "1")]
    assert len(tests[0]) == 2 and tests[0] == tests[1]


@pytest.mark.parametrize("task", ["hopper", "walker2d", "halfcheetah", "ant", "humanoid"])
def test_standard_experiment_composes_and_trains_on_each_task(recipe_module, tmp_path, task):  # noqa: F811
    from hydra import compose, initialize_config_dir

    from tests.recipe_helpers import run_in_process

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=standard", f"env={task}"])
    assert (cfg.optim.epochs, cfg.optim.minibatch_size, cfg.env.max_episode_steps) == (10, 64, 1000)
    assert cfg.policy.std == "learned" and cfg.optim.anneal_lr and cfg.eval.episodes == 20
    assert cfg.env.num_envs * cfg.collector.workers == cfg.collector.envs == 8
    assert cfg.compile.step and cfg.compile.policy and not cfg.compile.loss
    assert not cfg.compile.advantage and cfg.threads.train == 1
    code, stderr = run_in_process(
        recipe_module, tmp_path, f"env={task}", "collector.envs=2",
        "collector.workers=1", "collector.frames_per_batch=128", "collector.total_frames=256",
        "optim.epochs=1", "eval.episodes=1", "eval.max_steps=16", "eval.interval=256",
        "checkpoint.interval=256", "policy.hidden=[16]", "critic.hidden=[16]",
        "compile.step=false", "compile.advantage=false",  # compiled: test_compiled_update_...
        "compile.policy=false",
        experiment="standard",
    )  # fmt: skip
    assert code in (0, None), stderr[-2000:]
    assert [int(r["frames"]) for r in read_csv(tmp_path / "metrics.csv")] == [128, 256]


@pytest.mark.parametrize("task", ["hopper", "walker2d", "halfcheetah", "ant", "humanoid"])
def test_every_loss_and_experiment_takes_a_step_on_each_task(task):
    """The recipe's own factories, for each loss x experiment on the task: a gated rollout,
    GAE and one backward pass of the loss give finite values and a gradient on the actor."""
    from hydra import compose, initialize_config_dir
    from torchrl.objectives.value import GAE

    from recipes.builders.factories import make_env, make_loss, make_models
    from torchrl_ue import ThresholdScheduler, UncertaintyGate

    losses = ("clip_ppo", "klpen_ppo", "a2c", "reinforce")
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfgs = {
            (experiment, loss): compose(
                "config", overrides=[f"experiment={experiment}", f"env={task}", f"objective={loss}"]
            )  # fmt: skip
            for experiment in ("paper", "standard")
            for loss in losses
        }
    env = make_env(cfgs[("paper", "clip_ppo")].env.name, 2, 8, seed=0)
    try:
        for experiment in ("paper", "standard"):
            torch.manual_seed(0)
            actor, critic, _ = make_models(cfgs[(experiment, "clip_ppo")])  # the same per loss
            gate = UncertaintyGate(actor)
            scheduler = ThresholdScheduler(gate, uncertainty=0.9)
            with torch.no_grad():  # as in the collector and the recipe
                batch = scheduler(env.rollout(8, gate, break_when_any_done=False))
                GAE(gamma=0.99, lmbda=0.95, value_network=critic)(batch)
            for loss_name in losses:
                actor.zero_grad(set_to_none=True)
                loss = make_loss(cfgs[(experiment, loss_name)].loss, actor, critic)
                terms = loss(batch.reshape(-1))
                total = sum(v for k, v in terms.items() if k.startswith("loss_"))
                assert torch.isfinite(total), (experiment, loss_name, terms)
                total.backward()
                grads = [p.grad for p in actor.parameters() if p.grad is not None]
                assert grads and any(g.abs().sum() > 0 for g in grads), (experiment, loss_name)
    finally:
        env.close()
