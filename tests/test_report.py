"""The sweep report on synthetic runs with known answers."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from recipes.analysis import stats

ROOT = Path(__file__).resolve().parents[1]

TRUE_TEST = {0.8: 1000.0, 0.9: 1600.0, 0.96: 2000.0, 0.98: 1800.0, 0.99: 1000.0, 1.0: 500.0}
TOTAL, BATCH = 20_480, 2048


def write_run(root: Path, u: float, seed: int, rng, *, iterations=10, failed=False):
    run = root / f"u{u}_seed{seed}"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(
        f"seed: {seed}\nue:\n  uncertainty: {u}\ncollector:\n  total_frames: {TOTAL}\n"
    )
    frames = BATCH * np.arange(1, iterations + 1)
    train = TRUE_TEST[u] * frames / TOTAL + rng.normal(0, 10, iterations)
    pu = np.clip(u + rng.normal(0, 0.005, iterations), 0, 1)
    pu[:2] = 1.0  # tau = 0 on the first two batches, as in real runs
    pd.DataFrame(
        {
            "iteration": np.arange(1, iterations + 1),
            "frames": frames,
            "train_return": train,
            "posterior_uncertainty": pu,
            "wall_time": frames / 100.0,
        }  # fmt: skip
    ).to_csv(run / "metrics.csv", index=False)
    if seed == 0:  # started on one commit, resumed on another
        pd.DataFrame({"started": ["t0", "t1"], "frames": [0, BATCH], "commit": ["abc1234", "def5678"],
                      "head": ["abc1234", "fff0000"], "cpu": ["CPU A", "CPU A"]}
                     ).to_csv(run / "provenance.csv", index=False)  # fmt: skip
    elif seed == 1:  # a provenance.csv of the older format: the checkout's commit, no head
        pd.DataFrame({"started": ["t0"], "frames": [0], "commit": ["0ld0000+dirty"]}
                     ).to_csv(run / "provenance.csv", index=False)  # fmt: skip
    if iterations * BATCH >= TOTAL:
        test = TRUE_TEST[u] + rng.normal(0, 40)
        pd.DataFrame(
            {"frames": [TOTAL, TOTAL], "test_return_mean": [test, test / 2],
             "test_return_std": [1.0, 1.0], "test_episodes": [100, 100], "horizon": [2048, 1000]}
        ).to_csv(run / "test.csv", index=False)  # fmt: skip
    if failed:
        (run / "FAILED").write_text("error: iteration 3: rewards holds 2 non-finite value(s)\n")
    return run


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    rng = np.random.default_rng(7)
    for u in TRUE_TEST:
        for seed in range(8):
            if (u, seed) == (1.0, 7):
                continue  # missing
            write_run(root, u, seed, rng, iterations=5 if (u, seed) == (0.9, 7) else 10,
                      failed=(u, seed) == (0.96, 7))  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "recipes/analysis/report.py", str(root), "--seeds", "8", "--level", "400"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root, proc


def test_iqm_and_ci_statistics():
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)
    # sorted: -100 0 | 0 1 1 1 | 1 100 -> mean of the middle four
    assert stats.iqm([0, 0, 1, 1, 1, 1, 100, -100]) == pytest.approx(0.75)
    x = np.random.default_rng(0).normal(10.0, 1.0, 200)
    low, high = stats.bootstrap_ci(x)
    assert low < 10.0 < high and high - low < 0.6
    assert stats.probability_of_improvement([2, 3], [1, 3]) == pytest.approx(0.625)
    est, low, high = stats.difference_ci(x + 5, x)
    assert est == pytest.approx(5.0) and low > 4 and high < 6


def test_bootstrap_ci_covers_the_true_iqm():
    # 10 runs from N(100, 10): the population IQM is 100; a 95 % percentile interval
    # (which under-covers a little for small samples) should contain it ~90 % of the time
    rng = np.random.default_rng(0)
    hits = 0
    for trial in range(400):
        low, high = stats.bootstrap_ci(rng.normal(100, 10, 10), resamples=2000, seed=trial)
        hits += low < 100 < high
    assert 0.86 <= hits / 400 <= 0.98


def test_vectorised_statistics_match_the_plain_ones():
    x = np.random.default_rng(1).normal(size=(50, 9))
    np.testing.assert_allclose(stats.iqm(x, axis=1), [sps.trim_mean(row, 0.25) for row in x])
    y = np.random.default_rng(2).normal(size=7)
    est, low, high = stats.probability_of_improvement_ci(y + 3, y)
    assert est == pytest.approx(stats.probability_of_improvement(y + 3, y))
    assert 0.5 < low <= est <= high <= 1.0


def test_flags_missing_unfinished_and_failed(sweep):
    root, proc = sweep
    report = (root / "REPORT.md").read_text()
    assert "Runs: 45 complete, 1 unfinished, 1 failed, 1 missing from the grid" in report
    assert "| `u0.9_seed7` | unfinished | 10240 of 20480 frames |" in report
    assert "| `u0.96_seed7` | failed | error: iteration 3: rewards" in report
    assert "| U=1 seed=7 | missing |" in report
    assert "flagged: u0.9_seed7: unfinished" in proc.stderr


def test_reported_iqm_and_ci_match_an_independent_computation(sweep):
    root, _ = sweep
    per_run = pd.read_csv(root / "per_run.csv")
    assert len(per_run) == 45  # the complete runs only
    report = (root / "REPORT.md").read_text()
    for u, true in TRUE_TEST.items():
        x = per_run[per_run.U == u].test.to_numpy()
        assert abs(np.median(x) - true) < 60  # the per-run table holds the drawn values
        expected = sps.trim_mean(x, 0.25)
        low, high = stats.bootstrap_ci(x)
        label = "PPO (U=1)" if u == 1.0 else f"U={u:g}"
        assert f"| {label} | {len(x)} | {expected:,.0f} [{low:,.0f}, {high:,.0f}] |" in report


def test_per_run_table_has_wall_time_and_commits(sweep):
    root, _ = sweep
    per_run = pd.read_csv(root / "per_run.csv", keep_default_na=False)
    assert np.allclose(per_run.wall_min.astype(float), 10 * BATCH / 100.0 / 60)
    assert set(per_run[per_run.seed == 0].commits) == {"abc1234 def5678"}
    assert set(per_run[per_run.seed == 1].commits) == {"head:0ld0000+dirty"}
    assert set(per_run[per_run.seed > 1].commits) == {""}
    report = (root / "REPORT.md").read_text()
    section = report.split("## Per run")[1]
    rows = [line for line in section.splitlines() if line.startswith("| U=")]
    assert len(rows) == 45  # every complete run, none of the flagged ones
    u08 = per_run[(per_run.U == 0.8) & (per_run.seed == 0)].iloc[0]
    assert rows[0] == (
        f"| U=0.8 seed=0 | {u08.test:,.1f} | {u08.test_extra:,.1f} | {u08.train_final:,.1f} | "
        f"{u08.pu:.3f} | 3.4 | `abc1234` `def5678` | CPU A |"
    )
    assert rows[1].endswith("| 3.4 | head `0ld0000+dirty` | — |")
    assert rows[2].endswith("| 3.4 | — | — |")
    assert "`head X`: a provenance.csv from before" in section


def test_missing_runs_grouped_by_consecutive_seeds():
    from recipes.analysis import sweep_runs

    missing = [(0.8, 3), (0.8, 4), (0.8, 5), (0.8, 9), (1.0, 0), (0.8, 7)]
    assert sweep_runs.missing_rows(missing) == [
        (0.8, "seeds=3–5", " (3 runs)"),
        (0.8, "seed=7", ""),
        (0.8, "seed=9", ""),
        (1.0, "seed=0", ""),
    ]


def test_claims_checked_with_verdicts(sweep):
    root, _ = sweep
    report = (root / "REPORT.md").read_text()
    # the synthetic data were drawn to satisfy the paper's test-return chain
    assert "| U=0.96 ≥ U=0.98 |" in report and "| U=0.99 ≥ PPO (U=1) |" in report
    test_section = report.split("Test return (final, IQM)")[1].split("Training return (final")[0]
    assert test_section.count("| holds") == 5
    # and its training returns follow the test means, so 0.98 >= 0.96 does not hold
    train_section = report.split("Training return (final, IQM)")[1]
    assert "| U=0.98 ≥ U=0.96 |" in train_section
    assert "does not hold" in train_section.split("\n\n")[1].splitlines()[2]
    assert "PU linear in U" in report and "**holds**" in report
    assert "standard 1000-step horizon" in report


def test_figures_written_as_png_and_pdf(sweep):
    root, _ = sweep
    for name in ("training_return", "test_return", "posterior_uncertainty"):
        for ext in ("png", "pdf"):
            assert (root / f"{name}.{ext}").stat().st_size > 1000


def test_reference_section_compares_each_iqm_with_the_other_sets_interval():
    from recipes.analysis.sensitivity_report import reference_section

    def table(ppo, ue):
        rows = [{"U": 1.0, "test": v, "test_extra": v, "train_final": v} for v in ppo]
        rows += [{"U": 0.99, "test": v, "test_extra": v, "train_final": v} for v in ue]
        return pd.DataFrame(rows)

    here = table([100, 110, 120, 130, 140], [300, 310, 320, 330, 340])
    same = table([101, 111, 121, 131, 141], [301, 311, 321, 331, 341])
    lines = reference_section(here, same, Path("ref"), 2048, 1000)
    rows = [
        line for line in lines if line.startswith("| U=0.99 | test return, horizon 2048 | 5 / 5")
    ]
    assert rows and rows[0].endswith("| yes | yes |")
    # U = 0.99 beats every PPO run in both sets: probability of improvement 1.00 in both
    poi = [line for line in lines if line.startswith("| U=0.99 | test return, horizon 2048 | 1.00")]
    assert poi and "| 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | 200 [" in poi[0]
    far = table([100, 110, 120, 130, 140], [900, 910, 920, 930, 940])
    lines = reference_section(here, far, Path("ref"), 2048, 1000)
    rows = [line for line in lines if line.startswith("| U=0.99 | training return | 5 / 5")]
    assert rows and rows[0].endswith("| no | no |")
    ppo = [line for line in lines if line.startswith("| PPO (U=1) | test return, horizon 1000")]
    assert ppo and ppo[0].endswith("| yes | yes |")
