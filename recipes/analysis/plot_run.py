"""Learning curve of one run: training return, test return and posterior uncertainty vs frames.

python recipes/analysis/plot_run.py RUN_DIR            # writes RUN_DIR/learning_curve.png
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from recipes.checks import cli


def plot_run(run_dir: Path, out: Path | None = None) -> Path:
    metrics = pd.read_csv(run_dir / "metrics.csv")
    tests = pd.read_csv(run_dir / "test.csv") if (run_dir / "test.csv").exists() else None
    out = out or run_dir / "learning_curve.png"
    horizon = "from config"
    if (run_dir / "config.yaml").exists():  # a gymnasium run's training horizon, VMAS's episode
        env = OmegaConf.load(run_dir / "config.yaml").get("env", {})
        horizon = str(env.get("max_episode_steps", env.get("max_steps", horizon)))
    fig, (ax, ax_pu) = plt.subplots(
        2, 1, figsize=(7, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot(metrics.frames, metrics.train_return, lw=1, alpha=0.4, color="C0")
    smooth = metrics.train_return.rolling(10, min_periods=1).mean()
    ax.plot(
        metrics.frames,
        smooth,
        color="C0",
        label=f"training return, 10-iteration mean (horizon {horizon})",
    )
    if tests is not None and len(tests):
        ax.errorbar(
            tests.frames,
            tests.test_return_mean,
            yerr=tests.test_return_std,
            fmt="o-",
            color="C3",
            capsize=3,
            label=f"test return, deterministic (horizon {int(tests.horizon.iloc[-1])})",
        )
    ax.set_ylabel("episode return")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    # PU of a run without the gate (mappo_ue.py ue.gate=false) is nan: the curve stays empty
    ax_pu.plot(metrics.frames, metrics.posterior_uncertainty, color="C2", lw=1, label="PU")
    ax_pu.plot(metrics.frames, metrics.uncertainty, color="k", lw=1, ls="--", label="U")
    ax_pu.set_ylabel("uncertainty")
    ax_pu.set_xlabel("frames")
    ax_pu.set_ylim(-0.02, 1.02)
    ax_pu.legend(loc="lower right")
    ax_pu.grid(alpha=0.3)
    fig.suptitle(f"{run_dir.name}")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = cli.Parser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if not (args.run_dir / "metrics.csv").exists():
        cli.refuse(f"{args.run_dir} has no metrics.csv")
    print(f"learning curve: {plot_run(args.run_dir, args.out)}")


if __name__ == "__main__":
    main()
