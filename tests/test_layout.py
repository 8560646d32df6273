"""The house: the apps at the top of recipes/, each role in one folder, imports one way."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
APPS = {"ppo_ue.py", "mappo_ue.py", "ppo_ue_trainer.py", "evaluate.py"}
# each role and the roles it may import from (the apps may import every role but analysis;
# nothing imports an app)
ROLES = {
    "builders": set(),
    "checks": {"builders"},
    "runs": {"checks"},
    "evaluation": {"builders", "checks", "runs"},
    "analysis": {"builders", "checks", "runs", "evaluation"},
    "apps": {"builders", "checks", "runs", "evaluation"},
}
# names that would shadow an installed library for a script run from recipes/
LIBRARIES = {"mujoco", "vmas", "gym", "gymnasium", "torch", "torchrl", "tensordict", "hydra", "ray"}


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def role_of_module(name: str) -> str | None:
    parts = name.split(".")
    if parts[0] != "recipes" or len(parts) < 2:
        return None
    return parts[1] if parts[1] in ROLES else "apps"


def role_of_file(path: Path) -> str:
    rel = path.relative_to(RECIPES).parts
    return rel[0] if len(rel) > 1 else "apps"


def test_the_apps_are_at_the_top_and_each_role_has_a_folder():
    top = {p.name for p in RECIPES.glob("*.py")}
    assert top == APPS | {"__init__.py"}
    folders = {p.name for p in RECIPES.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == set(ROLES) - {"apps"}
    assert all((RECIPES / f / "__init__.py").is_file() for f in folders)
    names = {p.stem for p in RECIPES.rglob("*.py")} | folders
    assert not names & LIBRARIES


def test_imports_go_one_way_between_the_roles():
    wrong = []
    for path in sorted(RECIPES.rglob("*.py")):
        mine = role_of_file(path)
        for module in imported_modules(path):
            theirs = role_of_module(module)
            if theirs is not None and theirs != mine and theirs not in ROLES[mine]:
                wrong.append(f"{path.relative_to(ROOT)} imports {module}")
    assert wrong == []


def test_no_private_name_is_imported_across_modules():
    private = []
    for path in sorted(RECIPES.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("recipes"):
                private += [f"{path.name}: {node.module}.{a.name}" for a in node.names
                            if a.name.startswith("_")]  # fmt: skip
    assert private == []


def python_output(code: str) -> str:
    """What ``python -c code`` prints, run from the repository root; it must exit 0."""
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_the_multi_agent_app_does_not_load_gymnasium():
    code = "import sys, recipes.mappo_ue; print('gymnasium' in sys.modules)"
    stdout = python_output(code)
    assert stdout.strip() == "False"


def test_the_forkserver_preload_loads_the_compilers_backend_that_the_builders_leave_unloaded():
    """Workers fork with inductor loaded only through ``compiler_preload``: the builders a
    trainer imports do not load it (its first compiled step does), the preload does."""
    backend = "'torch._inductor.compile_fx' in sys.modules"
    code = (
        f"import sys, recipes.builders.factories; print({backend}); "
        f"import recipes.builders.compiler_preload; print({backend})"
    )
    stdout = python_output(code)
    assert stdout.split() == ["False", "True"]


def test_the_trainer_loads_the_compilers_backend_in_a_thread_it_joins():
    """The trainer loads ``torch.compile``'s backend in a thread while its collector's
    construction waits on the workers: importing the loader loads nothing, the thread does,
    and it is not a daemon (a process that ends early waits for its imports to finish)."""
    backend = "'torch._inductor.compile_fx' in sys.modules"
    code = (
        "import sys\n"
        "from recipes.builders.compiler_backend import load_backend_in_thread\n"
        f"print({backend})\n"
        "thread = load_backend_in_thread()\n"
        "print(thread.daemon)\n"
        "thread.join()\n"
        f"print({backend})"
    )
    stdout = python_output(code)
    assert stdout.split() == ["False", "False", "True"]


def test_workers_fork_from_a_server_whose_imports_are_frozen():
    """The recipe's forkserver preload begins by turning the cyclic collector off and ends by
    freezing the heap and turning it on again: a process forked from that server starts with
    the server's imports in the permanent generation (an empty one without the freeze), which
    its full collections skip, and with the collector on."""
    code = (
        "import gc, multiprocessing\n"
        "from recipes.builders.worker_preload import WORKER_PRELOAD\n"
        "multiprocessing.set_forkserver_preload(WORKER_PRELOAD)\n"
        "with multiprocessing.get_context('forkserver').Pool(1) as pool:\n"
        "    frozen, collecting = pool.apply(gc.get_freeze_count), pool.apply(gc.isenabled)\n"
        "    print(WORKER_PRELOAD[0], WORKER_PRELOAD[-1], frozen, collecting, gc.get_freeze_count())"
    )
    stdout = python_output(code)
    first, last, in_worker, collecting, here = stdout.split()
    assert (first, last) == ("recipes.builders.paused_preload", "recipes.builders.frozen_preload")
    assert int(here) == 0  # this process froze nothing: the worker's objects are the server's
    assert int(in_worker) > 100_000  # torch alone is several hundred thousand objects
    assert collecting == "True"


@pytest.mark.parametrize("app", sorted(APPS))
def test_each_app_imports_without_cyclic_collections(app):
    """Run as a script, an app imports torch, TorchRL and the rest with the cyclic collector
    off, then freezes what it imported and turns the collector on: no collection starts
    between torch's import and the freeze (without the pause, hundreds do), and the process
    ends its start-up collecting. ``--version`` (Hydra's parser, which answers it before any
    composition) or ``--help`` (``evaluate.py``'s argparse) stops each app right after its
    imports; Hydra's ``--help`` would compose the help of every group in the ConfigStore."""
    flag = "--help" if app == "evaluate.py" else "--version"
    # each collection between torch's import and the first frozen one counted (no further:
    # gc.get_freeze_count walks the whole frozen generation)
    code = (
        "import gc, runpy, sys\n"
        "before_freeze, frozen = [], []\n"
        "def seen(phase, info):\n"
        "    if phase == 'start' and 'torch' in sys.modules and not frozen:\n"
        "        (frozen if gc.get_freeze_count() else before_freeze).append(1)\n"
        "gc.callbacks.append(seen)\n"
        f"sys.argv = ['recipes/{app}', '{flag}']\n"
        "try:\n"
        f"    runpy.run_path('recipes/{app}', run_name='__main__')\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sum(before_freeze), gc.get_freeze_count(), gc.isenabled())"
    )
    collections_before, frozen, collecting = python_output(code).split()[-3:]
    assert int(collections_before) == 0
    assert int(frozen) > 100_000
    assert collecting == "True"


def test_the_forkserver_preload_imports_where_torch_compile_refuses():
    """A preload that raised would stop the forkserver, and with it every run with workers."""
    code = (
        "import torch\n"
        "def refuse(*args, **kwargs):\n"
        "    raise RuntimeError('Dynamo is not supported on this Python')\n"
        "torch.compile = refuse\n"
        "import recipes.builders.compiler_preload\n"
        "print('imported')"
    )
    stdout = python_output(code)
    assert stdout.strip() == "imported"


def test_the_readme_layout_table_names_each_folder():
    readme = (ROOT / "README.md").read_text()
    for folder in set(ROLES) - {"apps"}:
        assert f"`recipes/{folder}/`" in readme, folder


def test_every_test_named_in_the_composition_map_exists():
    """docs/composing.md names a test for each row: each must be a test function of that file
    (and a parameter id it names must appear there), so the page cannot drift from the suite."""
    page = (ROOT / "docs" / "composing.md").read_text()
    named = re.findall(r"`(tests/test_\w+\.py)::(test_\w+)(?:\[([^\]]+)\])?`", page)
    assert len(named) >= 30
    missing = []
    for path, name, param in named:
        source = (ROOT / path).read_text() if (ROOT / path).exists() else ""
        functions = {
            node.name for node in ast.walk(ast.parse(source)) if isinstance(node, ast.FunctionDef)
        }
        if name not in functions or (param and f'"{param}"' not in source):
            missing.append(f"{path}::{name}" + (f"[{param}]" if param else ""))
    assert missing == []
    readme = (ROOT / "README.md").read_text()
    assert "(docs/composing.md)" in readme
