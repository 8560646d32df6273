"""Report of a U x seeds sweep: the paper's three figures with confidence intervals, and REPORT.md.

    python recipes/report.py results/walker2d-paper/runs --out results/walker2d-paper

Reads every run directory under SWEEP_DIR (``config.yaml``, ``metrics.csv``, ``test.csv``),
flags missing, unfinished and failed runs (never silently dropping them) and writes, as PNG
and PDF: ``training_return`` (mean over seeds, 95 % bootstrap band), ``test_return`` (IQM
with 95 % bootstrap CI per U, seeds as points) and ``posterior_uncertainty`` (PU vs U with
y = x); and ``REPORT.md`` with a table per U and a check of each of the paper's claims.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from scipy import stats as sps  # noqa: E402

from recipes import stats  # noqa: E402

# The paper's orderings (Sec. 5): chains of (U, relation, U); 1.0 is PPO.
TEST_CLAIM = [
    (0.96, ">=", 0.98),
    (0.98, ">=", 0.9),
    (0.9, ">=", 0.8),
    (0.8, "~", 0.99),
    (0.99, ">=", 1.0),
]
TRAIN_CLAIM = [
    (0.98, ">=", 0.96),
    (0.96, ">=", 0.9),
    (0.9, "~", 1.0),
    (1.0, ">=", 0.99),
    (0.99, ">=", 0.8),
]
SMOOTH = 10  # iterations in the rolling mean of training curves
SKIP_PU = 2  # iterations 0 and 1 run at tau = 0 by construction (docs/algorithm.md, rule 6)


@dataclass
class Run:
    path: Path
    uncertainty: float
    seed: int
    status: str  # complete | unfinished | failed
    total_frames: int
    frames: int = 0
    metrics: pd.DataFrame | None = None
    tests: pd.DataFrame | None = None
    notes: list[str] = field(default_factory=list)


def label(u: float) -> str:
    return "PPO (U=1)" if u == 1.0 else f"U={u:g}"


def discover(sweep_dir: Path, horizon: int) -> list[Run]:
    runs = []
    for config_path in sorted(sweep_dir.glob("*/config.yaml")):
        path = config_path.parent
        cfg = OmegaConf.load(config_path)
        run = Run(
            path=path,
            uncertainty=float(cfg.ue.uncertainty),
            seed=int(cfg.seed),
            status="unfinished",
            total_frames=int(cfg.collector.total_frames),
        )
        if (path / "metrics.csv").exists() and (path / "metrics.csv").stat().st_size:
            run.metrics = pd.read_csv(path / "metrics.csv")
            run.frames = int(run.metrics.frames.max()) if len(run.metrics) else 0
        if (path / "test.csv").exists() and (path / "test.csv").stat().st_size:
            run.tests = pd.read_csv(path / "test.csv")
        if (path / "FAILED").exists():
            run.status = "failed"
            run.notes.append((path / "FAILED").read_text().strip().splitlines()[0][:200])
        elif run.frames >= run.total_frames and _final_test(run, horizon) is not None:
            run.status = "complete"
        else:
            run.notes.append(f"{run.frames} of {run.total_frames} frames")
        runs.append(run)
    return runs


def _final_test(run: Run, horizon: int) -> float | None:
    if run.tests is None:
        return None
    rows = run.tests[(run.tests.horizon == horizon) & (run.tests.frames >= run.total_frames)]
    return None if rows.empty else float(rows.test_return_mean.iloc[-1])


def missing_runs(runs: list[Run], uncertainties, seeds) -> list[tuple[float, int]]:
    present = {(r.uncertainty, r.seed) for r in runs}
    return [(u, s) for u, s in itertools.product(uncertainties, seeds) if (u, s) not in present]


def _missing_rows(missing: list[tuple[float, int]]) -> list[tuple[float, str, str]]:
    """Missing runs as (U, seed label, note) rows, consecutive seeds of one U in one row."""
    rows = []
    for u, group in itertools.groupby(sorted(missing), key=lambda m: m[0]):
        seeds = [s for _, s in group]
        # a run of consecutive seeds keeps seed - position constant
        for _, stretch in itertools.groupby(enumerate(seeds), key=lambda t: t[1] - t[0]):
            stretch = [s for _, s in stretch]
            first, last = stretch[0], stretch[-1]
            if first == last:
                rows.append((u, f"seed={first}", ""))
            else:
                rows.append((u, f"seeds={first}–{last}", f" ({last - first + 1} runs)"))
    return rows


def smoothed_train(run: Run) -> pd.Series:
    return run.metrics.train_return.rolling(SMOOTH, min_periods=1).mean()


def frames_to_level(run: Run, level: float) -> float:
    reached = run.metrics.frames[smoothed_train(run) >= level]
    return float(reached.iloc[0]) if len(reached) else math.inf


def per_run_table(
    runs: list[Run], horizon: int, extra_horizon: int | None, level: float
) -> pd.DataFrame:
    rows = []
    for r in runs:
        m = r.metrics
        starts = _provenance(r.path)
        rows.append(
            {
                "U": r.uncertainty,
                "seed": r.seed,
                "test": _final_test(r, horizon),
                "test_extra": _final_test(r, extra_horizon) if extra_horizon else None,
                "train_final": float(m.train_return.tail(SMOOTH).mean()),
                "frames_to_level": frames_to_level(r, level),
                "pu": float(m.posterior_uncertainty.iloc[SKIP_PU:].mean()),
                "wall_min": float(m.wall_time.iloc[-1]) / 60 if "wall_time" in m else math.nan,
                "commits": _commits(starts),
                "cpus": _distinct(starts, "cpu", "; "),
            }
        )
    return pd.DataFrame(rows)


def _provenance(path: Path) -> pd.DataFrame:
    """The recipe's provenance.csv, one row per start of the run (empty without one)."""
    try:
        return pd.read_csv(path / "provenance.csv", dtype=str)
    except (OSError, pd.errors.EmptyDataError):
        return pd.DataFrame()


