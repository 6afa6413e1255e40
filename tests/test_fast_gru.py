"""Tests of the hand-written-backward GRU (usvhunt_sb3.algos.dpomh.fast_gru) and its use in DPOMHPolicy."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from test_dpomh import filled_buffer, make_model, make_venv, zero_states
from torch import nn

from usvhunt_sb3.algos.dpomh import policies as dpomh_policies
from usvhunt_sb3.algos.dpomh.fast_gru import FastGRUFunction, fast_gru_applies, fast_gru_forward

# (T, B, F, H): includes T = 1 and B = 1.
SHAPES = [(1, 1, 3, 2), (1, 4, 5, 3), (2, 1, 4, 4), (7, 3, 5, 6), (13, 1, 6, 5), (16, 5, 3, 8)]


def _gru(F: int, H: int, dtype: th.dtype, seed: int) -> nn.GRU:
    th.manual_seed(seed)
    return nn.GRU(F, H).to(dtype)


def _inputs(T: int, B: int, F: int, H: int, dtype: th.dtype, h0_kind: str, transposed: bool):
    """Input ``(T, B, F)`` (optionally a non-contiguous transpose, as the policy passes it) and ``h0``."""
    x = th.randn(B, T, F, dtype=dtype).transpose(0, 1) if transposed else th.randn(T, B, F, dtype=dtype)
    h0 = th.zeros(1, B, H, dtype=dtype) if h0_kind == "zeros" else th.randn(1, B, H, dtype=dtype)
    return x.requires_grad_(), h0.requires_grad_()


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("dtype", [th.float32, th.float64])
@pytest.mark.parametrize("h0_kind", ["zeros", "random"])
def test_outputs_identical_to_nn_gru(shape: tuple[int, ...], dtype: th.dtype, h0_kind: str) -> None:
    T, B, F, H = shape
    gru = _gru(F, H, dtype, seed=T * 100 + B)
    x, h0 = _inputs(T, B, F, H, dtype, h0_kind, transposed=T > 1)
    out_ref, hn_ref = gru(x, h0)
    out, hn = fast_gru_forward(gru, x, h0)
    assert out.shape == out_ref.shape and hn.shape == hn_ref.shape
    # The forward is PyTorch's own GRU kernel: bit-identical, not just close.
    assert th.equal(out, out_ref) and th.equal(hn, hn_ref)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("h0_kind", ["zeros", "random"])
@pytest.mark.parametrize("uses", ["both", "output", "h_n"])
def test_gradients_match_autograd(shape: tuple[int, ...], h0_kind: str, uses: str) -> None:
    T, B, F, H = shape
    gru = _gru(F, H, th.float64, seed=T * 10 + B)
    x, h0 = _inputs(T, B, F, H, th.float64, h0_kind, transposed=B > 1)
    w_out, w_hn = th.randn(T, B, H, dtype=th.float64), th.randn(1, B, H, dtype=th.float64)
    leaves = (x, h0, *gru.parameters())

    def grads(fn) -> list[th.Tensor]:
        out, hn = fn(x, h0)
        loss = {"both": (out * w_out).sum() + (hn * w_hn).sum(), "output": (out * w_out).sum()}.get(uses)
        loss = (hn * w_hn).sum() if loss is None else loss
        return list(th.autograd.grad(loss, leaves))

    for g_fast, g_ref in zip(grads(lambda a, b: fast_gru_forward(gru, a, b)), grads(gru), strict=True):
        th.testing.assert_close(g_fast, g_ref, atol=1e-8, rtol=0)


def test_gradcheck_float64() -> None:
    gru = _gru(3, 4, th.float64, seed=0)
    x, h0 = _inputs(5, 2, 3, 4, th.float64, "random", transposed=False)
    params = tuple(p.detach().clone().requires_grad_() for p in gru.parameters())  # w_ih, w_hh, b_ih, b_hh
    assert th.autograd.gradcheck(lambda *a: FastGRUFunction.apply(*a), (x, h0[0].detach().requires_grad_(), *params))


def test_partial_requires_grad_and_no_double_backward() -> None:
    gru = _gru(3, 4, th.float64, seed=1)
    x = th.randn(6, 2, 3, dtype=th.float64)  # constant input: only the weights need gradients
    h0 = th.zeros(1, 2, 4, dtype=th.float64)
    out, _ = fast_gru_forward(gru, x, h0)
    ref, _ = gru(x, h0)
    for g_fast, g_ref in zip(
        th.autograd.grad(out.sum(), list(gru.parameters())),
        th.autograd.grad(ref.sum(), list(gru.parameters())),
        strict=True,
    ):
        th.testing.assert_close(g_fast, g_ref, atol=1e-8, rtol=0)
    x.requires_grad_()
    out, _ = fast_gru_forward(gru, x, h0)
    (dx,) = th.autograd.grad(out.sum(), x, create_graph=True)
    with pytest.raises(RuntimeError):
        dx.sum().backward()


def test_fast_gru_applies() -> None:
    x = th.randn(4, 2, 3)
    assert fast_gru_applies(nn.GRU(3, 5), x)
    assert not fast_gru_applies(nn.GRU(3, 5), x[:1])  # single step
    with th.no_grad():
        assert not fast_gru_applies(nn.GRU(3, 5), x)
    frozen = nn.GRU(3, 5).requires_grad_(False)
    assert not fast_gru_applies(frozen, x) and fast_gru_applies(frozen, x.clone().requires_grad_())
    for rnn in (
        nn.GRU(3, 5, num_layers=2),
        nn.GRU(3, 5, bidirectional=True),
        nn.GRU(3, 5, bias=False),
        nn.GRU(3, 5, batch_first=True),
        nn.LSTM(3, 5),
        type("MyGRU", (nn.GRU,), {})(3, 5),
    ):
        assert not fast_gru_applies(rnn, x)
    assert not fast_gru_applies(nn.GRU(3, 5).half(), x.half())


def _evaluate_and_grads(policy, batch) -> tuple[list[th.Tensor], list[th.Tensor]]:
    policy.zero_grad(set_to_none=True)
    args = (batch.observations, batch.actions, batch.lstm_states, batch.episode_starts)
    values, log_prob, entropy = policy.evaluate_actions(*args)
    (values.square().mean() - log_prob.mean() - 0.1 * entropy.mean()).backward()
    grads = [th.zeros_like(p) if p.grad is None else p.grad.clone() for p in policy.parameters()]
    return [values.detach(), log_prob.detach(), entropy.detach()], grads


def test_policy_fast_gru_matches_module_call(monkeypatch: pytest.MonkeyPatch) -> None:
    th.manual_seed(0)
    policy = make_model(make_venv()).policy
    assert policy.fast_gru and policy._get_constructor_parameters()["fast_gru"] is True
    policy.set_training_mode(False)  # the FEB's running statistics must not move between the passes
    calls = []
    counting = lambda *a: calls.append(1) or fast_gru_forward(*a)  # noqa: E731
    monkeypatch.setattr(dpomh_policies, "fast_gru_forward", counting)
    n_batches = 0
    for batch in filled_buffer(policy, np.random.default_rng(0)).get(batch_size=20):
        policy.fast_gru = False
        ref_out, ref_grads = _evaluate_and_grads(policy, batch)
        assert not calls
        policy.fast_gru = True
        out, grads = _evaluate_and_grads(policy, batch)
        assert len(calls) == 2  # actor and critic GRU
        calls.clear()
        for a, b in zip(out + grads, ref_out + ref_grads, strict=True):
            th.testing.assert_close(a, b, atol=1e-5, rtol=0)
        n_batches += 1
    assert n_batches >= 3
    # Rollouts (no grad, one step) keep calling the module.
    obs = {k: th.as_tensor(v[:2]) for k, v in batch.observations.items()}
    with th.no_grad():
        policy.forward(obs, RNNStates(zero_states(policy, 2), zero_states(policy, 2)), th.zeros(2))
    assert not calls


def test_fast_gru_kwarg() -> None:
    policy = make_model(make_venv(), policy_kwargs=dict(fast_gru=False)).policy
    assert policy.fast_gru is False and policy._get_constructor_parameters()["fast_gru"] is False
