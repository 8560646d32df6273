import pytest
import torch
from torch import nn
from torchrl.modules import MLP

from torchrl_ue import activations
from torchrl_ue.activations import FastTanh, fast_tanh, set_tanh_kernel, tanh_kernel


@pytest.fixture(autouse=True, params=["sigmoid", "torch"])
def kernel(request):
    """Every test runs under both kernels; the process's own choice is restored after."""
    before = activations._kernel
    set_tanh_kernel(request.param)
    yield request.param
    activations._kernel = before


def test_values_match_torch_tanh_over_the_whole_range():
    x = torch.cat([torch.linspace(-30, 30, 100_001), torch.tensor([0.0, -0.0, 1e-30, -1e-30])])
    assert torch.allclose(fast_tanh(x), torch.tanh(x), atol=3e-7, rtol=0)
    assert fast_tanh(torch.tensor(50.0)) == 1 and fast_tanh(torch.tensor(-50.0)) == -1


def test_non_finite_inputs():
    out = fast_tanh(torch.tensor([float("nan"), float("inf"), -float("inf")]))
    assert torch.isnan(out[0]) and out[1] == 1 and out[2] == -1


def test_gradient_is_the_derivative_of_tanh():
    x = torch.randn(64, 8, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(fast_tanh, (x,))
    grad_fast = torch.autograd.grad(fast_tanh(x).sum(), x)[0]
    grad_torch = torch.autograd.grad(torch.tanh(x).sum(), x)[0]
    assert torch.allclose(grad_fast, grad_torch, atol=1e-12, rtol=0)


def test_input_is_not_modified_and_output_is_new():
    x = torch.randn(10)
    before = x.clone()
    y = fast_tanh(x)
    assert torch.equal(x, before) and y.data_ptr() != x.data_ptr()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_mlp_with_fast_tanh_matches_nn_tanh(dtype):
    torch.manual_seed(0)
    fast = MLP(in_features=17, out_features=6, num_cells=[64, 64], activation_class=FastTanh)
    ref = MLP(in_features=17, out_features=6, num_cells=[64, 64], activation_class=nn.Tanh)
    ref.load_state_dict(fast.state_dict())
    fast, ref = fast.to(dtype), ref.to(dtype)
    x = torch.randn(2048, 17, dtype=dtype)
    atol = 1e-5 if dtype == torch.float32 else 1e-12
    assert torch.allclose(fast(x), ref(x), atol=atol, rtol=0)
    fast(x).square().sum().backward()
    ref(x).square().sum().backward()
    for a, b in zip(fast.parameters(), ref.parameters(), strict=True):
        assert torch.allclose(a.grad, b.grad, atol=1e-3 if dtype == torch.float32 else 1e-9)


def test_no_grad_path_gives_the_same_values_as_the_autograd_path():
    x = torch.randn(16, 64)
    with torch.no_grad():
        plain = fast_tanh(x)
    tracked = fast_tanh(x.clone().requires_grad_())
    assert tracked.grad_fn is not None and plain.grad_fn is None
    assert torch.equal(plain, tracked.detach())


def test_the_chosen_kernel_is_used(kernel):
    x = torch.randn(2048, 64)
    sigmoid_form = torch.sigmoid(x * 2).mul_(2).sub_(1)
    expected = sigmoid_form if kernel == "sigmoid" else torch.tanh(x)
    assert torch.equal(fast_tanh(x), expected)
    assert not torch.equal(sigmoid_form, torch.tanh(x))  # the two kernels are distinguishable


def test_kernel_choice_by_measurement_and_by_environment(monkeypatch):
    set_tanh_kernel("auto")
    assert tanh_kernel() in ("sigmoid", "torch")  # measured once, then kept
    assert tanh_kernel() == activations._kernel
    for name in ("sigmoid", "torch"):
        monkeypatch.setenv(activations.ENV_VAR, name)
        set_tanh_kernel("auto")
        assert tanh_kernel() == name
    monkeypatch.setenv(activations.ENV_VAR, "fastest")
    set_tanh_kernel("auto")
    with pytest.raises(ValueError, match="TORCHRL_UE_TANH_KERNEL"):
        tanh_kernel()
    with pytest.raises(ValueError, match="sigmoid, torch, auto"):
        set_tanh_kernel("numpy")
