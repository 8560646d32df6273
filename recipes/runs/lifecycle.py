"""One life for every run directory, whichever app trains in it.

    validate the config (nothing touched) -> hold the run lock -> (resume) read and vet the
    checkpoint and the run's saved config -> build and load -> only then write -> train -> end

:func:`start` does the steps up to the building: a refused start (bad value, held lock,
unreadable or incompatible checkpoint, an override that would change a resumed run) prints
one line, exits with status 2 and leaves every file of an existing run directory as it was,
and no new directory behind. A resume continues the run as it was configured: its saved
config is the truth. An override on resume that changes a result-bearing key is refused
naming the key, the saved and the given value; the app's *free* keys (threads, logger output,
progress, the frame budget, ...) may differ and are recorded in ``provenance.csv``.
:meth:`RunStart.accept` is the first write, once the app has built its objects and loaded the
checkpoint into them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from recipes.checks.toolkit import ConfigError
from recipes.runs.ending import FAILED, fail, hold
from recipes.runs.files import (
    CheckpointError,
    CSVTable,
    check_compatible,
    finished_by_tables,
    load_checkpoint,
    provenance,
)
from recipes.runs.guards import NonFiniteError
from recipes.runs.records import Progress

CONFIG_FILE = "config.yaml"


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a.b": value}`` for every leaf of a nested dict (lists are leaves)."""
    if not isinstance(tree, dict) or not tree:
        return {prefix: tree}
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        flat.update(flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return flat


def covers(prefixes: Sequence[str], key: str) -> bool:
    """Whether ``key`` is one of ``prefixes`` or lies below one ("" covers every key)."""
    return any(p == "" or key == p or key.startswith(p + ".") for p in prefixes)


def group_keys(config_dir: Path | None, group: str, option: str, package: str) -> list[str]:
    """The keys a group option sets: the leaves of ``configs/<group>/<option>.yaml`` (and of
    the options of the same group it builds on, ``defaults: [- standard]``) under its package;
    the whole package where there is no such file (an option from Hydra's ConfigStore)."""
    path = None if config_dir is None else Path(config_dir) / group / f"{option}.yaml"
    if path is None or not path.is_file():
        return [package]
    node = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    keys = []
    for parent in node.pop("defaults", []) or []:
        if isinstance(parent, str) and parent != "_self_":
            keys += group_keys(config_dir, group, parent, package)
    node.pop("hydra", None)
    keys += [f"{package}.{k}" if package else k for k in flatten(node)]
    return keys


def overridden_keys(
    overrides: Sequence[str], groups: dict[str, str], config_dir: Path | None = None
) -> list[str]:
    """The config keys a command line's overrides set: ``a.b=v`` sets ``a.b``; a group
    override (``env=hopper``) sets the keys of that option (``groups[name]`` is the package
    the group fills, "" for a global one such as ``experiment``). Hydra's own keys and
    ``resume`` set none."""
    keys = []
    for override in overrides:
        key, _, value = override.lstrip("+~").partition("=")
        if key.startswith("hydra") or key == "resume":
            continue
        if key in groups:
            keys += group_keys(config_dir, key, value, groups[key])
        else:
            keys.append(key)
    return [k for k in keys if k != "resume"]


def resume_config(
    given: DictConfig,
    saved: dict[str, Any],
    overridden: Sequence[str],
    free: Sequence[str],
    run_dir: Path,
) -> tuple[DictConfig, dict[str, tuple[Any, Any]]]:
    """The config a resumed run continues with: ``saved`` (the run's own, resolved), with the
    ``free`` keys as ``given``. Returns it and the free keys that changed (``key: (saved,
    given)``). Raises :class:`ConfigError` for the first other key that ``given`` sets through
    an override (``overridden``) to another value than ``saved``; keys set by no override keep
    their saved value (new defaults, or defaults that follow the machine, do not reach a run)."""
    now = flatten(OmegaConf.to_container(given, resolve=True))
    before = flatten(saved)
    merged, changed = dict(now), {}
    for key, value in now.items():
        if key == "resume" or key not in before or before[key] == value:
            continue  # resume: how this start treats the directory, not how the run trains
        if covers(free, key):
            changed[key] = (before[key], value)
        elif covers(overridden, key):
            raise ConfigError(
                key,
                value,
                f"{before[key]!r}, as the run in {run_dir} was configured (a resume continues "
                "a run as it was started: drop the override, or start a new run elsewhere)",
            )
        else:
            merged[key] = before[key]
    tree: dict[str, Any] = {}
    for key, value in merged.items():
        node = tree
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return OmegaConf.create(tree), changed


@dataclass
class RunStart:
    """An accepted start: the config to run with, the checkpoint state to continue from (None:
    a fresh run), and the free keys that differ from the run's saved config."""

    cfg: DictConfig
    run_dir: Path
    state: dict | None
    frames: int = 0
    changed: dict[str, tuple[Any, Any]] = field(default_factory=dict)

    def refuse(self, message: str) -> None:
        """A refusal after :func:`start` but before :meth:`accept` (say, a checkpoint that does
        not load into the built objects): one line, exit status 2, nothing written."""
        fail(message, self.run_dir)

    def accept(self, tables: dict[CSVTable, str]) -> None:
        """The first write: FAILED removed, ``config.yaml`` saved, the ``tables`` cleared (a
        fresh run) or cut back to the checkpoint (each by its column that counts ``iteration``
        or ``frames``), and a row in ``provenance.csv``."""
        (self.run_dir / FAILED).unlink(missing_ok=True)
        OmegaConf.save(self.cfg, self.run_dir / CONFIG_FILE, resolve=True)
        starts = CSVTable(self.run_dir / "provenance.csv")
        if self.state is None:
            for table in (*tables, starts):
                table.clear()
        else:
            for table, column in tables.items():
                table.truncate(column, self.state[column] if column in self.state else self.frames)
        row = provenance(self.frames)
        row["changed"] = "; ".join(f"{k}={g!r} (was {s!r})" for k, (s, g) in self.changed.items())
        starts.write(row)

    @contextlib.contextmanager
    def training(self, progress: Progress, *closers: Callable[[], Any]) -> Iterator[tqdm]:
        """The training loop's block: a progress bar over the run's frames from where it
        stands, the run's clock started (``progress.start_clock``); a non-finite value
        (:class:`NonFiniteError`) ends the run in one line with exit status 3; the bar and
        each of ``closers`` (the collector's shutdown, ...) are closed however the block ends."""
        bar = tqdm(total=progress.total, initial=progress.frames, unit="frames", dynamic_ncols=True)
        progress.start_clock()
        try:
            yield bar
        except NonFiniteError as err:
            fail(err, self.run_dir, status=3)
        finally:
            bar.close()
            for close in closers:
                close()


def holds_checkpoint(resume, run_dir: Path, checkpoint: str) -> bool:
    """Whether ``run_dir`` holds ``checkpoint``; refuses (one line, exit 2) ``resume=false`` on a
    directory that holds one and ``resume=true`` on one that does not."""
    has_checkpoint = (run_dir / checkpoint).exists()
    if resume is False and has_checkpoint:
        fail(
            ConfigError("resume", False, f"{run_dir} already holds a run; pass resume=true"),
            run_dir,
        )
    if resume is True and not has_checkpoint:
        fail(
            ConfigError("resume", True, f"{run_dir} holds no {checkpoint} to resume from"), run_dir
        )
    return has_checkpoint


def read_recipe_checkpoint(path: Path) -> tuple[dict, dict, int]:
    """A recipe checkpoint: its state, the config it was written with, its frames."""
    state = load_checkpoint(path)
    return state, state.get("config") or {}, int(state["frames"])


@contextlib.contextmanager
def start(
    cfg: DictConfig,
    run_dir: Path,
    *,
    validate: Callable[[DictConfig], None],
    checkpoint: str,
    horizons: Callable[[DictConfig], Sequence[int]],
    structural: Sequence[str],
    free: Sequence[str],
    groups: dict[str, str],
    overrides: Sequence[str],
    config_dir: str | Path | None = None,
    total_frames: Callable[[DictConfig], int] = lambda c: int(c.collector.total_frames),
    read_state: Callable[[Path], tuple[dict, dict, int]] = read_recipe_checkpoint,
) -> Iterator[RunStart]:
    """Validates ``cfg``, holds the run lock for the block and decides the start: a fresh run,
    a resume (the checkpoint read, its config vetted and taken as the run's config), or an exit
    with status 0 for a run already complete (by its checkpoint or, under ``resume=auto``
    without one, by its CSVs at every test horizon of ``horizons(cfg)``).

    Args:
        cfg: the composed config.
        run_dir: the run directory (Hydra's output directory).
        validate: the app's config check (raises :class:`ConfigError`).
        checkpoint: the checkpoint's file name in ``run_dir``.
        horizons: the test horizons a complete run has a final row of in ``test.csv``.
        structural: the keys that shape the checkpoint's tensors (named in a refusal).
        free: the keys that may differ on resume (prefixes).
        groups: the app's config groups and the package each sets (for ``overrides``).
        overrides: the command line's overrides (Hydra's ``overrides.task``).
        config_dir: the app's config folder (where its group options are read).
        total_frames: the run's frame budget in a config.
        read_state: reads the checkpoint (raises :class:`CheckpointError`): its state, the
            config it was written with, its frames.
    """
    try:
        validate(cfg)
    except ConfigError as err:
        fail(err, run_dir)
    with hold(run_dir):  # before anything in the run dir is read
        has_checkpoint = holds_checkpoint(cfg.resume, run_dir, checkpoint)
        total = total_frames(cfg)
        if (
            cfg.resume == "auto"
            and not has_checkpoint
            and finished_by_tables(run_dir, total, horizons(cfg))
        ):
            print(f"{run_dir}: already complete (by its CSVs), nothing to do")
            raise SystemExit(0)
        if not (has_checkpoint and cfg.resume):
            yield RunStart(cfg, run_dir, None)
            return
        try:
            state, saved, frames = read_state(run_dir / checkpoint)
            check_compatible(saved, OmegaConf.to_container(cfg, resolve=True), structural)
        except CheckpointError as err:
            fail(f"error: cannot resume from {run_dir / checkpoint}: {err}", run_dir)
        try:
            resumed, changed = resume_config(
                cfg, saved, overridden_keys(overrides, groups, config_dir), free, run_dir
            )
            validate(resumed)
        except ConfigError as err:
            fail(err, run_dir)
        if frames >= total_frames(resumed):
            print(f"{run_dir}: already complete ({frames} frames), nothing to do")
            raise SystemExit(0)
        yield RunStart(resumed, run_dir, state, frames, changed)
