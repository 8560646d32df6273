"""Every shell command of the README runs as written on a fresh clone: each `python recipes/...`
line names a script that exists and options it takes, each Hydra app's overrides compose and
pass the app's own config check, each `pip install -e ".[x]"` names extras the project has."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import tomllib
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CONFIGS = str(ROOT / "configs")
# the Hydra apps: their config and their own config check (module, function)
HYDRA_APPS = {
    "recipes/ppo_ue.py": ("config", "recipes.checks.ppo_ue_config", "validate"),
    "recipes/mappo_ue.py": ("mappo_ue", "recipes.checks.mappo_ue_config", "validate_mappo"),
    "recipes/ppo_ue_trainer.py": (
        "ppo_ue_trainer",
        "recipes.checks.trainer_config",
        "validate_trainer",
    ),
}
ARGPARSE_APPS = {"recipes/evaluate.py": ("recipes.evaluate", "parser")}
# set-up lines of the first screen that need no check beyond being these
PLAIN = (
    "python3 -m venv .venv",
    ". .venv/bin/activate",
    "pip install torch==2.13.0",
    "python -m pytest -q -n 2",
)


def readme_commands() -> list[str]:
    """Each command of the README's ``bash`` blocks (continuation lines joined, comments and
    ``&&`` chains split) and of its inline ``python recipes/...`` spans."""
    text = README.read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line).strip()
            commands += [part.strip() for part in line.split("&&") if part.strip()]
    commands += re.findall(r"`(python recipes/[^`]+)`", text.replace("\\|", "|"))
    return commands


def first_of_each_sweep(overrides: list[str]) -> list[str]:
    """A multirun's overrides with each sweep (``a,b``, ``range(...)``) at its first value."""
    parsed = OverridesParser.create().parse_overrides(overrides)
    out = []
    for override, text in zip(parsed, overrides):
        if override.is_sweep_override():
            value = next(iter(override.sweep_string_iterator()))
            out.append(f"{override.get_key_element()}={value}")
        else:
            out.append(text)
    return out


def composed(config_name: str, overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose(config_name, overrides=overrides, return_hydra_config=True)


def check_hydra_app(script: str, args: list[str]) -> None:
    config_name, module, function = HYDRA_APPS[script]
    if script == "recipes/ppo_ue_trainer.py":
        import torchrl_ue.trainers  # noqa: F401  (the app's import: registers trainer=ppo_ue)
    overrides = [a for a in args if a not in ("-m", "--multirun")]
    overrides = [o.replace("DIR", "/tmp/readme-dir").replace("=P", "=partition") for o in overrides]
    if "-m" in args:
        overrides = first_of_each_sweep(overrides)
    cfg = composed(config_name, overrides)
    validate = getattr(__import__(module, fromlist=[function]), function)
    from omegaconf import open_dict

    with open_dict(cfg):
        del cfg["hydra"]
    import torch

    from recipes.checks.toolkit import ConfigError

    if "device=cuda" in overrides and not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="device='cuda' is invalid: a CUDA device"):
            validate(cfg)
        return
    validate(cfg)


def check_argparse_app(script: str, args: list[str], tmp_path: Path) -> None:
    module, function = ARGPARSE_APPS[script]
    parser = getattr(__import__(module, fromlist=[function]), function)()
    parser.parse_args([a.replace("DIR", str(tmp_path)) for a in args])


def check_script_options(script: str, args: list[str]) -> None:
    """A script without a parser function: each ``--option`` it is given is one it defines."""
    source = (ROOT / script).read_text()
    for option in (a for a in args if a.startswith("--")):
        assert f'"{option.split("=")[0]}"' in source, f"{script} has no option {option}"


def check_extras(command: str) -> None:
    extras = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    )
    named = re.search(r'pip install -e "\.\[([\w,]+)\]"', command)
    assert named, command
    assert set(named.group(1).split(",")) <= extras, command


def test_the_readme_holds_its_two_first_screen_commands():
    first = README.read_text().split("\n## ")[0]
    assert 'pip install -e ".[test]" && python recipes/ppo_ue.py' in first
    assert ". .venv/bin/activate && python -m pytest -q -n 2" in first
    ci = (ROOT / ".ci" / "run").read_text()
    assert 'pip install -e ".[test]"' in ci and "python -m pytest -q -n 2" in ci


COMMANDS = readme_commands()


@pytest.mark.parametrize("command", COMMANDS, ids=[c[:60] for c in COMMANDS])
def test_each_readme_command_is_one_the_project_runs(command, tmp_path):
    words = shlex.split(command)
    if command in PLAIN:
        return
    if command.startswith("pip install -e"):
        check_extras(command)
        return
    assert words[0] == "python" and words[1].startswith("recipes/"), f"unchecked: {command}"
    script, args = words[1], words[2:]
    assert (ROOT / script).is_file(), script
    if script in HYDRA_APPS:
        check_hydra_app(script, args)
    elif script in ARGPARSE_APPS:
        check_argparse_app(script, args, tmp_path)
    else:
        check_script_options(script, args)


def test_the_readme_commands_cover_every_app():
    scripts = {shlex.split(c)[1] for c in COMMANDS if c.startswith("python recipes/")}
    assert set(HYDRA_APPS) | set(ARGPARSE_APPS) <= scripts
    assert len(COMMANDS) >= 25


@pytest.mark.parametrize("experiment", ["paper", "standard"])
def test_the_readme_eager_line_turns_off_every_compiled_part(experiment):
    (eager,) = [c for c in README.read_text().splitlines() if "# eager" in c]
    overrides = shlex.split(eager.split("#")[0])[2:]
    cfg = composed("config", [f"experiment={experiment}", *overrides])
    assert not any(cfg.compile[k] for k in ("step", "advantage", "policy", "loss")), eager
