"""End-to-end runs of recipes/ppo_ue.py on the smoke experiment (MuJoCo Walker2d-v5)."""

from __future__ import annotations

import math
import sys

import pytest
import torch
import yaml

from tests.recipe_helpers import ROOT, read_csv, recipe_module, run_recipe  # noqa: F401


@pytest.mark.parametrize("loss", ["clip_ppo", "klpen_ppo", "a2c", "reinforce"])
def test_smoke_run_writes_all_outputs(tmp_path, loss):
    run_recipe(tmp_path, f"loss={loss}")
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
        "fps",
        "wall_time",
        "time_collect",
        "time_update",
        "time_sync",
    ):
        assert column in metrics[0], column
    for row in metrics:  # the phases add up to (at most) the iteration's wall time
        phases = sum(float(row[c]) for c in ("time_collect", "time_update", "time_sync"))
        assert 0 < phases <= 256 / float(row["fps"]) * 1.001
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
    assert all(float(r["test_return_mean"]) > 0 for r in tests)  # Walker2d pays 1 per healthy step

    config = yaml.safe_load((tmp_path / "config.yaml").read_text())
    assert config["loss"]["name"] == loss and config["env"]["name"] == "Walker2d-v5"
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert state["frames"] == 1024 and state["iteration"] == 4
    assert int(state["scheduler"]["k"]) == 4
    assert (tmp_path / "logs").is_dir()  # the TorchRL logger's own output


def test_resume_continues_the_run_and_appends(tmp_path):
    run_recipe(tmp_path, "collector.total_frames=512", "policy.annealing_frames=1024")
    first = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    run_recipe(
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
    run_recipe(
        tmp_path, "collector.total_frames=256", "eval.interval=256", "checkpoint.interval=256"
    )
    before = (tmp_path / "metrics.csv").read_text()
    proc = run_recipe(tmp_path, "collector.total_frames=256", check=False)
    assert proc.returncode != 0 and "resume=true" in proc.stderr
    assert (tmp_path / "metrics.csv").read_text() == before


def test_two_collector_workers_with_shared_normalisation(tmp_path):
    run_recipe(tmp_path, "collector.workers=2")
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
    proc = run_recipe(
        tmp_path, "env=pendulum", "policy.std=learned", "policy.distribution=tanh_normal"
    )
    assert "loss.fused=auto: using ClipPPOLoss" in proc.stderr  # the fused loss cannot run it
    metrics = read_csv(tmp_path / "metrics.csv")
    assert len(metrics) == 4
    assert all(math.isfinite(float(r["loss_objective"])) for r in metrics)


def test_same_seed_gives_identical_csvs(tmp_path):
    time_columns = {"fps", "wall_time", "time_collect", "time_update", "time_sync"}
    tables = []
    for name in ("a", "b"):
        run_recipe(tmp_path / name)
        metrics = [
            {k: v for k, v in row.items() if k not in time_columns}
            for row in read_csv(tmp_path / name / "metrics.csv")
        ]
        tables.append((metrics, read_csv(tmp_path / name / "test.csv")))
    assert tables[0] == tables[1]
    assert len(tables[0][0]) == 4 and len(tables[0][1]) == 2


def test_minibatches_full_batch_is_the_batch_itself_else_a_partition(recipe_module):  # noqa: F811
    from tensordict import TensorDict

    flat = TensorDict({"x": torch.arange(10)}, batch_size=[10])
    (whole,) = list(recipe_module.minibatches(flat, 10, None))
    assert whole is flat  # no copy for full-batch epochs
    parts = list(recipe_module.minibatches(flat, 4, torch.randperm(10)))
    assert [p.numel() for p in parts] == [4, 4, 2]
    assert sorted(torch.cat([p["x"] for p in parts]).tolist()) == list(range(10))


def test_epoch_orders_draw_one_permutation_per_epoch_or_nothing():
    sys.path.insert(0, str(ROOT / "recipes"))
    from epochs import epoch_orders

    state = torch.get_rng_state()
    assert epoch_orders(256, 3, 256) == [None, None, None]
    assert torch.equal(torch.get_rng_state(), state)  # full-batch epochs draw nothing
    orders = epoch_orders(10, 3, 4)
    torch.set_rng_state(state)
    assert all(torch.equal(o, torch.randperm(10)) for o in orders)  # the draws of the old loop
    assert all(sorted(o.tolist()) == list(range(10)) for o in orders)


def test_provenance_names_the_loaded_code_not_a_later_checkout(monkeypatch):
    # a sweep worker imports the recipe once and keeps running that code after new commits:
    # `commit` is what the process loaded, `head` what the checkout holds at this start
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
    import run_io

    monkeypatch.setattr(run_io, "_checked_out", lambda: "later00")
    row = run_io.provenance(4096)
    assert row["commit"] == run_io.LOADED_COMMIT != "later00"
    assert row["head"] == "later00" and row["frames"] == 4096


@pytest.mark.parametrize(
    "overrides, expected",
    [
        ([], "FusedClipPPOLoss"),
        (["loss.fused=false"], "ClipPPOLoss"),
        (["policy.activation=relu"], "FusedClipPPOLoss"),
        (["policy.std=learned"], "ClipPPOLoss"),
    ],
)
def test_loss_fused_auto_takes_the_fused_loss_where_the_models_allow(overrides, expected):
    from hydra import compose, initialize_config_dir

    sys.path.insert(0, str(ROOT / "recipes"))
    from factories import make_actor, make_critic, make_env, make_loss, make_obs_norm

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=smoke", *overrides])
    env = make_env(cfg.env.name, 1, cfg.env.max_episode_steps)
    norm = make_obs_norm(env)
    loss = make_loss(
        cfg.loss, make_actor(cfg.policy, env, norm), make_critic(cfg.critic, env, norm)
    )
    env.close()
    assert type(loss).__name__ == expected
