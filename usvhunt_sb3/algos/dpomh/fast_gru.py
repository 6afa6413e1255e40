"""A single-layer GRU with a hand-written backward pass, for training on CPU.

PyTorch has a fused CPU training kernel for ``nn.LSTM`` (oneDNN) but not for ``nn.GRU``: autograd
unrolls the GRU into some twenty graph nodes per time step, so forward + backward of a GRU over a
long sequence costs several times an LSTM's. :func:`fast_gru_forward` computes the same function:

* forward: the outputs come from PyTorch's own GRU kernel (so they are bit-identical to
  ``nn.GRU``'s); all ``h_{t-1}`` being known then, the gates are recomputed for every time step at
  once with two matrix products;
* backward: only the recurrence ``dh_{t-1} = f(dh_t)`` runs step by step (three operations per
  step); every coefficient that does not depend on ``dh`` is computed vectorised over time, and the
  weight gradients are two matrix products over all time steps.

Gate order and bias placement are ``nn.GRU``'s: ``r, z, n`` with ``b_hn`` inside ``r * (.)``::

    r = sigma(W_ir x + b_ir + W_hr h + b_hr)
    z = sigma(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn))
    h' = (1 - z) * n + z * h

The backward pass is not itself differentiable (no double backward); :func:`fast_gru_applies`
says when the fast path may replace a module call.
"""

from __future__ import annotations

from typing import Any

import torch as th
from torch import nn
from torch.autograd.function import once_differentiable

__all__ = ["FastGRUFunction", "fast_gru_applies", "fast_gru_forward"]


class FastGRUFunction(th.autograd.Function):
    """Autograd function of a 1-layer unidirectional GRU with biases on time-major input.

    ``apply(x, h0, w_ih, w_hh, b_ih, b_hh)`` with ``x`` of shape ``(T, B, F)`` and ``h0`` of shape
    ``(B, H)`` returns ``(output, h_n)`` of shapes ``(T, B, H)`` and ``(B, H)``.
    """

    @staticmethod
    def forward(
        ctx: Any,
        x: th.Tensor,
        h0: th.Tensor,
        w_ih: th.Tensor,
        w_hh: th.Tensor,
        b_ih: th.Tensor,
        b_hh: th.Tensor,
    ) -> tuple[th.Tensor, th.Tensor]:
        """Run the GRU and save what the backward pass needs.

        :param ctx: autograd context.
        :param x: input ``(T, B, F)``.
        :param h0: initial hidden state ``(B, H)``.
        :param w_ih: ``weight_ih_l0`` ``(3H, F)``.
        :param w_hh: ``weight_hh_l0`` ``(3H, H)``.
        :param b_ih: ``bias_ih_l0`` ``(3H,)``.
        :param b_hh: ``bias_hh_l0`` ``(3H,)``.
        :return: output ``(T, B, H)`` and final hidden state ``(B, H)``.
        """
        T, B, F = x.shape
        H = h0.shape[-1]
        # Grad mode is off in here: this is PyTorch's plain GRU kernel, the one nn.GRU calls.
        out, hn = th.gru(x, h0.unsqueeze(0), (w_ih, w_hh, b_ih, b_hh), True, 1, 0.0, False, False, False)
        h_prev = th.cat([h0.unsqueeze(0), out[:-1]], dim=0)  # h_{t-1} for t = 0..T-1
        gi = th.addmm(b_ih, x.reshape(T * B, F), w_ih.t()).view(T, B, 3 * H)
        gh = th.addmm(b_hh, h_prev.reshape(T * B, H), w_hh.t()).view(T, B, 3 * H)
        rz = th.sigmoid(gi[..., : 2 * H] + gh[..., : 2 * H])
        ghn = gh[..., 2 * H :]
        n = th.tanh(th.addcmul(gi[..., 2 * H :], rz[..., :H], ghn))
        ctx.save_for_backward(x, h_prev, rz, n, ghn, w_ih, w_hh)
        return out, hn[0]

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: th.Tensor | None, grad_hn: th.Tensor | None) -> tuple[th.Tensor | None, ...]:
        """Gradients w.r.t. ``x, h0, w_ih, w_hh, b_ih, b_hh``.

        :param ctx: autograd context.
        :param grad_out: gradient w.r.t. the output ``(T, B, H)`` (None if unused).
        :param grad_hn: gradient w.r.t. the final hidden state ``(B, H)`` (None if unused).
        :return: one gradient per input of :meth:`forward` (None where not needed).
        """
        x, h_prev, rz, n, ghn, w_ih, w_hh = ctx.saved_tensors
        T, B, H = n.shape
        r, z = rz[..., :H], rz[..., H:]
        # With dh the total gradient w.r.t. h_t, d(n pre-activation) = dh * a and the gradient
        # w.r.t. the hidden-side gate pre-activations (W_hh h + b_hh) is dh * k, k stacked (r, z, n).
        a = (1.0 - z) * (1.0 - n * n)
        k = th.stack([a * ghn * r * (1.0 - r), (h_prev - n) * z * (1.0 - z), a * r], dim=2)  # (T, B, 3, H)
        if grad_out is None:
            grad_out = th.zeros_like(n)
        dh_all = th.empty_like(n)  # dh_all[t]: total gradient w.r.t. h_t
        d_gh = th.empty_like(k)
        if grad_hn is None:
            dh_all[T - 1] = grad_out[T - 1]
        else:
            th.add(grad_out[T - 1], grad_hn, out=dh_all[T - 1])
        # The loop is Python-overhead bound at small B: views are made once (unbind), and every
        # result is written in place into dh_all / d_gh.
        dh_t, d_gh_t, d_gh_flat_t = dh_all.unbind(0), d_gh.unbind(0), d_gh.view(T, B, 3 * H).unbind(0)
        k_t, z_t, grad_out_t = k.unbind(0), z.unbind(0), grad_out.unbind(0)
        for t in range(T - 1, 0, -1):
            th.mul(dh_t[t].unsqueeze(1), k_t[t], out=d_gh_t[t])
            th.addmm(th.addcmul(grad_out_t[t - 1], dh_t[t], z_t[t]), d_gh_flat_t[t], w_hh, out=dh_t[t - 1])
        th.mul(dh_t[0].unsqueeze(1), k_t[0], out=d_gh_t[0])
        d_gh2 = d_gh.view(T * B, 3 * H)
        need_x, need_h0, need_w_ih, need_w_hh, need_b_ih, need_b_hh = ctx.needs_input_grad
        dh0 = th.addmm(dh_all[0] * z[0], d_gh2[:B], w_hh) if need_h0 else None
        # Input-side gate gradients: r and z as the hidden side's, n without the r factor.
        d_gi2 = th.cat([d_gh[:, :, :2], (dh_all * a).unsqueeze(2)], dim=2).view(T * B, 3 * H)
        dx = (d_gi2 @ w_ih).view_as(x) if need_x else None
        dw_ih = d_gi2.t() @ x.reshape(T * B, -1) if need_w_ih else None
        dw_hh = d_gh2.t() @ h_prev.reshape(T * B, H) if need_w_hh else None
        db_ih = d_gi2.sum(0) if need_b_ih else None
        db_hh = d_gh2.sum(0) if need_b_hh else None
        return dx, dh0, dw_ih, dw_hh, db_ih, db_hh


