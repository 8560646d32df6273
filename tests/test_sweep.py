"""Hydra multirun sweeps of the recipe: joblib (the studies' default launcher), submitit (local, and
Slurm's pre-emption path through it) and the launcher configs of the studies."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from recipes.runs.lock import LOCK_FILE
from tests.recipe_helpers import (  # noqa: F401
    RECIPE,
    ROOT,
    read_csv,
    recipe_module,
    run_main_here,
    run_sweep,
)

TINY = ("experiment=smoke", "collector.total_frames=512", "eval.interval=512",
        "checkpoint.interval=512", "resume=auto")  # fmt: skip


def sweep(sweep_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    return run_sweep(sweep_dir, *TINY, *overrides)


# the studies' own launcher (joblib, one job per available core)
JOBLIB = ("hydra/launcher=joblib_cores", "seed=0", "ue.uncertainty=0.9,1.0,1.5")


@pytest.mark.xdist_group("ray")  # its sweep is also tests/test_ray.py's reference
def test_joblib_sweep_isolates_failures_and_skips_finished_runs(tmp_path, joblib_sweep):
    first, proc = joblib_sweep
    shutil.copytree(first, tmp_path, dirs_exist_ok=True)  # the fixture's stays as it was
    for u in ("0.9", "1.0"):
        run = tmp_path / f"u{u}_seed0"
        assert [int(r["frames"]) for r in read_csv(run / "metrics.csv")] == [256, 512]
        assert not (run / "FAILED").exists()
    failed = tmp_path / "u1.5_seed0" / "FAILED"
    assert "ue.uncertainty=1.5 is invalid" in failed.read_text()  # reported, others ran
    assert "failed" in proc.stderr

    before = {u: (tmp_path / f"u{u}_seed0" / "metrics.csv").read_text() for u in ("0.9", "1.0")}
    (tmp_path / "u1.0_seed0" / "checkpoint.pt").unlink()  # as in a fresh clone of results/
    proc = sweep(tmp_path, *JOBLIB)
    assert proc.stdout.count("already complete") == 2
    for u in ("0.9", "1.0"):
        assert (tmp_path / f"u{u}_seed0" / "metrics.csv").read_text() == before[u]


def sweep_here(recipe, sweep_dir: Path, *overrides: str) -> None:
    """A sweep with Hydra's basic launcher, which runs its jobs in this process."""
    argv = [str(RECIPE), "-m", *TINY, f"hydra.sweep.dir={sweep_dir}", *overrides]
    done = run_main_here(recipe.main, argv)
    assert done.returncode == 0, done.stderr[-3000:]