def _distinct(starts: pd.DataFrame, column: str, sep: str) -> str:
    """The distinct values of a provenance column, in order of the run's starts ('' without
    the column)."""
    return sep.join(dict.fromkeys(starts.get(column, pd.Series(dtype=str)).dropna()))


def _commits(starts: pd.DataFrame) -> str:
    """The code a run ran on: ``commit`` of its provenance.csv. Files written before the
    recipe recorded the loaded code (they have no ``head`` column) held the checkout's commit
    at each start instead: those come back as ``head:<commit>``."""
    commits = _distinct(starts, "commit", " ")
    if not commits or "head" in starts:
        return commits
    return " ".join(f"head:{c}" for c in commits.split())


def fmt(x: float, digits: int = 0) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:,.{digits}f}"


def check_chain(table: pd.DataFrame, column: str, claim, margin_frac: float = 0.1) -> list[str]:
    lines = ["| claim | IQM difference [95 % CI] | verdict |", "|---|---:|---|"]
    for a, rel, b in claim:
        xa = table[table.U == a][column].dropna().to_numpy()
        xb = table[table.U == b][column].dropna().to_numpy()
        if len(xa) == 0 or len(xb) == 0:
            lines.append(f"| {label(a)} {rel} {label(b)} | — | undecided (no runs) |")
            continue
        est, low, high = stats.difference_ci(xa, xb)
        if rel == ">=":
            verdict, sign = stats.verdict_at_least(low, high), "≥"
        else:
            margin = margin_frac * abs(stats.iqm(np.concatenate([xa, xb])))
            verdict, sign = stats.verdict_about_equal(low, high, margin), "≈"
            verdict += f" (margin ±{margin:,.0f})"
        lines.append(
            f"| {label(a)} {sign} {label(b)} | {fmt(est)} [{fmt(low)}, {fmt(high)}] | {verdict} |"
        )
    return lines


def spearman_ci(x: np.ndarray, y: np.ndarray, resamples: int = 5000, seed: int = 0):
    rho = float(sps.spearmanr(x, y).statistic)
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(resamples):
        i = rng.integers(0, len(x), len(x))
        if len(set(x[i])) > 1:
            values.append(sps.spearmanr(x[i], y[i]).statistic)
    return rho, float(np.nanquantile(values, 0.025)), float(np.nanquantile(values, 0.975))


# --------------------------------------------------------------------------- figures
def save(fig, out: Path, name: str) -> None:
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(out / f"{name}.{ext}", dpi=130)
    plt.close(fig)


