"""The critic's epochs in their own process (recipes/critic_process.py): the numbers of one
process at one thread, its Adam state through checkpoints, clear errors."""

from __future__ import annotations

import sys

import pytest
import torch
from hydra import compose, initialize_config_dir

from tests.recipe_helpers import ROOT, read_csv, run_recipe

sys.path.insert(0, str(ROOT / "recipes"))

TIME_COLUMNS = {"fps", "wall_time", "time_collect", "time_update", "time_sync"}


def _outputs(run_dir):
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    metrics = [
        {k: v for k, v in row.items() if k not in TIME_COLUMNS}
        for row in read_csv(run_dir / "metrics.csv")
    ]
    return state, metrics, read_csv(run_dir / "test.csv")


@pytest.mark.parametrize("fused", ["auto", "false"])
def test_separate_critic_gives_the_numbers_of_one_process_at_one_thread(tmp_path, fused):
    # two threads in all: one in the trainer (the actor), one in the critic process
    run_recipe(tmp_path / "apart", f"loss.fused={fused}", "optim.critic_process=true")
    run_recipe(
        tmp_path / "one",
        f"loss.fused={fused}",
        "optim.critic_process=false",
        "threads.train=1",
    )
    apart, one = _outputs(tmp_path / "apart"), _outputs(tmp_path / "one")
    for key in ("gate", "critic"):  # every weight and statistic, bit for bit
        assert apart[0][key].keys() == one[0][key].keys()
        for name, value in apart[0][key].items():
            assert torch.equal(value, one[0][key][name]), (key, name)
    assert apart[1] == one[1] and len(apart[1]) == 4  # metrics, loss_critic included
    assert apart[2] == one[2]  # test returns
    assert "critic_optim" in apart[0] and "critic_optim" not in one[0]


def _smoke_cfg(*overrides):
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        return compose("config", overrides=["experiment=smoke", *overrides])


def _models(cfg):
    from factories import make_critic, make_env, make_obs_norm

    torch.manual_seed(0)
    env = make_env(cfg.env.name, 1, cfg.env.max_episode_steps)
    critic = make_critic(cfg.critic, env, make_obs_norm(env))
    obs_dim = env.observation_spec["observation"].shape[-1]
    env.close()
    return critic, obs_dim


def _batch(obs_dim, seed):
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(256, obs_dim, generator=g),
            "value_target": torch.randn(256, 1, generator=g),
        },
        [256],
    )


def test_critic_process_adam_state_survives_a_checkpoint():
    from critic_process import CriticProcess
    from epochs import epoch_orders

    cfg = _smoke_cfg()
    critic, obs_dim = _models(cfg)
    orders = epoch_orders(256, 2, 128)
    first = CriticProcess(cfg, critic, fused=True)
    try:
        losses = first.start(_batch(obs_dim, 1), orders, lr=1e-3) or first.wait()
        assert len(losses) == 4 and all(v > 0 for v in losses)  # 2 epochs x 2 minibatches
        saved_critic = {k: v.clone() for k, v in critic.state_dict().items()}
        saved_optim = first.optimizer_state()
        first.start(_batch(obs_dim, 2), orders, lr=1e-3)
        after_first = first.wait()
        expected = {k: v.clone() for k, v in critic.state_dict().items()}
    finally:
        first.close()
    critic.load_state_dict(saved_critic)  # as a resumed run: weights and Adam state restored
    second = CriticProcess(cfg, critic, fused=True)
    try:
        second.load_optimizer_state(saved_optim)
        second.start(_batch(obs_dim, 2), orders, lr=1e-3)
        assert second.wait() == after_first
    finally:
        second.close()
    for name, value in critic.state_dict().items():
        assert torch.equal(value, expected[name]), name
    assert any(not torch.equal(saved_critic[k], expected[k]) for k in expected)  # it trained


def test_a_dead_critic_process_is_a_clear_error():
    from critic_process import CriticProcess, CriticProcessError
    from epochs import epoch_orders

    cfg = _smoke_cfg()
    critic, obs_dim = _models(cfg)
    proc = CriticProcess(cfg, critic, fused=True)
    try:
        proc._process.kill()
        proc._process.join(timeout=10)
        with pytest.raises(CriticProcessError, match="ended unexpectedly"):
            proc.start(_batch(obs_dim, 0), epoch_orders(256, 1, 256), lr=1e-3)
            proc.wait()
    finally:
        proc.close()


def test_a_run_with_the_critic_process_resumes(tmp_path):
    apart = ("optim.critic_process=true", "policy.annealing_frames=1024")
    run_recipe(tmp_path, *apart, "collector.total_frames=512")
    run_recipe(tmp_path, *apart, "resume=true")
    metrics = read_csv(tmp_path / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2, 3, 4]
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert state["frames"] == 1024
    adam = torch.load(__import__("io").BytesIO(state["critic_optim"]), weights_only=False)
    assert all(int(s["step"]) == 16 for s in adam["state"].values())  # 4 x 2 epochs x 2 batches


def test_resume_with_the_other_kind_of_update_is_refused(tmp_path):
    run_recipe(
        tmp_path,
        "optim.critic_process=true",
        "collector.total_frames=256",
        "eval.interval=256",
        "checkpoint.interval=256",
    )
    before = (tmp_path / "config.yaml").read_text()
    proc = run_recipe(tmp_path, "resume=true", "optim.critic_process=false", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "set optim.critic_process=true" in proc.stderr
    assert (tmp_path / "config.yaml").read_text() == before  # refused before writing anything
