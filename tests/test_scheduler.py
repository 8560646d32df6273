import copy
import math
import pickle

import pytest
import torch
from tensordict import TensorDict

from tests.conftest import make_actor, perturb_
from torchrl_ue import ThresholdScheduler, UncertaintyGate


def batch(ratios, explore=None, k=0):
    """A batch as the gate writes it, gated by the gate's state of batch ``k``."""
    ratios = torch.as_tensor(ratios, dtype=torch.float32)
    if explore is None:
        explore = torch.ones_like(ratios, dtype=torch.bool)
    stamps = torch.full(ratios.shape, k, dtype=torch.long)
    return TensorDict(
        {"ue_ratio": ratios, "ue_explore": explore, "ue_batch": stamps}, batch_size=ratios.shape
    )


def step(sched, ratios, explore=None):
    """The scheduler on the next batch, gated by the state it set after the previous one."""
    return sched(batch(ratios, explore, k=int(sched.k)))


def make_scheduler(uncertainty):
    gate = UncertaintyGate(make_actor())
    return gate, ThresholdScheduler(gate, uncertainty)


def test_sets_next_tau_and_reports_pu_under_current_tau():
    gate, sched = make_scheduler(0.6)
    r = [0.4, 0.1, 0.3, 0.2, 0.5]
    step(sched, r)
    assert gate.tau.item() == pytest.approx(0.3)
    assert sched.stats["tau"] == 0.0 and sched.stats["posterior_uncertainty"] == 1.0
    # second batch collected under tau = 0.3: 0.1 and 0.25 lie below -> PU = 0.6
    r2 = [0.1, 0.25, 0.35, 0.9, 0.3]
    step(sched, r2)
    s = sched.stats
    assert s["k"] == 1 and s["tau"] == pytest.approx(0.3)
    assert s["posterior_uncertainty"] == pytest.approx(0.6)
    assert s["next_tau"] == pytest.approx(0.3) and gate.tau.item() == pytest.approx(0.3)
    assert s["ratio_median"] == pytest.approx(0.3)
    assert s["ratio_mean"] == pytest.approx(sum(r2) / 5)
    assert int(sched.k) == 2


def test_snapshots_actor_after_each_batch():
    gate, sched = make_scheduler(0.9)
    perturb_(gate.actor, 0.2)
    assert not all(
        torch.equal(p, q) for p, q in zip(gate.actor.parameters(), gate.prev_actor.parameters())
    )
    step(sched, torch.rand(10))
    for p, q in zip(gate.actor.parameters(), gate.prev_actor.parameters()):
        assert torch.equal(p, q)


def test_uncertainty_schedule_is_called_with_k():
    seen = []

    def schedule(k):
        seen.append(k)
        return [1.0, 0.8, 0.0][k]

    gate, sched = make_scheduler(schedule)
    r = torch.arange(10, dtype=torch.float32)
    step(sched, r)
    assert gate.tau.item() == 0.0 and sched.stats["uncertainty"] == 1.0
    step(sched, r)
    assert gate.tau.item() == 2.0 and sched.stats["uncertainty"] == 0.8  # n = 2
    step(sched, r)
    assert gate.tau.item() == math.inf and sched.stats["uncertainty"] == 0.0
    assert seen == [0, 1, 2]


def test_bad_schedule_value_names_the_batch():
    gate, sched = make_scheduler(lambda k: 1.5)
    with pytest.raises(ValueError, match="batch 0.*uncertainty"):
        step(sched, [0.1, 0.2])


@pytest.mark.parametrize("u", [-0.01, 1.01, float("nan")])
def test_bad_constant_uncertainty_raises_at_construction(u):
    with pytest.raises(ValueError, match="uncertainty"):
        make_scheduler(u)


def test_non_finite_ratio_names_the_batch():
    gate, sched = make_scheduler(0.9)
    with pytest.raises(ValueError, match="batch 0.*non-finite"):
        step(sched, [0.1, float("nan")])
    assert gate.tau.item() == 0.0 and int(sched.k) == 0


def test_missing_ratio_key_is_explained():
    gate, sched = make_scheduler(0.9)
    with pytest.raises(KeyError, match="UncertaintyGate"):
        sched(TensorDict({"x": torch.zeros(3)}, [3]))


def test_state_dict_holds_k_and_the_window_and_round_trips():
    gate, sched = make_scheduler(0.9)
    for _ in range(3):
        step(sched, torch.rand(20))
    state = sched.state_dict()
    assert list(state) == ["k", "window_ratios"] and state["window_ratios"].numel() == 0
    _, fresh = make_scheduler(0.9)
    fresh.load_state_dict(state)
    assert int(fresh.k) == 3
    _, older = make_scheduler(0.9)
    older.load_state_dict({"k": torch.tensor(3)})  # saved before the window existed
    assert int(older.k) == 3 and older.window_ratios.numel() == 0


