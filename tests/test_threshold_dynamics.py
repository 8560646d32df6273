"""recipes/analysis/threshold_dynamics.py: PU's batch-to-batch dynamics from a sweep's CSVs."""

from __future__ import annotations

import pytest

from recipes.analysis import threshold_dynamics as dynamics


def write_run(
    run_dir,
    u: float,
    seed: int,
    pu: list[float],
    final: float = 1.0,
    window: int | None = None,
    env: str = "Hopper-v5",
) -> None:
    """A complete run's files as the recipe writes them: ``pu`` per iteration, one final test
    returning ``final`` (``window``: the run's ``ue.window``, absent when None)."""
    run_dir.mkdir(parents=True)
    frames = [256 * (i + 1) for i in range(len(pu))]
    ue = f"{{uncertainty: {u}" + (f", window: {window}}}" if window else "}")
    (run_dir / "config.yaml").write_text(
        f"seed: {seed}\nue: {ue}\nenv: {{name: {env}}}\n"
        f"collector: {{total_frames: {frames[-1]}}}\neval: {{max_steps: 64}}\n"
    )
    rows = ["iteration,frames,posterior_uncertainty"]
    rows += [f"{i + 1},{f},{p}" for i, (f, p) in enumerate(zip(frames, pu))]
    (run_dir / "metrics.csv").write_text("\n".join(rows) + "\n")
    (run_dir / "test.csv").write_text(
        "frames,test_return_mean,test_return_std,test_episodes,horizon\n"
        f"{frames[-1]},{final},0,2,64\n"
    )


def test_an_alternating_pu_has_autocorrelation_minus_one_and_a_steady_one_is_on_target(tmp_path):
    first = [1.0, 1.0]  # iterations 1 and 2 run at tau = 0 (left out)
    write_run(tmp_path / "u0.9_seed0", 0.9, 0, first + [0.8, 1.0] * 10)
    write_run(tmp_path / "u0.9_seed1", 0.9, 1, first + [0.9, 0.91, 0.89, 0.9] * 5)
    write_run(tmp_path / "u1.0_seed0", 1.0, 0, [1.0] * 22)  # PPO: left out
    path = dynamics.write_dynamics(tmp_path, tmp_path / "out")
    table = dynamics.dynamics_table(dynamics.discover(tmp_path))
    assert list(table.seed) == [0, 1] and set(table.U) == {0.9}
    alternating, steady = table.iloc[0], table.iloc[1]
    assert alternating.batches == 10 and alternating.lag1_autocorrelation == pytest.approx(-1.0)
    assert alternating.mean_abs_change == pytest.approx(0.2)
    assert alternating.within_band == 0.0 and steady.within_band == 1.0
    assert steady.pu_std < 0.01
    text = path.read_text()
    assert "| Hopper-v5 | 0.9 | 2 |" in text
    assert (tmp_path / "out" / "threshold_dynamics.png").stat().st_size > 0


def test_a_directory_without_runs_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        dynamics.main([str(tmp_path)])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip() == f"error: no complete run with U < 1 under {tmp_path}"
