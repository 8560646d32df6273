"""Shared builders for the tests (tiny actors, a tiny vectorised gymnasium env) and the test
processes' settings: OpenMP's wait policy and the workers' start method."""

from __future__ import annotations

import multiprocessing
import os

# Two test workers share the machine's cores, each running torch with as many threads: an
# OpenMP thread that waits for a descheduled peer sleeps instead of spinning on a core the other
# worker needs (set before torch loads; the tests' subprocesses inherit it). Results unchanged.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import gymnasium as gym
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import distributions as D
from torchrl.envs import Compose, DoubleToFloat, GymWrapper, RewardSum, StepCounter, TransformedEnv
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal

from torchrl_ue import AnnealedNormalScale

DISTRIBUTIONS = {
    "normal": D.Normal,
    "independent_normal": IndependentNormal,
    "tanh_normal": TanhNormal,
}


def make_actor(
    distribution: str = "tanh_normal",
    obs_dim: int = 3,
    act_dim: int = 2,
    annealed_scale: bool = False,
    seed: int = 0,
) -> ProbabilisticActor:
    torch.manual_seed(seed)
    if annealed_scale:
        net = torch.nn.Sequential(
            torch.nn.Linear(obs_dim, 16),
            torch.nn.Tanh(),
            torch.nn.Linear(16, act_dim),
            AnnealedNormalScale(1_000),
        )
    else:
        net = torch.nn.Sequential(
            torch.nn.Linear(obs_dim, 16),
            torch.nn.Tanh(),
            torch.nn.Linear(16, 2 * act_dim),
            NormalParamExtractor(),
        )
    kwargs = {"low": -torch.ones(act_dim), "high": torch.ones(act_dim)}
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=DISTRIBUTIONS[distribution],
        distribution_kwargs=kwargs if distribution == "tanh_normal" else {},
        return_log_prob=True,
    )


def perturb_(module: torch.nn.Module, scale: float = 0.1, seed: int = 1) -> None:
    """Moves every trainable parameter, as an optimiser step would."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            if p.requires_grad:
                p.add_(scale * torch.randn(p.shape, generator=gen))


def make_pendulum_env(num_envs: int = 2, horizon: int = 40, seed: int = 0) -> TransformedEnv:
    """A vectorised Pendulum built the safe way (autoreset DISABLED), seeded at construction
    (a Collector resets its env before ``set_seed`` could act)."""
    venv = SyncVectorEnv(
        [lambda: gym.make("Pendulum-v1") for _ in range(num_envs)],
        autoreset_mode=AutoresetMode.DISABLED,
    )
    env = TransformedEnv(
        GymWrapper(venv),
        Compose(DoubleToFloat(), StepCounter(horizon), RewardSum()),
    )
    env.set_seed(seed)
    return env


def use_forkserver() -> None:
    """Worker processes fork from a server that has imported torch, TorchRL, the recipe's
    builders and these with the cyclic collector off, then frozen its heap and turned the
    collector on again, as the recipe's workers do when it runs as a
    script, instead of each spawned worker importing them again (importing TorchRL chooses
    spawn). Forkserver workers, like spawned ones, receive the policy and the env builders
    pickled. Where there is no forkserver (Windows), the default stays."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return
    multiprocessing.set_start_method("forkserver", force=True)
    multiprocessing.set_forkserver_preload(
        [
            "recipes.builders.paused_preload",
            "tests.conftest",
            "recipes.builders.factories",
            "recipes.builders.frozen_preload",
        ]
    )


def pytest_configure(config):
    """In-process tests' collector and env workers use :func:`use_forkserver`; the scripts the
    tests run keep their own start method."""
    use_forkserver()


@pytest.fixture(params=sorted(DISTRIBUTIONS))
def distribution(request) -> str:
    return request.param


@pytest.fixture(scope="session")
def joblib_sweep(tmp_path_factory):
    """One joblib sweep of 3 tiny runs (U = 0.9, 1.0 and the invalid 1.5), made once per
    worker: the sweep tests' and the Ray launcher test's reference."""
    from tests.test_sweep import JOBLIB, sweep

    sweep_dir = tmp_path_factory.mktemp("joblib_sweep")
    return sweep_dir, sweep(sweep_dir, *JOBLIB)
