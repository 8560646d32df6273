"""A refused composition ends its process: exit status, one line, and no process left behind.

Each case runs in a process of its own session, so that whatever it started (collector workers,
a forkserver) is found afterwards by its session id, even once re-parented."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from functools import partial

import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.collectors import Collector, MultiAsyncCollector
from torchrl.objectives import ClipPPOLoss

from recipes.builders.factories import make_actor_for, make_critic_for, make_env
from recipes.checks.toolkit import ConfigError
from tests.recipe_helpers import ROOT

TIME_LIMIT = 30  # seconds from start to exit, workers included
TRAINER = [sys.executable, "recipes/ppo_ue_trainer.py"]

BY_HAND = """
import sys
from torchrl.collectors import Collector, MultiAsyncCollector
from tests.conftest import make_pendulum_env
from tests.test_compose import pendulum_gate
from torchrl_ue import ThresholdScheduler

if __name__ == "__main__":
    gate = pendulum_gate()
    scheduler = ThresholdScheduler(gate, uncertainty=0.5)
    kwargs = dict(frames_per_batch=80, total_frames=320, postproc=scheduler,
                  auto_register_policy_transforms=False)
    one = [make_pendulum_env]  # one worker: the refusal is the same for any number
    try:
        if sys.argv[1] == "MultiAsyncCollector":
            MultiAsyncCollector(one, gate, **kwargs)
        else:
            Collector(one, gate, backend="process", **kwargs)
    except TypeError as err:
        if sys.argv[2] == "keep":
            KEPT = err  # as a notebook, Hydra or any framework keeps the traceback
        print(err, file=sys.stderr)
        sys.exit(1)
