"""Bad configurations are refused at start: one line naming the key, exit status 2, no trace."""

from __future__ import annotations

import pytest
import torch

from tests.recipe_helpers import recipe_module, run_in_process, run_recipe, run_recipe_here  # noqa: F401

BAD_CONFIGS = [
    # (overrides, text the one-line message must contain)
    (["ue.uncertainty=1.5"], "ue.uncertainty=1.5 is invalid: a number in [0, 1]"),
    (["ue.uncertainty=-0.1"], "ue.uncertainty=-0.1"),
    (["ue.uncertainty=high"], "ue.uncertainty='high'"),
    (["collector.total_frames=0"], "collector.total_frames=0"),
    (
        ["collector.frames_per_batch=-256"],
        "collector.frames_per_batch=-256 is invalid: a positive integer",
    ),
    (
        ["collector.envs=3"],
        "collector.frames_per_batch=256 is invalid: a multiple of collector.envs (3)",
    ),
    (
        ["collector.envs=4", "collector.workers=3"],
        "collector.workers=3 is invalid: a divisor of collector.envs (4)",
    ),
    (["env.num_envs=3"], "env.num_envs=3 is invalid: collector.envs / collector.workers (2 / 1)"),
    (
        ["compile.step=true", "compile.loss=true"],
        "compile.loss=True is invalid: false with compile.step=true",
    ),
    (["compile.advantage=1"], "compile.advantage=1 is invalid: true or false"),
    (["compile.narrow_guards=1"], "compile.narrow_guards=1 is invalid: true or false"),
    (
        ["objective=klpen_ppo", "compile.step=true"],
        "compile.step=True is invalid: false with objective=klpen_ppo",
    ),
    (["objective=klpen_ppo", "compile.loss=true"], "compile.loss=True is invalid: false with"),
    (["collector.total_frames=100"], "at least collector.frames_per_batch (256)"),
    (
        ["env.name=Walker2d-v99"],
        "env.name='Walker2d-v99' is invalid: a registered gymnasium env id",
    ),
    (
        ["env.name=CartPole-v1"],
        "env.name='CartPole-v1' is invalid: an env with Box observations and actions "
        "(its action space is Discrete)",
    ),
    (["loss.name=ppo2"], "loss.name='ppo2' is invalid: one of clip_ppo, klpen_ppo, a2c, reinforce"),
    (["env.num_envs=0"], "env.num_envs=0 is invalid: a positive integer"),
    (["env.max_episode_steps=2.5"], "env.max_episode_steps=2.5"),
    (["optim.lr=0"], "optim.lr=0 is invalid: a positive number"),
    (["optim.epochs=0"], "optim.epochs=0"),
    (
        ["optim.minibatch_size=1000"],
        "optim.minibatch_size=1000 is invalid: an integer in [1, collector.frames_per_batch = 256]",
    ),
    (["eval.episodes=0"], "eval.episodes=0"),
    (["eval.max_steps=-1"], "eval.max_steps=-1"),
    (["eval.interval=0"], "eval.interval=0"),
    (["checkpoint.interval=0"], "checkpoint.interval=0"),
    (["seed=-1"], "seed=-1 is invalid: a non-negative integer"),
    (["resume=maybe"], "resume='maybe' is invalid: true, false or auto"),
    (["advantage.gamma=1.5"], "advantage.gamma=1.5"),
    (["policy.std=fixed"], "policy.std='fixed' is invalid: one of scheduled, learned"),
    (["loss.clip_epsilon=0"], "loss.clip_epsilon=0"),
    (["device=tpu"], "device='tpu' is invalid: auto, cpu or cuda[:N]"),
    (["compile.loss=maybe"], "compile.loss='maybe' is invalid: true or false"),
    (["compile.mode=fastest"], "compile.mode='fastest' is invalid: null or one of default"),
    (["logger.backend=neptune"], "logger.backend='neptune' is invalid: one of csv"),
    (["resume=true"], "holds no checkpoint.pt to resume from"),
]
if not torch.cuda.is_available():
    BAD_CONFIGS.append(
        (["device=cuda"], "device='cuda' is invalid: a CUDA device, and this machine has none")
    )
BAD_CONFIGS += [  # the renamed groups: the old name gets the new one
    (["loss=a2c"], "loss=a2c: the config group 'loss' is named 'objective'; pass objective=a2c"),
    (["logger=csv"], "logger=csv: the config group 'logger' is named 'log'; pass log=csv"),
]


@pytest.mark.parametrize(
    "overrides, message", BAD_CONFIGS, ids=[" ".join(o) for o, _ in BAD_CONFIGS]
)
def test_bad_config_is_refused_with_one_line(recipe_module, tmp_path, overrides, message):  # noqa: F811
    run_dir = tmp_path / "run"
    code, stderr = run_in_process(recipe_module, run_dir, *overrides)
    assert code == 2, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], stderr
    assert not run_dir.exists()  # nothing created


def test_bad_config_from_the_command_line_exits_2_without_traceback(tmp_path):
    run_dir = tmp_path / "run"
    proc = run_recipe(run_dir, "ue.uncertainty=2", check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "config error: ue.uncertainty=2 is invalid: a number in [0, 1]"
    assert not run_dir.exists()


def test_bad_config_leaves_an_existing_run_untouched(tmp_path):
    run_dir = tmp_path / "run"
    run_recipe_here(
        run_dir, "collector.total_frames=256", "eval.interval=256", "checkpoint.interval=256"
    )
    before = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()}
    proc = run_recipe_here(run_dir, "resume=true", "optim.lr=-1", check=False)
    assert proc.returncode == 2 and "optim.lr=-1" in proc.stderr
    after = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()}
    assert after == before


def test_compiling_without_a_cpp_compiler_is_refused_naming_the_keys(monkeypatch):
    from hydra import compose, initialize_config_dir

    from recipes.checks import ppo_ue_config as config_checks
    from tests.recipe_helpers import ROOT

    monkeypatch.setattr(config_checks, "cpp_compiler", lambda: None)
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=standard", "device=cpu"])
    with pytest.raises(config_checks.ConfigError) as err:
        config_checks.validate(cfg)
    assert str(err.value) == (
        "config error: compile.step=True is invalid: needs a C++ compiler for torch.compile on "
        "the CPU (none found: install g++ or set CXX), or pass compile.step=false "
        "compile.policy=false"
    )
