"""benchmarks/learning.py judges new U = 1 runs against a committed study's, on synthetic runs."""

from __future__ import annotations

from benchmarks.learning import report
from recipes.analysis.stats import bootstrap_ci
from tests.test_study_report import write_run

COMMITTED = [3000.0, 3200.0, 3400.0, 3600.0, 3800.0]


def rows(text: str) -> dict[str, list[str]]:
    return {
        cells[0]: cells
        for line in text.splitlines()
        if line.startswith("| ") and (cells := [c.strip() for c in line.split("|")[1:-1]])
    }


def test_report_tells_unchanged_from_moved_and_incomplete(tmp_path):
    reference, out = tmp_path / "study" / "runs", tmp_path / "check"
    for task in ("walker2d", "hopper", "ant"):
        for seed, final in enumerate(COMMITTED):
            write_run(reference, task, 1.0, seed, final)
        write_run(reference, task, 0.96, 0, 99_999.0)  # another U: ignored
    for seed, final in enumerate([3300.0, 3500.0, 3400.0]):
        write_run(out / "runs", "walker2d", 1.0, seed, final)
    for seed, final in enumerate([100.0, 120.0, 110.0]):
        write_run(out / "runs", "hopper", 1.0, seed, final)
    write_run(out / "runs", "ant", 1.0, 0, 3400.0, iterations=4)  # unfinished
    for seed in (0, 1):  # two complete runs: too few for an interval
        write_run(out / "runs", "humanoid", 1.0, seed, 3400.0)
        write_run(reference, "humanoid", 1.0, seed, 3400.0 + seed)
    for seed in (2, 3, 4):
        write_run(reference, "humanoid", 1.0, seed, 3400.0 + seed)

    table = rows(report(out, reference, ["walker2d", "hopper", "ant", "humanoid"]))

    walker = table["walker2d"]
    low, high = bootstrap_ci(COMMITTED)  # of the U = 1 runs only: U = 0.96's 99,999 left out
    assert walker[1] == f"5, 3,400 [{low:,.0f}, {high:,.0f}]" and 3000 < low < 3400 < high < 3800
    assert walker[2] == "3: 3,300, 3,500, 3,400" and walker[3] == "3,400"
    assert walker[4] == "yes" and walker[-1] == "unchanged"
    hopper = table["hopper"]
    assert hopper[4] == "no" and hopper[5].startswith("-3,290 [")
    assert hopper[-1] == "IQM outside the committed CI; difference excludes 0"
    assert table["ant"][-1] == "incomplete"
    assert table["humanoid"][1:3] == ["5 runs", "2 runs"] and table["humanoid"][-1] == "incomplete"
    # the per-run table lists the complete new runs only
    assert [k for k in table if " seed " in k] == [
        "hopper seed 0", "hopper seed 1", "hopper seed 2", "humanoid seed 0", "humanoid seed 1",
        "walker2d seed 0", "walker2d seed 1", "walker2d seed 2",
    ]  # fmt: skip


def test_the_report_gives_each_whole_runs_launch_to_exit_and_the_median(tmp_path):
    from benchmarks.learning import record_time

    reference, out = tmp_path / "study" / "runs", tmp_path / "check"
    for seed, final in enumerate(COMMITTED):
        write_run(reference, "walker2d", 1.0, seed, final)
    for seed, final in enumerate([3300.0, 3500.0, 3400.0]):
        write_run(out / "runs", "walker2d", 1.0, seed, final)
    for seed, seconds in ((0, 600.0), (1, 900.0), (0, 660.0)):  # seed 0 timed again: the last
        record_time(out, "walker2d", seed, seconds)

    text = report(out, reference, ["walker2d"])

    table = rows(text)
    assert table["walker2d seed 0"][3] == "11.0" and table["walker2d seed 1"][3] == "15.0"
    assert table["walker2d seed 2"][3] == "—"  # resumed, or made before the timing
    assert "walker2d: median launch to exit 780 s over 2 whole runs" in text


def test_the_check_refuses_an_unknown_task_in_one_line_and_writes_nothing(tmp_path, capsys):
    import pytest

    from benchmarks.learning import main

    out = tmp_path / "check"
    with pytest.raises(SystemExit) as stop:
        main(["--tasks", "walker2d", "walkr2d", "--out", str(out)])
    assert stop.value.code == 2
    assert "--tasks: no env config 'walkr2d' (choose from " in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(SystemExit) as stop:
        main(["--seeds", "-1", "--out", str(out)])
    assert stop.value.code == 2 and not out.exists()


def test_the_report_ends_saying_where_it_is(tmp_path, capsys):
    from benchmarks.learning import main

    reference, out = tmp_path / "study" / "runs", tmp_path / "check"
    for seed, final in enumerate(COMMITTED):
        write_run(reference, "walker2d", 1.0, seed, final)
    main(["--tasks", "walker2d", "--out", str(out), "--reference", str(reference)])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == (
        f"report: {out / 'REPORT.md'}; runs: {out / 'runs'} "
        "(python benchmarks/learning.py --run makes the missing runs)"
    )
    assert "| walker2d | 5 runs | 0 runs |" in (out / "REPORT.md").read_text()


def test_a_failed_run_stops_the_check_in_one_line(tmp_path, capsys, monkeypatch):
    import subprocess

    import pytest

    import benchmarks.learning as learning

    calls = []

    def failing(cmd, cwd):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 1)

    monkeypatch.setattr(learning.subprocess, "run", failing)
    out = tmp_path / "check"
    with pytest.raises(SystemExit) as stop:
        learning.main(["--run", "--tasks", "hopper", "--seeds", "0", "1", "--out", str(out)])
    assert stop.value.code == 2 and len(calls) == 1  # stopped at the first failure
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        f"error: the run in {out / 'runs' / 'hopper' / 'u1.0_seed0'} exited with 1 (its error "
        "is above); run the check again to resume it"
    )
    assert err[0].startswith("run 1/2: recipes/ppo_ue.py experiment=standard env=hopper")
    assert not (out / learning.TIMES).exists()  # a failed run is not timed
