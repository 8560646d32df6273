"""recipes/analysis/window_study.py: the window study's verdicts from runs' CSVs."""

from __future__ import annotations

import numpy as np
import pytest

from recipes.analysis import window_study
from tests.test_threshold_dynamics import write_run as threshold_dynamics_run


def write_run(run_dir, u: float, seed: int, pu: list[float], final: float, window=None) -> None:
    threshold_dynamics_run(run_dir, u, seed, pu, final, window, env="Walker2d-v5")


def test_a_window_that_steadies_pu_is_found_to_remove_the_alternation(tmp_path):
    rng = np.random.default_rng(0)
    base, runs = tmp_path / "base", tmp_path / "runs"
    for seed in range(5):
        # window 1: PU alternates around U; window 4: PU near U with independent noise
        alternating = [1.0, 1.0] + [0.9 + (0.05 if i % 2 else -0.05) for i in range(60)]
        steady = [1.0, 1.0] + list(0.96 + 0.005 * rng.standard_normal(60))
        write_run(base / f"u0.96_seed{seed}", 0.96, seed, alternating, 1000 + seed)
        write_run(base / f"u1.0_seed{seed}", 1.0, seed, [1.0] * 62, 5000 + seed)
        write_run(runs / f"u0.96_w4_seed{seed}", 0.96, seed, steady, 3000 + seed, window=4)
    write_run(runs / "u0.96_w4_seed9", 0.96, 9, [1.0] * 3, 1)  # unfinished: not counted
    (runs / "u0.96_w4_seed9" / "config.yaml").write_text(
        (runs / "u0.96_w4_seed9" / "config.yaml")
        .read_text()
        .replace("total_frames: 768", "total_frames: 99999")
    )
    path = window_study.write_study(runs, base, tmp_path / "out", seeds=5)
    text = path.read_text()
    table = window_study.per_run(
        window_study.discover(runs) + window_study.discover(base), window_study.BAND
    )
    assert sorted(table.group.unique()) == [
        "PPO (U = 1)",
        "U = 0.96, window 1",
        "U = 0.96, window 4",
    ]
    assert len(table) == 15  # the unfinished run left out
    paper = table[table.group == "U = 0.96, window 1"]
    assert paper.lag1_autocorrelation.to_numpy() == pytest.approx(-1.0)
    assert "| U = 0.96, window 1 | 5 | -1.00 [-1.00, -1.00] |" in text
    assert "| alternating |" in text
    row = next(line for line in text.splitlines() if line.startswith("| U = 0.96, window 4 | 5 |"))
    assert row.endswith("| removed |") or "undecided" in row  # independent noise: near 0
    assert "the alternation is **reduced**" in text
    # every window-4 run above every window-1 run and below every PPO run, 5 against 5
    assert (
        "| U = 0.96, window 4 over U = 0.96, window 1 | 1.00 [1.00, 1.00] | 0.008 | **helps** |"
        in text
    )
    assert "| U = 0.96, window 4 over PPO (U = 1) | 0.00 [0.00, 0.00] | 0.008 | **hurts** |" in text
    assert "Not complete (not counted): 1: u0.96_w4_seed9 (unfinished)." in text
    assert (tmp_path / "out" / "window_study.png").stat().st_size > 0
    assert (tmp_path / "out" / "per_run.csv").read_text().startswith("group,U,window,seed,")


def test_a_missing_directory_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        window_study.main([str(tmp_path / "nope")])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'nope'} is not a directory"