def tau_sequence(sched, batches) -> list[float]:
    taus = []
    for ratios in batches:
        step(sched, ratios)
        taus.append(sched.gate.tau.item())
    return taus


def test_window_one_is_the_papers_rule_bit_for_bit():
    from torchrl_ue.functional import exploration_threshold

    gen = torch.Generator().manual_seed(0)
    batches = [torch.rand(50, generator=gen) * (k + 1) for k in range(6)]
    _, sched = make_scheduler(0.9)
    taus = tau_sequence(sched, batches)
    assert taus == [exploration_threshold(b, 0.9).item() for b in batches]
    assert sched.window == 1 and sched.window_ratios.numel() == 0


def test_a_window_ranks_tau_over_the_last_batches_and_resumes_exactly():
    from torchrl_ue.functional import exploration_threshold

    gen = torch.Generator().manual_seed(1)
    batches = [torch.rand(40, generator=gen) * (1 + k % 2) for k in range(7)]
    gate = UncertaintyGate(make_actor())
    sched = ThresholdScheduler(gate, 0.8, window=3)
    taus = tau_sequence(sched, batches)
    expected = [  # from batch 1 on: batch 0's ratios are 0 in a real run (rule 6)
        exploration_threshold(torch.cat(batches[max(1, k - 2) if k else 0 : k + 1]), 0.8).item()
        for k in range(len(batches))
    ]
    assert taus == expected
    assert taus != [exploration_threshold(b, 0.8).item() for b in batches]
    # a scheduler restored after batch 4 continues as the uninterrupted one
    gate2 = UncertaintyGate(make_actor())
    first = ThresholdScheduler(gate2, 0.8, window=3)
    tau_sequence(first, batches[:4])
    gate3 = UncertaintyGate(make_actor())
    gate3.load_state_dict(gate2.state_dict())
    restored = ThresholdScheduler(gate3, 0.8, window=3)
    restored.load_state_dict(first.state_dict())
    assert restored.window_ratios.shape == (2, 40)
    assert tau_sequence(restored, batches[4:]) == taus[4:]


@pytest.mark.parametrize("window", [0, -1, 1.5, True])
def test_a_window_that_is_no_positive_integer_is_refused(window):
    gate = UncertaintyGate(make_actor())
    with pytest.raises(ValueError, match="window must be a positive integer"):
        ThresholdScheduler(gate, 0.9, window=window)


def test_passes_the_batch_through_unchanged():
    gate, sched = make_scheduler(0.9)
    td = batch(torch.rand(4, 5))
    before = td.clone()
    out = sched(td)
    assert out is td and (out == before).all()


def test_sets_the_gates_batch_index_with_tau_and_snapshot():
    gate, sched = make_scheduler(0.9)
    step(sched, torch.rand(10))
    step(sched, torch.rand(10))
    assert int(gate.k) == int(sched.k) == 2


def test_a_batch_gated_by_an_earlier_state_is_refused():
    gate, sched = make_scheduler(0.9)
    step(sched, torch.rand(10))
    stale = batch(torch.rand(10), k=0)  # the collector's policy never got tau_1 and the snapshot
    stale["ue_batch"][3:] = 1
    with pytest.raises(RuntimeError, match=r"batch 1 holds steps gated .* of batch 0.*synchron"):
        sched(stale)
    assert int(sched.k) == 1 and sched.stats["k"] == 0  # nothing was scheduled from it


def test_a_gate_scheduled_further_than_its_scheduler_is_refused():
    gate, sched = make_scheduler(0.9)
    gate.k.fill_(5)  # a restored gate with a fresh scheduler
    with pytest.raises(RuntimeError, match="scheduled to batch 5.*at batch 0.*state_dict"):
        sched(batch(torch.rand(10), k=5))


def test_missing_batch_index_is_explained():
    gate, sched = make_scheduler(0.9)
    td = batch(torch.rand(3)).exclude("ue_batch")
    with pytest.raises(KeyError, match="ue_batch.*UncertaintyGate"):
        sched(td)


@pytest.mark.parametrize("copy_it", [copy.deepcopy, lambda s: pickle.dumps(s)])
def test_the_scheduler_refuses_to_be_copied_naming_synchronous_collectors(copy_it):
    gate, sched = make_scheduler(0.9)
    with pytest.raises(TypeError, match="cannot be copied.*MultiSyncCollector"):
        copy_it(sched)