def test_unfinished_run_resumes_on_relaunch(recipe_module, tmp_path):  # noqa: F811
    sweep_here(recipe_module, tmp_path, "seed=0", "ue.uncertainty=0.9",
               "collector.total_frames=256", "policy.annealing_frames=512")  # fmt: skip
    sweep_here(recipe_module, tmp_path, "seed=0", "ue.uncertainty=0.9",
               "policy.annealing_frames=512")  # fmt: skip
    metrics = read_csv(tmp_path / "u0.9_seed0" / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == [1, 2]


def hydra_node(*overrides: str) -> dict:
    """The ``hydra`` node the recipe's sweep would run with, composed in this process
    (unresolved: ``${cores:}`` and the like stay as written)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides), return_hydra_config=True)
    return OmegaConf.to_container(cfg.hydra, resolve=False)


def test_paper_sweep_config_composes_the_papers_grid():
    node = hydra_node("experiment=paper_sweep")
    assert node["sweeper"]["params"] == {
        "seed": "range(10)",
        "ue.uncertainty": "0.8,0.9,0.96,0.98,0.99,1.0",
    }
    # one run per available core (tests/test_cores.py resolves it)
    assert node["launcher"]["_target_"].endswith("JoblibLauncher")
    assert node["launcher"]["n_jobs"] == "${cores:}"
    assert node["sweep"]["dir"] == "results/walker2d-paper/runs-stock"


def test_a_run_is_complete_by_its_csvs_only_with_every_final_horizon(tmp_path):
    from recipes.runs.files import finished_by_tables

    (tmp_path / "metrics.csv").write_text("iteration,frames\n1,256\n2,512\n")
    test_rows = "frames,test_return_mean,horizon\n256,1.0,2048\n512,2.0,2048\n"
    (tmp_path / "test.csv").write_text(test_rows)
    assert finished_by_tables(tmp_path, 512, [2048])
    # killed between its two final evaluations: the 1,000-step row is missing
    assert not finished_by_tables(tmp_path, 512, [2048, 1000])
    (tmp_path / "test.csv").write_text(test_rows + "512,3.0,1000\n")
    assert finished_by_tables(tmp_path, 512, [2048, 1000])
    assert not finished_by_tables(tmp_path, 1024, [2048, 1000])  # not all frames yet


def test_standard_sweep_config_composes_the_study_grid():
    node = hydra_node("experiment=standard_sweep")
    assert node["sweeper"]["params"] == {
        "seed": "range(5)",
        "env": "hopper,walker2d,halfcheetah,ant,humanoid",
        "ue.uncertainty": "1.0,0.99,0.96",
    }
    assert node["sweep"] == {
        "dir": "results/mujoco-v5/runs",
        "subdir": "${hydra:runtime.choices.env}/u${ue.uncertainty}_seed${seed}",
    }


def test_standard_sweep_keeps_the_standard_algorithm():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        standard = compose("config", overrides=["experiment=standard", "env=ant"])
        sweep_cfg = compose("config", overrides=["experiment=standard_sweep", "env=ant"])
    # the same 8 envs per 2,048-frame batch and the same update; one core per run
    assert standard.env.num_envs * standard.collector.workers == sweep_cfg.env.num_envs == 8
    assert standard.collector.envs == sweep_cfg.collector.envs == 8
    assert sweep_cfg.collector.workers == 1 and sweep_cfg.resume == "auto"
    for key in ("optim", "policy", "advantage", "loss", "critic"):
        assert sweep_cfg[key] == standard[key], key
    # eval.workers follows collector.workers: the returns are the same for any number
    assert {**sweep_cfg.eval, "workers": 0} == {**standard.eval, "workers": 0}
    assert sweep_cfg.env.name == "Ant-v5" and sweep_cfg.env.max_episode_steps == 1000


def test_standard_sweep_writes_one_folder_per_task(recipe_module, tmp_path):  # noqa: F811
    # Hydra's basic launcher, in this process: the folders are the sweep config's, whatever
    # launcher runs the jobs
    done = run_main_here(recipe_module.main, [
        str(RECIPE), "-m", "experiment=standard_sweep", "hydra/launcher=basic",
        f"hydra.sweep.dir={tmp_path}", "seed=0", "env=hopper,ant",
        "ue.uncertainty=0.96", "collector.envs=2", "collector.frames_per_batch=128",
        "collector.total_frames=256", "optim.epochs=1", "eval.episodes=1", "eval.max_steps=16",
        "eval.interval=256", "checkpoint.interval=256", "policy.hidden=[16]",
        "critic.hidden=[16]", "compile.loss=false", "compile.policy=false"])  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    for task, env in (("hopper", "Hopper-v5"), ("ant", "Ant-v5")):
        run = tmp_path / task / "u0.96_seed0"
        assert [int(r["frames"]) for r in read_csv(run / "metrics.csv")] == [128, 256]
        assert f"name: {env}" in (run / "config.yaml").read_text()


def test_submitit_job_preempted_mid_run_is_requeued_and_resumes(tmp_path):
    """Slurm's pre-emption path, run here through submitit_local: the job gets USR2 (what
    Slurm sends before pre-empting or at its time limit), submitit checkpoints the launcher and
    requeues the job, and the requeued job resumes the run from its checkpoint (resume=auto)."""
    run = tmp_path / "u0.96_seed0"
    cmd = [sys.executable, str(RECIPE), "-m", *TINY, "collector.total_frames=4096",
           "checkpoint.interval=256", "eval.interval=1000000", f"hydra.sweep.dir={tmp_path}",
           "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10", "seed=0",
           "ue.uncertainty=0.96"]  # fmt: skip
    sweep_proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not (run / "metrics.csv").exists() or len(read_csv(run / "metrics.csv")) < 2:
            assert sweep_proc.poll() is None, sweep_proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "the job did not reach its second iteration"
            time.sleep(0.05)
        trainer = int((run / LOCK_FILE).read_text())  # the job's process holds the run's lock
        os.kill(trainer, signal.SIGUSR2)
        _, err = sweep_proc.communicate(timeout=300)
    finally:
        sweep_proc.kill()
    assert sweep_proc.returncode == 0, err[-3000:]
    assert not (run / "FAILED").exists()
    metrics = read_csv(run / "metrics.csv")
    assert [int(r["iteration"]) for r in metrics] == list(range(1, 17))  # contiguous
    # one launch, two starts of the run: submitit restarted the job, which resumed mid-run
    starts = read_csv(run / "provenance.csv")
    assert len(starts) == 2 and 0 < int(starts[1]["frames"]) < 4096
    assert read_csv(run / "test.csv")[-1]["frames"] == "4096"


def launcher_config(*overrides: str) -> dict:
    return hydra_node(*overrides)["launcher"]


def test_the_studies_take_the_slurm_and_ray_launchers_whole():
    """The sweeps' joblib default (n_jobs) does not leak into another launcher's node."""
    for study in ("experiment=paper_sweep", "experiment=standard_sweep"):
        slurm = launcher_config(study, "hydra/launcher=slurm_study")
        assert slurm["_target_"].endswith("SlurmLauncher") and "n_jobs" not in slurm
        assert (slurm["cpus_per_task"], slurm["tasks_per_node"], slurm["nodes"]) == (1, 1, 1)
        assert slurm["max_num_timeout"] >= 1
        assert slurm["additional_parameters"] == {"requeue": True}
        assert slurm["signal_delay_s"] >= 60 and slurm["timeout_min"] >= 60
        assert slurm["mem_gb"] >= 2
        ray = launcher_config(study, "hydra/launcher=ray_cluster")
        assert ray["_target_"].endswith("RayLauncher") and "n_jobs" not in ray
        assert ray["ray"]["remote"] == {"num_cpus": 1, "max_retries": 0}
        joblib = launcher_config(study)  # the studies' default: one job per available core
        assert joblib["_target_"].endswith("JoblibLauncher") and joblib["n_jobs"] == "${cores:}"


def test_cpu_model_names_the_family_and_model_of_the_first_processor(tmp_path):
    """Hosts sold under one name ("AMD EPYC") differ in speed: provenance and the benchmarks'
    headers carry the family and model numbers of the first processor's block."""
    from recipes.runs.files import cpu_model

    info = tmp_path / "cpuinfo"
    block = "processor\t: {i}\ncpu family\t: {f}\nmodel\t\t: 2\nmodel name\t: AMD EPYC\n"
    info.write_text(block.format(i=0, f=26) + "\n" + block.format(i=1, f=25))
    assert cpu_model(info) == "AMD EPYC (family 26, model 2)"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU\n")
    assert cpu_model(info) == "Some CPU"
