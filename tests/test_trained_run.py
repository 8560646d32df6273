"""A trained run as a policy: load it, evaluate it, watch it, export it (recipes/evaluate.py)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from recipes import evaluate as evaluate_app
from recipes.evaluation.trained import RunLoadError, load_actor, load_run
from tests.recipe_helpers import ROOT, read_csv, run_recipe_here

imageio = pytest.importorskip("imageio.v2")
pytest.importorskip("imageio_ffmpeg")

TRAINER = ROOT / "recipes" / "ppo_ue_trainer.py"
# one worker runs this module, so that its two trained runs are made once
pytestmark = pytest.mark.xdist_group("trained_run")


@pytest.fixture(scope="module")
def recipe_run(tmp_path_factory):
    """A smoke run of HalfCheetah (its episodes never end early, so a clip has the whole
    horizon), with a clip of a test episode logged at each evaluation."""
    run_dir = tmp_path_factory.mktemp("recipe_run")
    run_recipe_here(run_dir, "env=halfcheetah", "eval.video=true", "eval.video_size=32")
    return run_dir


@pytest.fixture(scope="module")
def trainer_run(tmp_path_factory):
    """A short recipes/ppo_ue_trainer.py run on Hopper with test episodes every batch."""
    run_dir = tmp_path_factory.mktemp("trainer_run")
    command = [
        sys.executable, str(TRAINER), "env.name=Hopper-v5", "env.num_envs=2",
        "frames_per_batch=256", "minibatch_size=128", "trainer.total_frames=768",
        "trainer.optim_steps_per_batch=2", "trainer.num_epochs=2", "trainer.log_interval=1",
        "test.interval=512", "test.episodes=3", "test.max_steps=100",
        "policy.hidden=[16]", "critic.hidden=[16]", f"hydra.run.dir={run_dir}",
    ]  # fmt: skip
    proc = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"run finished: {run_dir}" in proc.stdout
    return run_dir


def evaluate(*argv, capsys) -> tuple[int, str, str]:
    code = evaluate_app.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def summaries(run_dir):
    return [json.loads(p.read_text()) for p in sorted((run_dir / "eval").glob("*.json"))]


def test_load_run_gives_the_trained_actor_and_its_env(recipe_run):
    run = load_run(recipe_run)
    assert run.app == "recipe" and run.frames == 1024 and run.env_name == "HalfCheetah-v5"
    assert (run.horizon, run.episodes) == (64, 2)
    state = torch.load(recipe_run / "checkpoint.pt", weights_only=False)["gate"]
    for key, value in run.actor.state_dict().items():  # the trained weights and statistics
        assert torch.equal(value, state[f"actor.{key}"]), key
    norm_count = [v for k, v in run.actor.state_dict().items() if k.endswith("count")]
    assert norm_count and norm_count[0].item() == 1024  # observation normalisation inside
    env = run.make_env(num_envs=2, seed=run.test_seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(5, run.actor)
    env.close()
    assert rollout["action"].shape == (2, 5, 6)
    assert torch.equal(load_actor(recipe_run).state_dict()["module.0.module.1.0.weight"],
                       run.actor.state_dict()["module.0.module.1.0.weight"])  # fmt: skip


def test_evaluate_without_options_repeats_the_final_evaluation(recipe_run, capsys):
    code, out, _ = evaluate(recipe_run, capsys=capsys)
    assert code == 0
    final = read_csv(recipe_run / "test.csv")[-1]
    (summary,) = summaries(recipe_run)
    assert summary["frames"] == int(final["frames"]) == 1024
    assert summary["horizon"] == int(final["horizon"]) and summary["episodes"] == 2
    assert f"{summary['test_return_mean']:.6g}" == final["test_return_mean"]
    assert f"{summary['test_return_std']:.6g}" == final["test_return_std"]
    assert summary["command"] == f"python recipes/evaluate.py {recipe_run}"
    episodes = read_csv(recipe_run / "eval" / "f1024_h64_n2_s1000003.csv")
    assert [int(r["seed"]) for r in episodes] == [1_000_003, 1_000_004]
    assert [int(r["length"]) for r in episodes] == [64, 64]
    mean = np.mean([float(r["return"]) for r in episodes])
    assert mean == pytest.approx(summary["test_return_mean"], rel=1e-6)
    assert f"episodes: {recipe_run / 'eval'}" in out.splitlines()[-1]


def test_evaluate_options_set_episodes_horizon_and_seed(recipe_run, capsys):
    code, out, _ = evaluate(
        recipe_run, "--episodes", 3, "--horizon", 20, "--seed", 5, "--no-eval", capsys=capsys
    )
    assert code == 0 and not (recipe_run / "eval" / "f1024_h20_n3_s5.csv").exists()
    code, out, _ = evaluate(
        recipe_run, "--episodes", 3, "--horizon", 20, "--seed", 5, capsys=capsys
    )
    assert code == 0
    rows = read_csv(recipe_run / "eval" / "f1024_h20_n3_s5.csv")
    assert [int(r["seed"]) for r in rows] == [5, 6, 7]
    assert [int(r["length"]) for r in rows] == [20, 20, 20]
    # the first test episode hardly depends on how many run beside it (a batched forward's
    # rounding does, which is why the run's own evaluation is repeated in its own blocks)
    code, _, _ = evaluate(recipe_run, "--episodes", 1, "--horizon", 20, "--seed", 5, capsys=capsys)
    (one,) = read_csv(recipe_run / "eval" / "f1024_h20_n1_s5.csv")
    assert float(one["return"]) == pytest.approx(float(rows[0]["return"]), rel=1e-4)


def test_video_records_the_first_test_episode(recipe_run, tmp_path, capsys):
    out = tmp_path / "cheetah.mp4"
    code, stdout, _ = evaluate(
        recipe_run, "--video", out, "--video-size", 64, "--no-eval", capsys=capsys
    )
    assert code == 0 and f"video: {out}" in stdout
    frames = np.stack(imageio.mimread(out, memtest=False))
    assert frames.shape[0] >= 50 and frames.shape[1:] == (64, 64, 3)
    assert len({f.tobytes() for f in frames}) > 1  # the cheetah moves


def test_videos_keep_a_walker_in_view_wherever_it_walks():
    """Frames come from the model's tracking camera: a Walker2d moved 20 m along its track, as
    at the end of a long episode, is still in the picture (gymnasium's default free camera
    shows an empty floor there)."""
    from recipes.builders.factories import make_env, tracking_camera
    from recipes.evaluation.video import use_headless_gl

    use_headless_gl()
    assert tracking_camera("Walker2d-v5") == {"camera_name": "track"}
    assert tracking_camera("Pendulum-v1") == {}
    env = make_env("Walker2d-v5", 1, 1000, seed=0, render_mode="rgb_array", render_size=96)
    walker = env.venv.envs[0].unwrapped
    env.reset()

    def walker_pixels() -> int:  # the brown body and the pink feet; the floor and sky are not
        frame = env.render()[0].astype(int)
        return int(((frame[..., 0] - frame[..., 1]) > 30).sum())

    at_start = walker_pixels()
    qpos = walker.data.qpos.copy()
    qpos[0] += 20.0
    walker.set_state(qpos, walker.data.qvel)
    far = walker_pixels()
    env.close()
    assert at_start > 50 and far > 0.8 * at_start, (at_start, far)


def test_training_logs_a_clip_at_each_evaluation(recipe_run):
    videos = sorted((recipe_run / "logs" / "torchrl_ue" / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == ["test_episode_1024.mp4", "test_episode_512.mp4"]
    frames = np.stack(imageio.mimread(videos[0], memtest=False))
    assert frames.shape[0] == 64 and frames.shape[1:] == (32, 32, 3)


CHECK_EXPORT = textwrap.dedent(
    """
    import sys
    import gymnasium as gym
    import numpy as np
    import torch

    policy = torch.export.load(sys.argv[1]).module()
    observations, expected = torch.load(sys.argv[2])
    actions = policy(observations)
    assert actions.shape == expected.shape, actions.shape
    error = (actions - expected).abs().max().item()
    env = gym.make("Hopper-v5")
    obs, _ = env.reset(seed=0)
    steps, done = 0, False
    while not done:
        action = policy(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        assert env.action_space.contains(action.astype(np.float32)), action
        obs, reward, terminated, truncated, _ = env.step(action)
        steps, done = steps + 1, terminated or truncated
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("torchrl", "tensordict", "recipes", "torchrl_ue"))
    print(error, steps, loaded)
    """
)


def test_export_runs_with_torch_alone(trainer_run, tmp_path, capsys):
    out = tmp_path / "hopper.pt2"
    code, stdout, _ = evaluate(trainer_run, "--export", out, "--no-eval", capsys=capsys)
    assert code == 0 and f"torch.export program: {out}" in stdout
    run = load_run(trainer_run)
    observations = torch.randn(1000, 11, generator=torch.Generator().manual_seed(0)) * 3
    low, high = run.actor.spec["action"].space.low, run.actor.spec["action"].space.high
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        expected = run.actor(TensorDict(observation=observations, batch_size=[1000]))["action"]
    expected = expected.clamp(low, high)
    torch.save((observations, expected), tmp_path / "check.pt")
    proc = subprocess.run(
        [sys.executable, "-c", CHECK_EXPORT, str(out), str(tmp_path / "check.pt")],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    error, steps, loaded = proc.stdout.split(maxsplit=2)
    assert float(error) <= 1e-6
    assert int(steps) >= 1 and loaded.strip() == "[]"


def readme_gymnasium_snippet() -> str:
    """The README's snippet that replays the exported program's test episodes in gymnasium."""
    text = (ROOT / "README.md").read_text()
    (snippet,) = [b for b in text.split("```python\n")[1:] if "env.reset(seed=" in b]
    return snippet.split("```")[0]


def test_export_of_a_normalised_run_is_the_clamped_actor_on_its_test_episodes(
    recipe_run, tmp_path, capsys
):
    out = tmp_path / "cheetah.pt2"
    code, stdout, _ = evaluate(recipe_run, "--export", out, "--seed", 11, capsys=capsys)
    assert code == 0
    # the program's actions: the actor's (observation normalisation inside), clamped
    run = load_run(recipe_run)
    program = torch.export.load(out).module()
    observations = torch.randn(500, 17, generator=torch.Generator().manual_seed(0)) * 3
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        actions = run.actor(TensorDict(observation=observations, batch_size=[500]))["action"]
    assert actions.abs().max() > 1  # some leave the bounds: the clamp is tested
    assert torch.allclose(program(observations), actions.clamp(-1, 1), atol=1e-6)
    # its returns, printed beside the clamped actor's on the same episodes
    (line,) = [x for x in stdout.splitlines() if x.startswith("exported program on the same")]
    assert float(line.rsplit(": ", 1)[1].rstrip(")")) <= 1e-4, line
    rows = read_csv(recipe_run / "eval" / "f1024_h64_n2_s11.csv")
    assert [int(r["seed"]) for r in rows] == [11, 12] and "exported_return" in rows[0]
    # the README's snippet replays a one-episode evaluation in plain gymnasium, from its seed
    # (episode 1 of the block above, seed 12, now alone)
    code, _, _ = evaluate(recipe_run, "--export", out, "--episodes", 1, "--seed", 12, capsys=capsys)
    assert code == 0
    table = recipe_run / "eval" / "f1024_h64_n1_s12.csv"
    snippet = readme_gymnasium_snippet().replace(
        '"DIR", "DIR/eval/f1000448_h1000_n1_s1000003.csv", "Walker2d-v5", 1000',
        f'"{tmp_path}", "{table}", "HalfCheetah-v5", 64',
    )
    proc = subprocess.run(
        [sys.executable, "-c", snippet.replace("policy.pt2", "cheetah.pt2")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    ((episode, exported, ret),) = [line.split() for line in proc.stdout.splitlines()]
    (row,) = read_csv(table)
    assert int(episode) == 0 and float(exported) == float(row["exported_return"])
    assert float(ret) == pytest.approx(float(exported), rel=1e-4, abs=1e-3)


def test_export_keeps_tanh_normal_bounds_and_any_batch(tmp_path):
    from recipes.evaluation.export import export_policy
    from tests.conftest import make_actor

    actor = make_actor("tanh_normal", obs_dim=3, act_dim=2)
    path = export_policy(actor, 3, 2, tmp_path / "p.pt2")
    program = torch.export.load(path).module()
    for n in (1, 7, 300):
        obs = torch.randn(n, 3) * 5
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            expected = actor(TensorDict(observation=obs, batch_size=[n]))["action"]
        assert torch.allclose(program(obs), expected, atol=1e-6)
        assert program(obs).abs().max() <= 1


def test_the_trainer_app_logs_episode_and_test_returns(trainer_run, capsys):
    scalars = trainer_run / "ppo_ue_trainer" / "scalars"
    train = [line.split(",") for line in (scalars / "train_return.csv").read_text().split()]
    assert [int(step) for step, _ in train] == [256, 512, 768]
    assert all(np.isfinite(float(value)) and float(value) != 0 for _, value in train)
    tests = read_csv(trainer_run / "test.csv")
    assert [int(r["frames"]) for r in tests] == [512, 768]
    assert all(int(r["test_episodes"]) == 3 and int(r["horizon"]) == 100 for r in tests)
    logged = (scalars / "test_return_mean.csv").read_text().split()
    assert [float(line.split(",")[1]) for line in logged] == pytest.approx(
        [float(r["test_return_mean"]) for r in tests], rel=1e-5
    )
    code, out, _ = evaluate(
        trainer_run, "--video", trainer_run / "v.mp4", "--video-size", 32, capsys=capsys
    )
    assert code == 0
    assert len(imageio.mimread(trainer_run / "v.mp4", memtest=False)) >= 5  # a hopper falls
    (summary,) = summaries(trainer_run)
    assert (
        summary["frames"] == 768
        and f"{summary['test_return_mean']:.6g}" == tests[-1]["test_return_mean"]
    )


def _listing(path):
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


@pytest.mark.parametrize(
    "damage, message",
    [
        ("no_checkpoint", "holds no checkpoint.pt"),
        ("corrupt", "is unreadable"),
        ("other_config", "does not fit the actor"),
        ("unbuildable", "cannot rebuild the actor"),
    ],
)
def test_a_run_that_cannot_be_loaded_is_refused_in_one_line(
    recipe_run, tmp_path, capsys, damage, message
):
    run_dir = tmp_path / "run"
    shutil.copytree(recipe_run, run_dir, ignore=shutil.ignore_patterns("eval", "logs"))
    if damage == "no_checkpoint":
        (run_dir / "checkpoint.pt").unlink()
    elif damage == "corrupt":
        (run_dir / "checkpoint.pt").write_bytes(b"not a checkpoint")
    else:
        config = (run_dir / "config.yaml").read_text()
        if damage == "other_config":
            config = config.replace("hidden:\n  - 16\n", "hidden:\n  - 8\n", 1)
        else:
            config = config.replace("activation: tanh", "activation: swish", 1)
        (run_dir / "config.yaml").write_text(config)
    before = _listing(run_dir)
    code, out, err = evaluate(run_dir, "--export", tmp_path / "p.pt2", capsys=capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert _listing(run_dir) == before and not (tmp_path / "p.pt2").exists()
    with pytest.raises(RunLoadError, match=message):
        load_run(run_dir)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--bogus"], "unrecognized arguments: --bogus"),
        (["--episodes", "0"], "--episodes: '0' is not a positive integer"),
        (["--video", "clip.gif"], "does not end in .mp4"),
        (["--export", "policy.onnx"], "does not end in .pt2"),
        (
            ["--seed", "-1", "--export", "p.pt2"],
            "--seed: '-1' is not a seed (gymnasium and NumPy take integers >= 0)",
        ),
    ],
)
def test_bad_options_are_refused_in_one_line(recipe_run, capsys, argv, message):
    before = _listing(recipe_run)
    code, out, err = evaluate(recipe_run, *argv, capsys=capsys)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and message in err
    assert _listing(recipe_run) == before


def test_no_directory_and_no_gl_are_refused_in_one_line(trainer_run, tmp_path, capsys):
    code, _, err = evaluate(tmp_path / "missing", capsys=capsys)
    assert code == 2 and err.strip() == f"error: {tmp_path / 'missing'} is not a directory."
    # the rendering backend is fixed per process: the video case runs in a process of its own
    env = {**__import__("os").environ, "MUJOCO_GL": "osmesa"}  # osmesa is not installed here
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "evaluate.py"), str(trainer_run),
         "--video", str(tmp_path / "v.mp4")],
        cwd=ROOT, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    if proc.returncode == 0:
        pytest.skip("osmesa renders on this machine")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "MUJOCO_GL tried: osmesa:" in proc.stderr and "egl:" in proc.stderr
    assert not (tmp_path / "v.mp4").exists()
