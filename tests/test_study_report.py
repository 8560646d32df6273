"""The several-task study report on synthetic runs with known answers."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from recipes.analysis import stats

ROOT = Path(__file__).resolve().parents[1]
TOTAL, BATCH = 20_480, 2048
RANDOM = {"Alpha-v5": 0.0, "Beta-v5": 100.0}
# final test returns by (task, U), seeds 0-4: on alpha U = 0.99 beats every PPO run, on beta it
# draws from the same values as PPO
FINAL = {
    ("alpha", 1.0): [100.0, 200.0, 300.0, 400.0, 500.0],
    ("alpha", 0.99): [1100.0, 1200.0, 1300.0, 1400.0, 1500.0],
    ("beta", 1.0): [200.0, 300.0, 400.0, 500.0, 600.0],
    ("beta", 0.99): [600.0, 500.0, 400.0, 300.0, 200.0],
}
MISSING = ("beta", 0.99, 4)
UNFINISHED = ("alpha", 0.99, 5)


def write_run(root: Path, task: str, u: float, seed: int, final: float, iterations: int = 10):
    run = root / task / f"u{u}_seed{seed}"
    run.mkdir(parents=True)
    env = f"{task.capitalize()}-v5"
    (run / "config.yaml").write_text(
        f"seed: {seed}\nue:\n  uncertainty: {u}\ncollector:\n  total_frames: {TOTAL}\n"
        f"env:\n  name: {env}\neval:\n  max_steps: 1000\n"
    )
    frames = BATCH * np.arange(1, iterations + 1)
    pd.DataFrame(
        {"iteration": np.arange(1, iterations + 1), "frames": frames,
         "train_return": final * frames / TOTAL, "posterior_uncertainty": np.full(iterations, u),
         "wall_time": frames / 100.0}
    ).to_csv(run / "metrics.csv", index=False)  # fmt: skip
    evals = [f for f in (TOTAL // 2, TOTAL) if f <= frames[-1]]
    pd.DataFrame(
        {"frames": evals, "test_return_mean": [final * f / TOTAL for f in evals],
         "test_return_std": 1.0, "test_episodes": 20, "horizon": 1000}
    ).to_csv(run / "test.csv", index=False)  # fmt: skip


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    runs = root / "runs"
    for (task, u), finals in FINAL.items():
        for seed, final in enumerate(finals):
            if (task, u, seed) != MISSING:
                write_run(runs, task, u, seed, final)
    write_run(runs, *UNFINISHED, 9999.0, iterations=4)
    pd.DataFrame(
        {"env": list(RANDOM), "episodes": 100, "horizon": 1000, "return_mean": list(RANDOM.values())}
    ).to_csv(root / "random.csv", index=False)  # fmt: skip
    outs = []
    for name in ("out", "again"):
        out = root / name
        cmd = [sys.executable, "recipes/analysis/report.py", str(runs), "--out", str(out), "--random",
               str(root / "random.csv"), "--seeds", "6"]  # fmt: skip
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        outs.append(out)
    return root, outs, proc


def expected_scores():
    finals = {k: [v for s, v in enumerate(x) if (*k, s) != MISSING] for k, x in FINAL.items()}
    norm = {}
    for (task, u), x in finals.items():
        rand = RANDOM[f"{task.capitalize()}-v5"]
        top = sps.trim_mean(FINAL[(task, 1.0)], 0.25)
        norm[(task, u)] = (np.asarray(x) - rand) / (top - rand)
    return finals, norm


def test_missing_and_unfinished_cells_are_flagged(study):
    _, (out, _), proc = study
    report = (out / "REPORT.md").read_text()
    assert "| beta | U=0.99 | 4–5 | missing | no run directory (2 runs) |" in report
    assert "| alpha | U=0.99 | 5 | unfinished | 8192 of 20480 frames |" in report
    assert "Runs: 19 complete of 24 expected, 1 unfinished, 0 failed, 4 missing." in report
    assert "| beta | PPO (U=1) | 5 | missing | no run directory |" in report
    assert "| beta | 5/6 | 4/6 |" in report and "| alpha | 5/6 | 5/6 |" in report
    assert "flagged: alpha/u0.99_seed5: unfinished" in proc.stderr


def test_aggregate_iqm_and_mean_of_normalised_scores(study):
    _, (out, _), _ = study
    report = (out / "REPORT.md").read_text()
    _, norm = expected_scores()
    for u, name in ((1.0, "PPO (U=1)"), (0.99, "U=0.99")):
        pooled = np.concatenate([norm[("alpha", u)], norm[("beta", u)]])
        iqm_ci = stats.aggregate_ci([norm[("alpha", u)], norm[("beta", u)]], stats.iqm)
        assert iqm_ci[0] == pytest.approx(sps.trim_mean(pooled, 0.25))
        mean_ci = stats.aggregate_ci([norm[("alpha", u)], norm[("beta", u)]], np.mean)
        row = (
            f"| {name} | {len(pooled)} | {iqm_ci[0]:.2f} [{iqm_ci[1]:.2f}, {iqm_ci[2]:.2f}] | "
            f"{pooled.mean():.2f} [{mean_ci[1]:.2f}, {mean_ci[2]:.2f}] |"
        )
        assert row in report, row
    per_run = pd.read_csv(out / "per_run.csv")
    ppo_alpha = per_run[(per_run.task == "alpha") & (per_run.U == 1.0)].normalised
    np.testing.assert_allclose(sorted(ppo_alpha), np.array([100, 200, 300, 400, 500]) / 300)


def test_probability_of_improvement_per_task_and_averaged(study):
    _, (out, _), _ = study
    report = (out / "REPORT.md").read_text()
    finals, _ = expected_scores()
    # alpha: every U = 0.99 run beats every PPO run
    low, high = stats.bootstrap_ci(finals[("alpha", 0.99)])
    assert (
        f"| alpha | U=0.99 | 5 | 1,300 [{low:,.0f}, {high:,.0f}] | 1,300 ± 158 | 4.33 |" in report
    )
    alpha_row = next(
        line for line in report.splitlines() if line.startswith("| alpha | U=0.99 | 5 | 1,")
    )
    # 5 runs against 5 with no overlap: the rank test's p is 2 / C(10, 5)
    assert "| 1.00 [1.00, 1.00] | 0.008 |" in alpha_row and alpha_row.endswith("| helps |")
    # beta: [600 .. 300] against [200 .. 600], counted by hand: 10 wins and 4 ties of 20 pairs
    beta = stats.probability_of_improvement(finals[("beta", 0.99)], finals[("beta", 1.0)])
    assert beta == pytest.approx((10 + 0.5 * 4) / 20)
    beta_row = next(
        line for line in report.splitlines() if line.startswith("| beta | U=0.99 | 4 | 450 [")
    )
    assert f"| {beta:.2f} [" in beta_row and beta_row.endswith("| undecided at 95 % |")
    average = stats.average_probability_of_improvement_ci(
        [finals[("alpha", 0.99)], finals[("beta", 0.99)]],
        [finals[("alpha", 1.0)], finals[("beta", 1.0)]],
    )
    assert average[0] == pytest.approx((1.0 + beta) / 2)
    agg_row = next(line for line in report.splitlines() if line.startswith("| U=0.99 | 9 |"))
    agg_p = stats.stratified_rank_test(
        [finals[("alpha", 0.99)], finals[("beta", 0.99)]],
        [finals[("alpha", 1.0)], finals[("beta", 1.0)]],
    )
    assert agg_p < 0.05
    assert (
        f"| {average[0]:.2f} [{average[1]:.2f}, {average[2]:.2f}] | {agg_p:.3f} | helps |"
        in agg_row
    )
    assert (
        "- U=0.99 against PPO: overall **helps**; alpha: helps; beta: undecided at 95 %." in report
    )


def test_figures_and_tables_regenerate_byte_for_byte(study):
    _, (out, again), _ = study
    names = sorted(p.name for p in out.iterdir())
    for figure in ("learning_curves", "final_test_return", "aggregate", "performance_profile",
                   "probability_of_improvement"):  # fmt: skip
        assert f"{figure}.png" in names and f"{figure}.pdf" in names
    assert names == sorted(p.name for p in again.iterdir())
    for name in names:
        assert (out / name).read_bytes() == (again / name).read_bytes(), name


def test_stratified_bootstrap_resamples_within_each_task():
    # two tasks far apart: a pooled (unstratified) resample would mix them and could draw all
    # runs from one task; stratified, every resample keeps 5 runs of each, so the mean is fixed
    tasks = [np.zeros(5), np.full(5, 10.0)]
    est, low, high = stats.aggregate_ci(tasks, np.mean)
    assert est == low == high == 5.0
    fraction, low, high = stats.performance_profile(tasks, [-1.0, 5.0, 20.0])
    np.testing.assert_allclose(fraction, [1.0, 0.5, 0.0])
    np.testing.assert_allclose(low, fraction) and np.testing.assert_allclose(high, fraction)
    # a task with fewer than MIN_RUNS runs gets no interval
    assert np.isnan(stats.aggregate_ci([np.zeros(2), np.ones(5)])[1])


def test_rank_test_keeps_a_point_interval_from_three_runs_undecided():
    # 3 runs against 3 with no overlap: the bootstrap interval of P(improvement) is the point 0,
    # but 2 of the C(6, 3) = 20 splits of the pooled runs are as extreme (p = 0.1)
    gated, ppo = [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]
    est, low, high = stats.probability_of_improvement_ci(gated, ppo)
    assert est == low == high == 0.0
    p = stats.rank_test(gated, ppo)
    assert p == pytest.approx(2 / 20)
    assert stats.verdict_improvement(low, high) == "hurts"
    assert stats.verdict_improvement(low, high, p) == "undecided at 95 % (rank test p = 0.10)"
    # the same separation with 5 runs each is decided: p = 2 / C(10, 5)
    p5 = stats.rank_test([1, 2, 3, 4, 5], [6, 7, 8, 9, 10])
    assert p5 == pytest.approx(2 / 252)
    assert stats.verdict_improvement(0.0, 0.0, p5) == "hurts"
    assert stats.verdict_improvement(0.9, 1.0, p5) == "helps"
    # ties count half, and the same runs on both sides are no evidence at all
    assert stats.rank_test([1, 1, 2], [1, 1, 2]) == pytest.approx(1.0)
    assert stats.verdict_improvement(0.3, 0.7, 0.5) == "undecided at 95 %"


def test_stratified_rank_test_matches_the_exact_count_of_within_task_splits():
    # two tasks, 3 runs against 3 each: list all 20 x 20 splits that keep runs in their task
    xs, ys = [[1.0, 2.0, 4.0], [10.0, 11.0, 12.0]], [[3.0, 5.0, 6.0], [13.0, 14.0, 9.0]]
    observed = np.mean([stats.probability_of_improvement(x, y) for x, y in zip(xs, ys)])
    splits = []
    for x, y in zip(xs, ys):
        pooled = np.array(x + y)
        splits.append([
            stats.probability_of_improvement(pooled[list(s)], np.delete(pooled, list(s)))
            for s in itertools.combinations(range(6), 3)
        ])  # fmt: skip
    null = np.add.outer(splits[0], splits[1]).ravel() / 2
    exact = np.mean(np.abs(null - 0.5) >= abs(observed - 0.5) - 1e-12)
    assert 0.05 < exact < 0.5  # a case where the count matters, not a corner
    p = stats.stratified_rank_test(xs, ys)
    assert p == pytest.approx(exact, abs=0.01)
    # pooling the tasks before splitting would compare runs across tasks: a different p
    pooled_p = stats.rank_test(sum(xs, []), sum(ys, []))
    assert abs(pooled_p - exact) > 0.05
    # no effect at all: every split is as extreme as the observed one
    assert stats.stratified_rank_test([[1, 2, 3]] * 2, [[1, 2, 3]] * 2) == 1.0
    assert np.isnan(stats.stratified_rank_test([[1, 2]], []))


def test_the_committed_vmas_report_regenerates_byte_for_byte(tmp_path, monkeypatch):
    """results/vmas/REPORT.md and per_run.csv are the report command's output on the committed
    runs, as results/vmas/RESULTS.md says."""
    from recipes.analysis.report import main

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # the report names the sweep as given on the command line
    main(["results/vmas/runs", "--out", str(tmp_path), "--tasks", "navigation", "--seeds", "10"])
    for name in ("REPORT.md", "per_run.csv"):
        assert (tmp_path / name).read_bytes() == (root / "results" / "vmas" / name).read_bytes()
