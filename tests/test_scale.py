import math

import pytest
import torch

from torchrl_ue import AnnealedNormalScale


def test_paper_schedule_end_points_and_linearity():
    scale = AnnealedNormalScale(1_000_000)
    _, s = scale(torch.zeros(3, 6))
    assert s.shape == (3, 6)
    assert s[0, 0].item() == pytest.approx(math.exp(-0.1))  # 0.905
    scale.step(250_000)
    assert scale.log_std.item() == pytest.approx(-0.475)
    scale.step(750_000)
    assert scale.log_std.item() == pytest.approx(-1.6)
    assert scale(torch.zeros(1))[1].item() == pytest.approx(math.exp(-1.6))  # 0.202
    scale.step(10)
    assert scale.log_std.item() == pytest.approx(-1.6)


def test_configurable_ends():
    scale = AnnealedNormalScale(10, log_std_init=0.0, log_std_end=-1.0)
    scale.step(5)
    assert scale.log_std.item() == pytest.approx(-0.5)


def test_loc_passes_through_and_scale_is_not_learned():
    scale = AnnealedNormalScale(10)
    loc = torch.randn(4, 2)
    out_loc, _ = scale(loc)
    assert out_loc is loc
    assert list(scale.parameters()) == []


def test_position_in_state_dict():
    scale = AnnealedNormalScale(100)
    scale.step(37)
    fresh = AnnealedNormalScale(100)
    fresh.load_state_dict(scale.state_dict())
    assert int(fresh.frames) == 37
    assert fresh.log_std.item() == pytest.approx(scale.log_std.item())


@pytest.mark.parametrize("frames", [0, -5])
def test_bad_length_raises(frames):
    with pytest.raises(ValueError, match="annealing_frames"):
        AnnealedNormalScale(frames)
