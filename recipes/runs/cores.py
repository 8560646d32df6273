"""How many cores a run uses, from the cores this process may run on.

The config's defaults follow the machine through three OmegaConf resolvers, registered when
``recipes`` is imported (before Hydra composes a config):

- ``${cores:}``: the cores available to this process (``os.sched_getaffinity``: a
  ``taskset``, a container's cpuset or a Slurm allocation count, not the machine's total);
- ``${workers:ENVS}``: collector workers for ENVS environments: the most that divides ENVS
  without exceeding the available cores, so every worker steps the same number of envs;
- ``${per_worker:ENVS,WORKERS}``: the envs each worker steps (ENVS / WORKERS).

A run's data depend on the total number of environments (``collector.envs``: each batch is
``frames_per_batch / envs`` steps of each), not on how they are spread over processes, so a
machine with more cores spreads the same envs over more workers instead of stepping more envs.
"""

from __future__ import annotations

import os

from omegaconf import OmegaConf


def available_cores() -> int:
    """The cores this process may run on (all of the machine's where affinity is unknown)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def workers_for(envs: int, cores: int | None = None) -> int:
    """The largest divisor of ``envs`` that is at most ``cores`` (the available cores)."""
    cores = available_cores() if cores is None else cores
    envs = int(envs)
    return max((d for d in range(1, min(envs, max(cores, 1)) + 1) if envs % d == 0), default=1)


def per_worker(envs: int, workers: int) -> int | float:
    """``envs / workers``: an int where it divides, else the fraction (which the config's
    validation rejects, naming both keys)."""
    envs, workers = int(envs), int(workers)
    if workers >= 1 and envs % workers == 0:
        return envs // workers
    return envs / workers if workers else float("nan")


def register_resolvers() -> None:
    """Registers ``cores``, ``workers`` and ``per_worker`` (idempotent)."""
    for name, fn in (
        ("cores", lambda: available_cores()),
        ("workers", workers_for),
        ("per_worker", per_worker),
    ):
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, fn)
