"""The benchmarks run end to end and produce their tables (no timing asserted)."""

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_throughput_benchmark_produces_the_table(tmp_path):
    out = tmp_path / "perf.md"
    cmd = [sys.executable, "benchmarks/throughput.py", "--settings", "paper", "--frames", "2048",
           "--repeats", "1", "--warmup", "1", "--variants", "eager", "--skip-default",
           "--raw-envs", "4", "--floor-step", "eager", "--floor-updates", "1",
           "--sb3-envs", "8", "--gate-frames", "512", "--markdown", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "### `experiment=paper`" in proc.stdout
    rows = {
        cells[0]: cells
        for line in proc.stdout.splitlines()
        if line.startswith("| recipe ")
        and (cells := [c.strip() for c in line.split("|")[1:-1]])
        and len(cells) == 9
    }
    # --skip-default: the eager variant alone (experiment=paper's default compiles the step)
    assert list(rows) == ["recipe eager"]
    for cells in rows.values():
        steady, whole, startup = (float(c.replace(",", "")) for c in (cells[1], cells[4], cells[5]))
        assert steady > 0 and whole > 0 and 0 < startup < 120
    assert "| raw stepping x4 |" in proc.stdout
    # the phases against their floors: one worker's raw stepping and the compiled step
    phases = {
        cells[0]: float(cells[3])
        for line in proc.stdout.splitlines()
        if line.startswith(("| collection", "| epochs"))
        and (cells := [c.strip() for c in line.split("|")[1:-1]])
    }
    assert set(phases) == {
        "collection (both workers, with the scheduler)",
        "epochs (in the run)",
        "epochs (benchmarks/update.py's recipe loop)",
    }
    assert all(ratio > 0 for ratio in phases.values())
    assert "95 % interval of paired" in proc.stdout and "per round" in proc.stdout
    assert "Policy forward per vector step" in proc.stdout and "UncertaintyGate" in proc.stdout
    assert "s per 2,048-frame iteration after warm-up" in proc.stdout
    report = out.read_text()
    assert report.startswith("Command: `python benchmarks/throughput.py")
    assert "Machine:" in report and "| contender |" in report and "steal (max, %)" in report
    assert proc.stdout.strip().splitlines()[-1] == f"report: {out}"
    # the progress bar counts the processes started: the contenders (the recipe, SB3 where
    # installed, raw stepping) and the round's 2 floors
    started = 2 + (importlib.util.find_spec("stable_baselines3") is not None) + 2
    assert f"{started}/{started} [" in proc.stderr and "0run [" not in proc.stderr
    assert "paper round 1/1 recipe eager:" in proc.stderr


def test_steady_state_drops_the_warm_up_iterations():
    from benchmarks.throughput import steady_state

    # 4 iterations of 100 frames: the first takes 5 s (a compile), the others 1 s each
    rate, warm = steady_state([100, 200, 300, 400], [5.0, 6.0, 7.0, 8.0], warmup=1)
    assert rate == 100.0 and warm == 4.0
    # one iteration only: its own rate, no warm-up to separate
    assert steady_state([100], [2.0], warmup=10) == (50.0, 0.0)


def test_steal_share_reads_proc_stat_deltas():
    from benchmarks.throughput import cpu_ticks, steal_share

    assert steal_share((10, 1000), (30, 2000)) == 2.0
    assert steal_share((0, 0), (0, 0)) == 0.0
    steal, total = cpu_ticks()
    assert 0 <= steal <= total and total > 0  # Linux: /proc/stat is there


def test_paired_interval_brackets_the_paired_median_and_collapses_for_one_round():
    from benchmarks.throughput import paired_interval

    assert paired_interval([6.0], [3.0]) == (2.0, 2.0)
    ours, other = [5.0, 6.0, 4.0, 7.0, 5.5], [2.5, 2.0, 2.5, 2.8, 2.6]
    ratios = sorted(a / b for a, b in zip(ours, other))  # 1.6, 2.0, 2.115, 2.5, 3.0
    low, high = paired_interval(ours, other)
    assert ratios[0] <= low <= ratios[2] <= high <= ratios[-1]
    assert low < high
    # resampling whole rounds: the same per-round ratios give the same interval
    assert paired_interval([2 * a for a in ours], [2 * b for b in other]) == (low, high)


def test_whole_runs_alone_report_the_whole_run_table_and_no_rounds(monkeypatch):
    """``--repeats 0 --whole-frames N``: the report holds the whole-run tables only: each
    contender's median wall time, its runs, its ratio to the faster SB3; the recipe's phases
    summed over its run (no floors without rounds)."""
    from benchmarks import throughput

    names = ["recipe step (default)", "SB3 PPO n_envs=1", "SB3 PPO n_envs=8"]
    runs = {name: [] for name in names}
    totals = {"collect": 200.0, "advantage": 4.0, "update": 254.0, "sync": 1.0}
    whole = {
        name: [
            throughput.Run(
                steady=1.0,
                whole=1.0,
                elapsed=seconds + extra,
                totals=totals if name.startswith("recipe") else {},
                iterations=489,
            )
            for extra in (30.0, 0.0, -10.0)
        ]
        for name, seconds in zip(names, [600.0, 900.0, 800.0], strict=True)
    }
    monkeypatch.setattr(throughput, "WHOLE_FRAMES", [1_000_000])
    monkeypatch.setattr(throughput, "FLOORS", {})
    lines = throughput.report("standard", runs, "step", whole)
    assert lines[0] == "### `experiment=standard` (Walker2d-v5, training horizon 1000)"
    assert not any("steady" in line for line in lines)
    assert lines[4:7] == [
        "| recipe step (default) | 1,000,000 | 10.0 | 630, 600, 590 | 0.75 |",
        "| SB3 PPO n_envs=1 | 1,000,000 | 15.0 | 930, 900, 890 | 1.12 |",
        "| SB3 PPO n_envs=8 | 1,000,000 | 13.3 | 830, 800, 790 | 1.00 |",
    ]
    # the recipe's phases: 600 s launch to exit, 459 s in its iterations, 141 s the rest
    assert lines[-4:] == [
        "| collection | 200 | – | – |",
        "| GAE | 4 | – | – |",
        "| epochs | 250 | – | – |",
        "| the rest (start-up, evaluations, checkpoints) | 141 | – | – |",
    ]


def test_whole_run_phases_against_the_rounds_floors(monkeypatch):
    """With rounds, each phase's floor is its per-iteration floor times the run's iterations,
    and launch to exit is set against the two floors' sum."""
    from benchmarks import throughput

    run = throughput.Run(steady=1.0, whole=1.0, elapsed=500.0, iterations=100,
                         totals={"collect": 40.0, "advantage": 1.0, "update": 51.0, "sync": 0.0})  # fmt: skip
    monkeypatch.setattr(throughput, "WHOLE_FRAMES", [204_800])
    monkeypatch.setattr(throughput, "FLOORS", {"standard": {"collect": [0.2, 0.1, 0.3],
                                                            "step": [0.4, 0.45, 0.5]}})  # fmt: skip
    lines = throughput.whole_run_table("standard", {"recipe step (default)": [run]})
    assert lines[-5:] == [
        "| collection | 40 | 20 | 2.00 |",
        "| GAE | 1 | – | – |",
        "| epochs | 50 | 45 | 1.11 |",
        "| the rest (start-up, evaluations, checkpoints) | 408 | – | – |",
        "| launch to exit | 500 | 65 | 7.69 |",
    ]


def test_no_rounds_and_no_whole_runs_is_refused():
    proc = subprocess.run(
        [sys.executable, "benchmarks/throughput.py", "--repeats", "0"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "--repeats must be >= 1, or 0 with --whole-frames N" in proc.stderr


def test_bad_counts_are_refused_in_one_line():
    for args, says in (
        (["--frames", "0"], "argument --frames: '0' is not a positive integer"),
        (["--warmup", "-1"], "argument --warmup: '-1' is not an integer >= 0"),
        (["--sb3-envs", "8", "0"], "argument --sb3-envs: '0' is not a positive integer"),
    ):
        proc = subprocess.run(
            [sys.executable, "benchmarks/throughput.py", *args],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert proc.returncode == 2 and proc.stderr.strip() == f"error: {says} (see --help)"


def test_collection_benchmark_times_each_layer_of_a_worker():
    cmd = [sys.executable, "benchmarks/collection.py", "--envs", "4", "--frames", "64",
           "--batches", "1", "--json"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (result["envs"], result["steps"], result["batches"]) == (4, 16, 1)
    ms = result["ms_per_batch"]
    assert list(ms) == [
        "gymnasium", "TorchRL env", "compiled gate", "Collector", "GymWrapper + transforms"
    ]  # fmt: skip
    assert all(math.isfinite(value) and value > 0 for value in ms.values())


def test_collection_benchmark_refuses_fewer_frames_than_envs_in_one_line():
    proc = subprocess.run(
        [sys.executable, "benchmarks/collection.py", "--envs", "4", "--frames", "2"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("error: --frames (2) is less than")


def test_snapshot_benchmark_times_the_gates_two_forwards_against_one_vmapped_call():
    """In this process, uncompiled: every variant timed, the vmapped calls' outputs bitwise
    the two forwards', and the snapshot one update behind (its actions differ)."""
    import torch

    from benchmarks.snapshot import VARIANTS, measure, networks, variants

    result = measure(envs=4, calls=3, repeats=1, compiled=False)
    assert list(result["us_per_call"]) == list(VARIANTS)
    assert all(math.isfinite(us) and us > 0 for us in result["us_per_call"].values())
    assert result["bitwise_equal"] == {"vmap, stacked once": True, "vmap, stacked each call": True}
    net, snapshot, obs_dim = networks()
    observation = torch.randn(4, obs_dim)
    with torch.no_grad():
        loc, scale, previous = variants(net, snapshot)["vmap, stacked once"](observation)
        actor_loc, actor_scale = net(observation)
        assert torch.equal(loc, actor_loc) and torch.equal(scale, actor_scale)
        assert torch.equal(previous, snapshot(observation)[0])
        assert not torch.equal(loc, previous)
