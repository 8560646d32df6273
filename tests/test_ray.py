"""Ray: TorchRL's Ray collector running PPO-UE exactly, and the studies' sweeps launched on a
local one-node Ray cluster with the Hydra Ray launcher (the ``ray`` extra)."""

from __future__ import annotations

import importlib.util
import secrets
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.conftest import make_pendulum_env
from tests.recipe_helpers import TIME_COLUMNS, read_csv
from tests.test_compose import (
    BATCHES,
    FRAMES,
    U,
    collect_and_check,
    free_port,
    pendulum_gate,
    run_until_refused,
)
from tests.test_sweep import sweep
from torchrl_ue import ThresholdScheduler

pytestmark = [
    pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the ray extra"),
    # one worker runs them in turn: `ray stop` ends every Ray instance of this machine
    pytest.mark.xdist_group("ray"),
]


@pytest.fixture(scope="module")
def ray_cluster():
    """A one-node Ray cluster on 127.0.0.1 (`ray start --head`) for this module's tests,
    stopped after them.

    Ray >= 2.61 starts clusters with token authentication; the cluster gets a token of its
    own in its temporary directory (``RAY_AUTH_TOKEN_PATH``, inherited by ``ray start``, this
    process's ``ray.init`` and the sweeps' subprocesses), never the one in ``~/.ray``."""
    ray_cli = Path(sys.executable).with_name("ray")
    temp_dir = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # Ray's socket paths: <= 107 bytes
    token = Path(temp_dir) / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    env = pytest.MonkeyPatch()
    env.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    env.delenv("RAY_AUTH_TOKEN", raising=False)
    port = free_port()
    start = [
        str(ray_cli), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
        "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats",
        f"--temp-dir={temp_dir}",
    ]  # fmt: skip
    try:
        proc = subprocess.run(start, capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, proc.stderr[-3000:]
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([str(ray_cli), "stop", "--force"], capture_output=True, timeout=120)
        env.undo()
        shutil.rmtree(temp_dir, ignore_errors=True)


def ready(collector) -> None:
    """Waits for the remote collectors to be built, then forms the weight sync.

    ``set_seed`` returns once every remote collector has answered (a Ray actor answers after
    its construction), so the weight sync's first ``update_policy_weights_()``, whose gloo group
    TorchRL forms within a fixed 60 s, runs while the actors are idle instead of while they
    still import and build their envs (on a loaded machine that took longer than 60 s)."""
    collector.set_seed(0)
    collector.update_policy_weights_()


def test_ray_backend_runs_ppo_ue_exactly_when_synchronous_and_never_yields_a_stale_batch(
    ray_cluster,
):
    import ray
    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import RayCollector

    ray.init(address=ray_cluster, log_to_driver=False)
    kwargs = {
        "frames_per_batch": FRAMES,
        "total_frames": FRAMES * BATCHES,
        "collector_kwargs": {"auto_register_policy_transforms": False},
    }
    two = [make_pendulum_env, make_pendulum_env]
    try:
        gate = pendulum_gate()
        sched = ThresholdScheduler(gate, uncertainty=float(U))
        collector = Collector(two, gate, backend="ray", sync=True, postproc=sched, **kwargs)
        assert type(collector) is RayCollector  # what Collector(backend="ray") builds
        ready(collector)
        collect_and_check(collector, gate, sched)
        # asynchronous (Ray's default): the postproc runs on the driver, uncopied; a batch
        # gated by an earlier state is refused when it arrives
        gate = pendulum_gate()
        sched = ThresholdScheduler(gate, uncertainty=float(U))
        collector = Collector([make_pendulum_env], gate, backend="ray", postproc=sched, **kwargs)
        ready(collector)
        for k, data in enumerate(run_until_refused(collector, gate)):
            assert int(data["ue_batch"].min()) == int(data["ue_batch"].max()) == k
    finally:
        ray.shutdown()


def without_times(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in TIME_COLUMNS} for row in rows]


def test_ray_launcher_sweep_equals_the_joblib_sweep(tmp_path, ray_cluster, joblib_sweep):
    by_joblib_sweep, _ = joblib_sweep  # tests/test_sweep.py's sweep, the same jobs by joblib
    address = f"hydra.launcher.ray.init.address={ray_cluster}"
    sweep(tmp_path, "hydra/launcher=ray_cluster", address, "seed=0", "ue.uncertainty=0.9,1.0")
    for run in ("u0.9_seed0", "u1.0_seed0"):
        by_ray, by_joblib = tmp_path / run, by_joblib_sweep / run
        assert not (by_ray / "FAILED").exists()
        ray_metrics = read_csv(by_ray / "metrics.csv")
        assert [int(r["frames"]) for r in ray_metrics] == [256, 512]
        assert without_times(ray_metrics) == without_times(read_csv(by_joblib / "metrics.csv"))
        assert read_csv(by_ray / "test.csv") == read_csv(by_joblib / "test.csv")
