import math

import pytest
import torch

from torchrl_ue.functional import (
    action_distance_ratio,
    exploration_threshold,
    num_exploited,
    posterior_uncertainty,
)


class TestActionDistanceRatio:
    def test_hand_computed(self):
        a = torch.tensor([[3.0, 4.0], [1.0, 1.0], [0.0, -2.0]])
        prev = torch.tensor([[0.0, 4.0], [1.0, 1.0], [0.0, 1.0]])
        # |(3,0)|/|(0,4)| = 0.75 ; 0 ; |(0,-3)|/1 = 3
        torch.testing.assert_close(action_distance_ratio(a, prev), torch.tensor([0.75, 0.0, 3.0]))

    def test_zero_previous_action_uses_eps(self):
        a = torch.tensor([[3.0, 4.0]])
        prev = torch.zeros(1, 2)
        torch.testing.assert_close(action_distance_ratio(a, prev, eps=1e-3), torch.tensor([5e3]))
        ratio = action_distance_ratio(a, prev)
        assert torch.isfinite(ratio).all()
        torch.testing.assert_close(ratio, torch.tensor([5e8]))

    def test_both_zero_is_zero(self):
        assert action_distance_ratio(torch.zeros(4, 3), torch.zeros(4, 3)).eq(0).all()

    @pytest.mark.parametrize("batch", [(), (5,), (3, 7)])
    def test_result_has_batch_shape(self, batch):
        a, prev = torch.randn(*batch, 6), torch.randn(*batch, 6)
        ratio = action_distance_ratio(a, prev)
        assert ratio.shape == torch.Size(batch)
        expected = (a - prev).norm(dim=-1) / prev.norm(dim=-1)
        torch.testing.assert_close(ratio, expected)

    def test_shape_mismatch_raises(self):
        with pytest.raises(ValueError, match="same shape"):
            action_distance_ratio(torch.zeros(3, 2), torch.zeros(3, 3))


class TestNumExploited:
    @pytest.mark.parametrize(
        "u, length, n",
        [
            (0.8, 100, 20),
            (0.9, 10, 1),
            (0.7, 10, 3),
            (0.96, 2048, 81),
            (0.99, 2048, 20),
            (0.98, 2048, 40),
            (0.9, 2048, 204),
            (1.0, 2048, 0),
            (0.0, 7, 7),
            (0.5, 1, 0),
        ],
    )
    def test_floor_without_float_rounding(self, u, length, n):
        # (1 - 0.8) * 100 == 19.999999999999996 in binary floating point
        assert num_exploited(u, length) == n

    def test_float_rounding_case_really_rounds_in_binary(self):
        assert math.floor((1 - 0.8) * 100) == 19  # the trap this guards against
        assert num_exploited(0.8, 100) == 20


class TestExplorationThreshold:
    ratios = torch.tensor([0.4, 0.1, 0.3, 0.2, 0.5])

    def test_nth_smallest_zero_based(self):
        # n = floor(0.4 * 5) = 2 -> sorted [0.1, 0.2, 0.3, 0.4, 0.5][2] = 0.3
        assert exploration_threshold(self.ratios, 0.6).item() == pytest.approx(0.3)
        # n = floor(0.2 * 5) = 1 -> 0.2
        assert exploration_threshold(self.ratios, 0.8).item() == pytest.approx(0.2)

    def test_exactly_n_below_without_ties(self):
        r = torch.rand(1000, generator=torch.Generator().manual_seed(0))
        for u in (0.8, 0.9, 0.96, 0.98, 0.99):
            tau = exploration_threshold(r, u)
            assert int((r < tau).sum()) == num_exploited(u, 1000)

    def test_uncertainty_one_is_zero(self):
        assert exploration_threshold(self.ratios, 1.0).item() == 0.0

    def test_uncertainty_zero_is_inf(self):
        assert exploration_threshold(self.ratios, 0.0).item() == math.inf

    def test_small_uncertainty_takes_largest_ratio(self):
        # n = floor(0.999 * 5) = 4 < L = 5 -> sorted[4]; n = L only at U = 0
        assert exploration_threshold(self.ratios, 0.001).item() == pytest.approx(0.5)

    def test_single_state(self):
        r = torch.tensor([0.7])
        assert exploration_threshold(r, 0.5).item() == 0.0  # n = floor(0.5) = 0
        assert exploration_threshold(r, 0.0).item() == math.inf  # n = 1 = L

    def test_ties(self):
        r = torch.tensor([0.2, 0.2, 0.2, 0.1, 0.5])
        tau = exploration_threshold(r, 0.6)  # n = 2 -> sorted [0.1, 0.2, 0.2, 0.2, 0.5][2]
        assert tau.item() == pytest.approx(0.2)
        # with ties fewer than n states lie strictly below tau: they explore
        assert int((r < tau).sum()) == 1

    def test_float_rounding_case(self):
        r = torch.arange(100, dtype=torch.float32)  # sorted already, r[i] = i
        assert exploration_threshold(r, 0.8).item() == 20.0

    def test_multidimensional_batch_is_flattened(self):
        r = torch.arange(12, dtype=torch.float32).reshape(3, 4).flip(0)
        assert exploration_threshold(r, 0.75).item() == 3.0  # n = 3

    @pytest.mark.parametrize("u", [-0.1, 1.1, float("nan"), "high"])
    def test_bad_uncertainty_raises(self, u):
        with pytest.raises(ValueError, match="uncertainty"):
            exploration_threshold(self.ratios, u)

    def test_empty_raises(self):
        with pytest.raises(ValueError, match="empty"):
            exploration_threshold(torch.empty(0), 0.9)

    @pytest.mark.parametrize("bad", [float("nan"), float("inf")])
    def test_non_finite_raises(self, bad):
        with pytest.raises(ValueError, match="non-finite"):
            exploration_threshold(torch.tensor([0.1, bad, 0.3]), 0.9)


class TestPosteriorUncertainty:
    ratios = torch.tensor([0.4, 0.1, 0.3, 0.2, 0.5])

    def test_hand_computed(self):
        assert posterior_uncertainty(self.ratios, 0.3).item() == pytest.approx(0.6)
        assert posterior_uncertainty(self.ratios, 0.35).item() == pytest.approx(0.4)

    def test_tau_zero_is_one_and_inf_is_zero(self):
        assert posterior_uncertainty(self.ratios, 0.0).item() == 1.0
        assert posterior_uncertainty(self.ratios, math.inf).item() == 0.0

    def test_matches_uncertainty_on_source_batch(self):
        r = torch.rand(2048, generator=torch.Generator().manual_seed(1))
        for u in (0.8, 0.9, 0.96):
            tau = exploration_threshold(r, u)
            expected = 1 - num_exploited(u, 2048) / 2048
            assert posterior_uncertainty(r, tau).item() == pytest.approx(expected)

    def test_empty_raises(self):
        with pytest.raises(ValueError, match="empty"):
            posterior_uncertainty(torch.empty(0), 0.1)
