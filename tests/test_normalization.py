import torch

from recipes.builders.normalization import RunningObsNorm


def test_batched_updates_match_the_whole_data():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3, 500, 4, generator=gen) * torch.tensor([1.0, 10.0, 0.1, 3.0]) + 5
    norm = RunningObsNorm(4)
    for chunk in x:
        norm.update_(chunk)
    flat = x.reshape(-1, 4).double()
    torch.testing.assert_close(norm.mean, flat.mean(0))
    torch.testing.assert_close(norm.var, flat.var(0, unbiased=False))
    assert int(norm.count) == 1500
    out = norm(x[0])
    assert out.dtype == torch.float32
    torch.testing.assert_close(out.mean(0), torch.zeros(4), atol=0.15, rtol=0)


def test_identity_before_any_update_and_clipping():
    norm = RunningObsNorm(2, clip=5.0)
    x = torch.tensor([[1.0, -2.0], [100.0, -100.0]])
    torch.testing.assert_close(norm(x), torch.tensor([[1.0, -2.0], [5.0, -5.0]]))


def test_statistics_are_buffers_in_state_dict():
    norm = RunningObsNorm(3)
    norm.update_(torch.randn(10, 3))
    fresh = RunningObsNorm(3)
    fresh.load_state_dict(norm.state_dict())
    x = torch.randn(4, 3)
    assert torch.equal(fresh(x), norm(x))
    assert list(norm.parameters()) == []