"""


def session_members(session: int) -> list[int]:
    """Live processes of a session (``/proc/<pid>/stat`` field 6)."""
    members = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == session and fields[0] != "Z":
                members.append(int(entry))
    return members


def run_alone(command: list[str]) -> tuple[int, str, float, list[int]]:
    """(exit status, stderr, seconds, processes of its session still alive after it exited)."""
    start = time.monotonic()
    proc = subprocess.Popen(
        command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    try:
        _, err = proc.communicate(timeout=TIME_LIMIT + 30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"{' '.join(command[-2:])} still running after {TIME_LIMIT + 30} s")
    elapsed = time.monotonic() - start
    time.sleep(0.5)  # a worker ending with its parent
    left = session_members(proc.pid)
    for pid in left:  # never leave them behind, even when the test fails
        os.kill(pid, signal.SIGKILL)
    return proc.returncode, err, elapsed, left


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "command, message",
    [
        (
            [*TRAINER, "trainer.collector._target_=torchrl.collectors.MultiAsyncCollector",
             "+trainer.collector.num_workers=2"],
            "MultiAsyncCollector collects asynchronously",
        ),
        (
            [*TRAINER, "+trainer.collector.backend=process"],
            "Collector(backend='process') collects asynchronously unless sync=True",
        ),
        # TorchRL 0.14.1: with the traceback kept, a shut-down asynchronous multi-process
        # collector can hang the interpreter at exit (its weight-sync scheme's __del__ starts a
        # queue thread during finalisation; docs/composing.md), which the project cannot reach
        ([sys.executable, "-c", BY_HAND, "MultiAsyncCollector", "drop"],
         "cannot be copied or pickled"),
        ([sys.executable, "-c", BY_HAND, "Collector(backend=process)", "drop"], "cannot be copied"),
    ],
    ids=["trainer-MultiAsyncCollector", "trainer-backend=process", "by-hand-MultiAsyncCollector",
         "by-hand-backend=process"],
)  # fmt: skip
def test_a_refused_composition_exits_at_once_and_leaves_no_process(tmp_path, command, message):
    if command[:2] == TRAINER:
        command = [*command, f"hydra.run.dir={tmp_path / 'run'}"]
    code, err, elapsed, left = run_alone(command)
    assert code != 0 and elapsed < TIME_LIMIT, (code, elapsed, err[-2000:])
    lines = [line for line in err.strip().splitlines() if "Warning" not in line]
    lines = [line for line in lines if not line.startswith("  ")]  # warnings' source lines
    assert len(lines) == 1 and message in lines[0], err[-2000:]
    assert not left, f"processes left behind: {left}"
    if command[:2] == TRAINER:
        assert code == 2 and not (tmp_path / "run").exists()


def test_make_ue_trainer_refuses_an_asynchronous_collector_before_any_worker_starts():
    from torchrl_ue.trainers import make_ue_trainer

    make = partial(make_env, "Pendulum-v1", 2, 200)
    policy = {"hidden": [8], "activation": "tanh", "head_gain": 1.0, "distribution": "normal",
              "std": "learned", "log_std_init": 0.0}  # fmt: skip
    before = set(multiprocessing.active_children())
    for collector, message in [
        (partial(MultiAsyncCollector, [make, make]), "MultiAsyncCollector collects async"),
        (partial(Collector, [make, make], backend="process"), "unless sync=True"),
    ]:
        with pytest.raises(ValueError, match=message) as err:
            make_ue_trainer(
                "ppo",
                uncertainty=0.5,
                actor_network=partial(make_actor_for, "Pendulum-v1", 200, policy),
                critic_network=partial(make_critic_for, "Pendulum-v1", 200, {"hidden": [8],
                                       "activation": "tanh"}),
                collector=partial(collector, frames_per_batch=64, total_frames=128),
                loss_module=ClipPPOLoss,
                optimizer=partial(torch.optim.Adam, lr=1e-3),
            )  # fmt: skip
        assert "\n" not in str(err.value)
        assert set(multiprocessing.active_children()) == before  # nothing was started


def trainer_config(*overrides: str):
    import torchrl_ue.trainers  # noqa: F401  (registers trainer=ppo_ue)

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        return compose("ppo_ue_trainer", overrides=list(overrides))


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["frames_per_batch=0"], "frames_per_batch=0 is invalid: a positive integer"),
        (["frames_per_batch=2049"], "frames_per_batch=2049 is invalid: a multiple of 8"),
        (["minibatch_size=4096"], "minibatch_size=4096 is invalid: an integer in [1, "),
        (["trainer.num_epochs=0"], "trainer.num_epochs=0 is invalid: a positive integer"),
        (["trainer.total_frames=100"], "trainer.total_frames=100 is invalid: an integer at least"),
        (["env.name=NoSuchEnv-v0"], "env.name='NoSuchEnv-v0' is invalid: a registered gymnasium"),
        (["env.name=CartPole-v1"], "an env with Box observations and actions"),
        (["trainer.collector._target_=torch.nn.Linear"], "is invalid: a TorchRL collector class"),
        (["trainer.collector._target_=torchrl.collectors.MultiSyncCollector"],
         "trainer.collector.num_workers=None is invalid: a positive integer"),
        (["trainer.collector._target_=torchrl.collectors.MultiSyncCollector",
          "+trainer.collector.num_workers=3"], "a multiple of env.num_envs x"),
        (["trainer.uncertainty=1.5"], "trainer.uncertainty=1.5 is invalid: a number in [0, 1]"),
        (["trainer.eps=0"], "trainer.eps=0.0 is invalid: a positive number"),
        (["test.episodes=0"], "test.episodes=0 is invalid: a positive integer"),
    ],
)  # fmt: skip
def test_the_trainer_apps_bad_values_are_named_in_one_line(overrides, message):
    from recipes.checks.trainer_config import validate_trainer

    validate_trainer(trainer_config())  # the shipped config passes
    with pytest.raises(ConfigError) as err:
        validate_trainer(trainer_config(*overrides))
    assert str(err.value).startswith("config error: ") and message in str(err.value)
    assert "\n" not in str(err.value)


def test_the_trainer_app_exits_2_on_a_bad_value_and_writes_nothing(tmp_path):
    proc = subprocess.run(
        [*TRAINER, "trainer.eps=-1", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip() == "config error: trainer.eps=-1.0 is invalid: a positive number"
    assert not (tmp_path / "run").exists()