def fast_gru_applies(rnn: nn.Module, inputs: th.Tensor) -> bool:
    """Whether :func:`fast_gru_forward` may replace ``rnn(inputs, h0)`` with a gain.

    True for a plain 1-layer, unidirectional, biased, time-major ``nn.GRU`` (subclasses excluded:
    they may change ``forward``) on a float32/float64 CPU input of shape ``(T, B, F)`` with
    ``T > 1``, when grad mode is on and something requires a gradient. Elsewhere the module call is
    as fast (no autograd graph, single step) or the fast path does not apply (CUDA has cuDNN).

    :param rnn: the recurrent module.
    :param inputs: its input.
    :return: whether the fast path applies.
    """
    if type(rnn) is not nn.GRU:
        return False
    if rnn.num_layers != 1 or rnn.bidirectional or not rnn.bias or rnn.batch_first:
        return False
    if inputs.dim() != 3 or inputs.shape[0] <= 1 or inputs.device.type != "cpu":
        return False
    if inputs.dtype not in (th.float32, th.float64) or not th.is_grad_enabled():
        return False
    return inputs.requires_grad or any(p.requires_grad for p in rnn.parameters())


def fast_gru_forward(rnn: nn.GRU, inputs: th.Tensor, h0: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """``rnn(inputs, h0)`` through :class:`FastGRUFunction` (see :func:`fast_gru_applies`).

    :param rnn: a 1-layer unidirectional ``nn.GRU`` with biases, ``batch_first=False``.
    :param inputs: ``(T, B, F)``.
    :param h0: ``(1, B, H)``.
    :return: output ``(T, B, H)`` and final hidden state ``(1, B, H)``, as ``nn.GRU`` returns them.
    """
    out, hn = FastGRUFunction.apply(inputs, h0[0], rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0)
    return out, hn.unsqueeze(0)