def plot_training(runs: list[Run], us: list[float], out: Path) -> None:
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for i, u in enumerate(us):
        group = [r for r in runs if r.uncertainty == u]
        n = min(len(r.metrics) for r in group)
        curves = np.stack([smoothed_train(r).to_numpy()[:n] for r in group])
        frames = group[0].metrics.frames.to_numpy()[:n]
        mean, low, high = stats.mean_band(curves)
        ax.plot(
            frames,
            mean,
            color=f"C{i}",
            label=f"{label(u)} ({len(group)} seed{'s' if len(group) != 1 else ''})",
        )
        ax.fill_between(frames, low, high, color=f"C{i}", alpha=0.2, lw=0)
    ax.set_xlabel("frames")
    ax.set_ylabel(f"training return ({SMOOTH}-iteration mean)")
    ax.set_title("Training return: mean over seeds, 95 % bootstrap band")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, out, "training_return")


def plot_test(table: pd.DataFrame, us: list[float], horizon: int, out: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, u in enumerate(us):
        x = table[table.U == u].test.dropna().to_numpy()
        low, high = stats.bootstrap_ci(x)
        center = stats.iqm(x)
        ax.errorbar(
            [i],
            [center],
            yerr=[[center - low], [high - center]] if not math.isnan(low) else None,
            fmt="s",
            color="k",
            capsize=5,
            ms=7,
            zorder=3,
        )
        jitter = np.linspace(-0.15, 0.15, len(x)) if len(x) > 1 else [0.0]
        ax.scatter(i + np.asarray(jitter), x, color=f"C{i}", alpha=0.7, s=18, zorder=2)
    ax.set_xticks(range(len(us)), [label(u) for u in us])
    ax.set_ylabel(f"final test return (horizon {horizon})")
    ax.set_title("Test return: IQM with 95 % bootstrap CI (squares), seeds (points)")
    ax.grid(alpha=0.3, axis="y")
    save(fig, out, "test_return")


def plot_pu(table: pd.DataFrame, us: list[float], out: Path) -> None:
    fig, ax = plt.subplots(figsize=(5.5, 5))
    lo, hi = min(us) - 0.02, 1.01
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="PU = U")
    ax.scatter(table.U, table.pu, alpha=0.5, s=15, color="C0", label="runs")
    means = table.groupby("U").pu.agg(["mean", "std"])
    ax.errorbar(means.index, means["mean"], yerr=means["std"], fmt="o", color="C3", capsize=4,
                label="mean ± std over seeds")  # fmt: skip
    ax.set_xlabel("ratio uncertainty level U")
    ax.set_ylabel("posterior ratio uncertainty PU (mean over iterations ≥ 2)")
    ax.set_title("Posterior uncertainty vs U")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, out, "posterior_uncertainty")


