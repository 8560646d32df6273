"""The commands' shared command line: one-line errors, exit status 2, before any work."""

import pytest
import torch

from recipes.checks import cli


def parse(capsys, *argv):
    parser = cli.Parser(prog="cmd")
    parser.add_argument("--n", type=cli.count, default=1)
    parser.add_argument("--seed", type=cli.seed, default=0)
    parser.add_argument("--device", type=cli.device, default="cpu")
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(list(argv))
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.strip().splitlines()) == 1, err
    return err.strip()


def test_bad_arguments_are_one_line(capsys):
    assert (
        parse(capsys, "--n", "0")
        == "error: argument --n: '0' is not a positive integer (see --help)"
    )
    assert parse(capsys, "--n", "x") == "error: argument --n: 'x' is not an integer (see --help)"
    assert parse(capsys, "--seed", "-1").startswith("error: argument --seed: '-1' is not a seed")
    assert parse(capsys, "--device", "tpu") == (
        "error: argument --device: 'tpu': auto, cpu or cuda[:N] (see --help)"
    )
    assert parse(capsys, "--bogus") == "error: unrecognized arguments: --bogus (see --help)"


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_a_cuda_device_is_refused_where_there_is_none(capsys):
    assert "this machine has none; use auto or cpu" in parse(capsys, "--device", "cuda")


def test_good_arguments_parse():
    parser = cli.Parser(prog="cmd")
    parser.add_argument("--n", type=cli.count)
    parser.add_argument("--device", type=cli.device)
    args = parser.parse_args(["--n", "3", "--device", "cpu"])
    assert (args.n, args.device) == (3, "cpu")


def test_refuse_says_error_once(capsys):
    for message in ("no runs here", "error: no runs here"):
        with pytest.raises(SystemExit) as stop:
            cli.refuse(message)
        assert stop.value.code == 2 and capsys.readouterr().err == "error: no runs here\n"
