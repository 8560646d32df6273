"""The tree's two halves: the training app never depends on the analysis tools."""

import ast
from pathlib import Path

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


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
    training = sorted(RECIPES.glob("*.py"))
    assert {p.name for p in training} >= {"ppo_ue.py", "factories.py", "run_io.py"}
    offenders = {
        p.name: sorted(m for m in imported_modules(p) if m.startswith("recipes.analysis"))
        for p in training
    }
    assert {name: mods for name, mods in offenders.items() if mods} == {}


def test_the_analysis_half_holds_the_report_command_and_its_modules():
    analysis = {p.name for p in (RECIPES / "analysis").glob("*.py")}
    assert {"report.py", "stats.py", "study_report.py", "sensitivity_report.py"} <= analysis
    assert not (RECIPES / "report.py").exists()