# --------------------------------------------------------------------------- report
def write_report(
    sweep_dir: Path, out: Path, runs: list[Run], missing, horizon: int, extra: int | None, level
) -> Path:
    complete = [r for r in runs if r.status == "complete"]
    lines = [f"# PPO-UE sweep report: `{sweep_dir}`", ""]
    flagged = [r for r in runs if r.status != "complete"]
    lines += [
        f"Runs: {len(complete)} complete, {sum(r.status == 'unfinished' for r in runs)} unfinished, "
        f"{sum(r.status == 'failed' for r in runs)} failed, {len(missing)} missing from the grid. "
        "Only complete runs enter the statistics.",
        "",
    ]
    if flagged or missing:
        lines += ["| run | status | note |", "|---|---|---|"]
        lines += [f"| `{r.path.name}` | {r.status} | {'; '.join(r.notes)} |" for r in flagged]
        lines += [
            f"| U={u:g} {seeds} | missing | no run directory{note} |"
            for u, seeds, note in _missing_rows(missing)
        ]
        lines.append("")
    if not complete:
        lines.append("No complete run yet: nothing to report.")
        (out / "REPORT.md").write_text("\n".join(lines) + "\n")
        return out / "REPORT.md"

    us = sorted({r.uncertainty for r in complete})
    table = per_run_table(complete, horizon, extra, level)
    if level is None or math.isnan(level):
        level = 0.0
    lines += [
        "Statistics: interquartile mean (IQM) over seeds with 95 % percentile-bootstrap "
        "confidence intervals (5,000 resamples, runs resampled within each U: rliable's "
        "stratified bootstrap for one task); probability of improvement P(X > Y) over all "
        "pairs of runs, with a stratified bootstrap CI.",
        "",
        f"## Per U (test horizon {horizon})",
        "",
        "| U | runs | test IQM [95 % CI] | test mean | test std | final training return "
        f"(mean of last {SMOOTH} it.) | frames to training return {level:,.0f} (median; reached) "
        "| PU mean ± std | P(improvement over PPO) [95 % CI] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    ppo = table[table.U == 1.0].test.to_numpy()
    for u in us:
        g = table[table.U == u]
        x = g.test.to_numpy()
        low, high = stats.bootstrap_ci(x)
        ftl = g.frames_to_level.to_numpy()
        reached = np.isfinite(ftl)
        ftl_text = (
            f"{fmt(float(np.median(ftl[reached])))} ({reached.sum()}/{len(ftl)})"
            if reached.any()
            else f"not reached (0/{len(ftl)})"
        )
        if u != 1.0 and len(ppo):
            p, plo, phi = stats.probability_of_improvement_ci(x, ppo)
            poi = f"{p:.2f} [{fmt(plo, 2)}, {fmt(phi, 2)}]"
        else:
            poi = "—"
        lines.append(
            f"| {label(u)} | {len(g)} | {fmt(stats.iqm(x))} [{fmt(low)}, {fmt(high)}] | "
            f"{fmt(x.mean())} | {fmt(x.std(ddof=1) if len(x) > 1 else float('nan'))} | "
            f"{fmt(g.train_final.mean())} | {ftl_text} | {g.pu.mean():.3f} ± "
            f"{fmt(g.pu.std(ddof=1) if len(g) > 1 else float('nan'), 3)} | {poi} |"
        )
    if extra and table.test_extra.notna().any():
        lines += [
            "",
            f"## Test return at the standard {extra}-step horizon",
            "",
            "For comparison with published PPO on Walker2d at 1M frames: CleanRL 2,288 ± 572 "
            "(v4, 3 seeds), SB3 zoo 3,479, openai/baselines 3,356 ± 323 (v2), Tianshou 3,589 ± 757.",
            "",
            "| U | runs | IQM [95 % CI] | mean ± std |",
            "|---|---:|---:|---:|",
        ]
        for u in us:
            x = table[table.U == u].test_extra.dropna().to_numpy()
            low, high = stats.bootstrap_ci(x)
            sd = x.std(ddof=1) if len(x) > 1 else float("nan")
            lines.append(
                f"| {label(u)} | {len(x)} | {fmt(stats.iqm(x))} [{fmt(low)}, {fmt(high)}] | "
                f"{fmt(x.mean())} ± {fmt(sd)} |"
            )

    lines += ["", "## The paper's claims", "", "Test return (final, IQM): "
              "0.96 ≥ 0.98 ≥ 0.9 ≥ 0.8 ≈ 0.99 ≥ PPO", ""]  # fmt: skip
    lines += check_chain(table, "test", TEST_CLAIM)
    lines += ["", "Training return (final, IQM): 0.98 ≥ 0.96 ≥ 0.9 ≈ PPO ≥ 0.99 ≥ 0.8", ""]
    lines += check_chain(table, "train_final", TRAIN_CLAIM)
    lines += [
        "",
        "Verdicts: `holds` when the 95 % CI of the IQM difference lies above 0 (for ≥) or within "
        "the margin (for ≈, ±10 % of the pooled IQM); `does not hold` when it lies entirely on "
        "the wrong side; otherwise `undecided at 95 %`.",
        "",
    ]
    if len(us) > 2:
        ftl = table.frames_to_level.replace(
            math.inf,
            table.frames_to_level[np.isfinite(table.frames_to_level)].max() * 10
            if np.isfinite(table.frames_to_level).any()
            else 1.0,
        )
        rho, rlo, rhi = spearman_ci(table.U.to_numpy(), ftl.to_numpy())
        verdict = "holds" if rlo > 0 else ("does not hold" if rhi < 0 else "undecided at 95 %")
        lines.append(
            f"Lower U converges faster (Spearman ρ between U and frames to a training return of "
            f"{level:,.0f}, runs that never reach it ranked last): ρ = {rho:.2f} "
            f"[{rlo:.2f}, {rhi:.2f}]: **{verdict}**."
        )
        means = table.groupby("U").pu.mean()
        fit = sps.linregress(means.index.to_numpy(), means.to_numpy())
        slope_lo = fit.slope - 1.96 * fit.stderr
        few = table.groupby("U").size().min() < stats.MIN_RUNS
        if few:
            verdict = f"undecided (fewer than {stats.MIN_RUNS} runs for some U)"
        else:
            verdict = "holds" if fit.rvalue**2 >= 0.95 and slope_lo > 0 else "does not hold"
        lines.append(
            f"\nPU linear in U (least squares on the per-U means): slope {fit.slope:.2f} ± "
            f"{1.96 * fit.stderr:.2f}, R² = {fit.rvalue**2:.3f}, mean |PU − U| = "
            f"{np.mean(np.abs(means.to_numpy() - means.index.to_numpy())):.3f}: **{verdict}** "
            "(criterion: R² ≥ 0.95 and a positive slope at 95 %)."
        )
    lines += [
        "",
        "Figures: `training_return.png`, `test_return.png`, `posterior_uncertainty.png` (and PDF).",
    ]
    lines += _per_run_section(table, horizon, extra)
    plot_training(complete, us, out)
    plot_test(table, us, horizon, out)
    plot_pu(table, us, out)
    table.to_csv(out / "per_run.csv", index=False)
    (out / "REPORT.md").write_text("\n".join(lines) + "\n")
    return out / "REPORT.md"


def reference_section(
    table: pd.DataFrame,
    reference: pd.DataFrame,
    reference_dir: Path,
    horizon: int,
    extra: int | None,
) -> list[str]:
    """These runs against a reference set of the same experiment (another version of the
    code): per U and measure, each IQM against the other's 95 % CI, and U's probability of
    improvement over PPO in both sets."""
    lines = [
        f"## Against the reference runs `{reference_dir}`",
        "",
        "Per U present in both sets: the IQM of these runs and of the reference runs, each with "
        "its 95 % stratified-bootstrap CI, and whether each IQM lies inside the other's CI.",
        "",
        "| U | measure | runs (these / reference) | IQM here [95 % CI] | IQM reference [95 % CI] "
        "| here within reference CI | reference within CI here |",
        "|---|---|---:|---:|---:|---|---|",
    ]
    measures = [("test", f"test return, horizon {horizon}"), ("train_final", "training return")]
    if extra and table.test_extra.notna().any() and reference.test_extra.notna().any():
        measures.insert(1, ("test_extra", f"test return, horizon {extra}"))
    shared = sorted(set(table.U) & set(reference.U))
    for u in shared:
        for column, name in measures:
            x = table[table.U == u][column].dropna().to_numpy()
            y = reference[reference.U == u][column].dropna().to_numpy()
            (xl, xh), (yl, yh) = stats.bootstrap_ci(x), stats.bootstrap_ci(y)
            xi, yi = stats.iqm(x), stats.iqm(y)

            def inside(v, lo, hi):
                return "—" if np.isnan(lo) else ("yes" if lo <= v <= hi else "no")

            lines.append(
                f"| {label(u)} | {name} | {len(x)} / {len(y)} | {fmt(xi)} [{fmt(xl)}, {fmt(xh)}] "
                f"| {fmt(yi)} [{fmt(yl)}, {fmt(yh)}] | {inside(xi, yl, yh)} | {inside(yi, xl, xh)} |"
            )
    if 1.0 in shared:
        lines += [
            "",
            "Probability of improvement over PPO (U = 1), P(X > Y) over pairs of runs, and the "
            "IQM difference, each with a stratified-bootstrap 95 % CI:",
            "",
            "| U | measure | P(improvement) here | P(improvement) reference | IQM − PPO's here "
            "| IQM − PPO's reference |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for u in (v for v in shared if v != 1.0):
            for column, name in measures:
                cells = []
                for t in (table, reference):
                    x = t[t.U == u][column].dropna().to_numpy()
                    y = t[t.U == 1.0][column].dropna().to_numpy()
                    p, plo, phi = stats.probability_of_improvement_ci(x, y)
                    d, dlo, dhi = stats.difference_ci(x, y)
                    cells.append(
                        (
                            f"{p:.2f} [{fmt(plo, 2)}, {fmt(phi, 2)}]",
                            f"{fmt(d)} [{fmt(dlo)}, {fmt(dhi)}]",
                        )
                    )
                lines.append(
                    f"| {label(u)} | {name} | {cells[0][0]} | {cells[1][0]} | {cells[0][1]} "
                    f"| {cells[1][1]} |"
                )
    return lines + [""]


def _per_run_section(table: pd.DataFrame, horizon: int, extra: int | None) -> list[str]:
    """One row per complete run: its numbers, training wall time and the commits it ran on."""
    extra_col = extra and table.test_extra.notna().any()
    head = f"| run | test return (h {horizon}) |" + (f" h {extra} |" if extra_col else "")
    lines = [
        "",
        "## Per run",
        "",
        head + " final training return | PU | training wall time (min) | commits | CPU |",
        "|---|---:|" + ("---:|" if extra_col else "") + "---:|---:|---:|---|---|",
    ]
    for row in table.sort_values(["U", "seed"]).itertuples():
        cells = [f"U={row.U:g} seed={row.seed}", fmt(row.test, 1)]
        if extra_col:
            cells.append(fmt(row.test_extra, 1))
        cells += [fmt(row.train_final, 1), f"{row.pu:.3f}", fmt(row.wall_min, 1)]
        commits = [c.split(":", 1) if ":" in c else ("", c) for c in row.commits.split()]
        cells.append(" ".join(f"{kind} `{c}`".strip() for kind, c in commits) or "—")
        cells.append(row.cpus or "—")
        lines.append("| " + " | ".join(cells) + " |")
    if "head:" in " ".join(table.commits):
        lines += [
            "",
            "`head X`: a provenance.csv from before the recipe recorded the code it loaded; X is "
            "the checkout's commit at the run's start, which a sweep's long-lived worker need "
            "not have been running (`+dirty` there can come from modified result files).",
        ]
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="defaults to SWEEP_DIR")
    parser.add_argument("--horizon", type=int, default=2048, help="test horizon of the main figure")
    parser.add_argument("--extra-horizon", type=int, default=1000)
    parser.add_argument("--level", type=float, default=None,
                        help="training return for 'frames to reach'; default: half the best U's final")  # fmt: skip
    parser.add_argument("--uncertainties", type=float, nargs="*", default=None,
                        help="the expected grid of U (default: those found)")  # fmt: skip
    parser.add_argument("--seeds", type=int, default=None, help="expected seeds 0..N-1")
    parser.add_argument("--reference", type=Path, default=None,
                        help="a sweep of the same experiment to compare with, per U")  # fmt: skip
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        sys.exit(f"error: {args.sweep_dir} is not a directory")
    runs = discover(args.sweep_dir, args.horizon)
    if not runs:
        sys.exit(f"error: no run (*/config.yaml) under {args.sweep_dir}")
    us = args.uncertainties or sorted({r.uncertainty for r in runs})
    seeds = range(args.seeds) if args.seeds else sorted({r.seed for r in runs})
    missing = missing_runs(runs, us, seeds)
    level = args.level
    complete = [r for r in runs if r.status == "complete"]
    if level is None and complete:
        finals = per_run_table(complete, args.horizon, None, 0.0).groupby("U").train_final.mean()
        level = round(finals.max() / 2 / 50) * 50
    out = args.out or args.sweep_dir
    out.mkdir(parents=True, exist_ok=True)
    path = write_report(args.sweep_dir, out, runs, missing, args.horizon, args.extra_horizon, level)
    if args.reference is not None and complete:
        ref = [r for r in discover(args.reference, args.horizon) if r.status == "complete"]
        if not ref:
            sys.exit(f"error: no complete run under {args.reference}")
        section = reference_section(
            per_run_table(complete, args.horizon, args.extra_horizon, level),
            per_run_table(ref, args.horizon, args.extra_horizon, level),
            args.reference,
            args.horizon,
            args.extra_horizon,
        )
        text = path.read_text()
        marker = "## Per run"
        head, sep, tail = text.partition(marker)
        path.write_text(
            head + "\n".join(section) + "\n" + sep + tail if sep else text + "\n".join(section)
        )
    print(path)
    for r in runs:
        if r.status != "complete":
            print(f"flagged: {r.path.name}: {r.status} ({'; '.join(r.notes)})", file=sys.stderr)
    for u, s in missing:
        print(f"flagged: U={u:g} seed={s}: missing", file=sys.stderr)


if __name__ == "__main__":
    main()
