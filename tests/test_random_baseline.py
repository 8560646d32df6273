"""The random-policy baseline that normalises the study report."""

import pandas as pd
import pytest

from recipes.analysis import random_baseline


def test_unknown_env_is_one_line_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        random_baseline.main(["--env", "Hopper-v5", "Hoper-v5"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--env Hoper-v5" in err and "Did you mean: `Hopper`?" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("flag", ["--episodes", "--max-steps"])
def test_counts_must_be_positive(capsys, flag):
    with pytest.raises(SystemExit) as exit_info:
        random_baseline.main(["--env", "Hopper-v5", flag, "0"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err == f"error: argument {flag}: '0' is not a positive integer (see --help)\n"


def test_csv_row_per_env_replaced_on_rerun(tmp_path):
    out = tmp_path / "random.csv"
    pd.DataFrame(
        [{"env": "Walker2d-v5", "episodes": 100, "horizon": 1000, "seed": 0,
          "return_mean": 1.7, "return_std": 1.0, "return_min": 0.0, "return_max": 3.0}]
    ).to_csv(out, index=False)  # fmt: skip
    args = ["--env", "Hopper-v5", "--episodes", "3", "--max-steps", "5", "--out", str(out)]
    random_baseline.main(args)
    random_baseline.main(args)
    table = pd.read_csv(out)
    assert list(table.env) == ["Walker2d-v5", "Hopper-v5"]
    hopper = table[table.env == "Hopper-v5"].iloc[0]
    assert hopper.episodes == 3 and hopper.horizon == 5
    # Hopper's reward is about 1 per step while alive (healthy reward), so 5 steps give at
    # most about 5, and a random policy stays alive for 5 steps from the reset state.
    assert hopper.return_min <= hopper.return_mean <= hopper.return_max
    assert 0.0 < hopper.return_mean < 10.0
