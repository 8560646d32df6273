"""The tree's two halves: the training app never depends on the analysis tools."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_training_half_imports_nothing_from_the_analysis_half():
    training = sorted(p for p in RECIPES.rglob("*.py") if "analysis" not in p.parts)
    assert {p.name for p in training} >= {"ppo_ue.py", "mappo_ue.py", "evaluate.py"}
    offenders = {
        p.name: sorted(m for m in imported_modules(p) if m.startswith("recipes.analysis"))
        for p in training
    }
    assert {name: mods for name, mods in offenders.items() if mods} == {}


def test_the_analysis_half_holds_the_report_command_and_its_modules():
    analysis = {p.name for p in (RECIPES / "analysis").glob("*.py")}
    assert {"report.py", "stats.py", "study_report.py", "sensitivity_report.py"} <= analysis
    assert not (RECIPES / "report.py").exists()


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
