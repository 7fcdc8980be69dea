"""Mamba's selective scan, y_t = C_t · h_t with h_t = exp(Δ_t A) ⊙ h_{t-1} + (Δ_t x_t) B_t, per device.

`selective_scan(x, dt, A, b, c)` runs
* on CUDA with `mamba_ssm` installed: its fused kernel;
* on CPU in float32 (bfloat16 inputs, as autocast gives them, computed in float32): the numba kernels
  below. Each sequence's state (N, d_inner) stays in cache; the (B, T, d_inner, N) tensors a plain
  PyTorch scan materialises several times per block never exist. The backward recomputes the states
  of one sequence at a time (a (T + 1, N, d_inner) buffer per thread) and runs the adjoint
  recurrence. exp is a polynomial inlined into the loops (`_exp_nonpositive`, relative error below
  2e-7), which vectorise with it, since numba's exp is a scalar libm call that cost 5x the rest;
* elsewhere (CUDA without mamba_ssm, other dtypes): `reference_scan`, a chunked scan in PyTorch.
The three agree to float32 rounding (tests/test_models.py).

Without autograd on CPU (training's rollout passes), a Mamba mixer runs `conv_silu` and `gated_scan`:
the elementwise work around the scan (SiLU, softplus, the D skip, the gate), which torch does in a
dozen passes over (B, T, d_inner) tensors, happens inside two kernels, in the same loops.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

try:  # the CUDA kernels; optional
    from mamba_ssm.ops.selective_scan_interface import selective_scan_fn
except ImportError:  # pragma: no cover - depends on the installation
    selective_scan_fn = None

_LOG2E = np.float32(1.4426950408889634)
_LN2_HI = np.float32(0.693359375)  # ln 2 in two parts (Cody-Waite), so k·ln 2 is exact in float32
_LN2_LO = np.float32(-2.12194440e-4)


@numba.njit(fastmath=True, cache=True, inline="always")
def _exp_nonpositive(z: np.float32) -> np.float32:
    """exp(z) for float32 z <= 0: 2^k · p(r), r = z - k ln 2, with 2^k built from its bits. Scalar and
    inlined, so a loop that calls it vectorises with the exp in registers."""
    v = max(z, np.float32(-87.0))  # below: exp underflows float32 anyway
    k = np.int32(v * _LOG2E - np.float32(0.5))  # round(v / ln 2) for v <= 0
    kf = np.float32(k)
    r = v - kf * _LN2_HI - kf * _LN2_LO  # |r| <= ln 2 / 2
    p = np.float32(1.9875691500e-4)  # Cephes' expf polynomial
    p = p * r + np.float32(1.3981999507e-3)
    p = p * r + np.float32(8.3334519073e-3)
    p = p * r + np.float32(4.1665795894e-2)
    p = p * r + np.float32(1.6666665459e-1)
    p = p * r + np.float32(5.0000001201e-1)
    two_to_k = np.int32((k + np.int32(127)) << np.int32(23)).view(np.float32)
    return (p * r * r + r + np.float32(1.0)) * two_to_k


@numba.njit(fastmath=True, cache=True, inline="always")
def _sigmoid(v: np.float32) -> np.float32:
    """1 / (1 + exp(-v)) from exp(-|v|) <= 1, so nothing overflows."""
    e = _exp_nonpositive(-abs(v))
    return (np.float32(1.0) if v >= 0 else e) / (np.float32(1.0) + e)


@numba.njit(fastmath=True, cache=True, inline="always")
def _softplus(v: np.float32) -> np.float32:
    """log(1 + exp(v)) = max(v, 0) + log1p(e), e = exp(-|v|); log1p(e) = 2 atanh(u), u = e / (2 + e) <= 1/3."""
    e = _exp_nonpositive(-abs(v))
    u = e / (np.float32(2.0) + e)
    u2 = u * u
    series = np.float32(1 / 15)  # the next term, u^16 / 17, is below 1e-8
    series = series * u2 + np.float32(1 / 13)
    series = series * u2 + np.float32(1 / 11)
    series = series * u2 + np.float32(1 / 9)
    series = series * u2 + np.float32(1 / 7)
    series = series * u2 + np.float32(1 / 5)
    series = series * u2 + np.float32(1 / 3)
    series = series * u2 + np.float32(1.0)
    return max(v, np.float32(0.0)) + np.float32(2.0) * u * series


@numba.njit(fastmath=True, cache=True, inline="always")
def _scan_frame(h, delta, drive, a_t, b_t, c_t, row):  # pragma: no cover - compiled
    """One frame: h (N, D) <- exp(Δ A) ⊙ h + drive B_t, then row (D,) += C_t · h; b_t, c_t (N,)."""
    for n in range(h.shape[0]):
        hn, an = h[n], a_t[n]
        bn, cn = b_t[n], c_t[n]
        for d in range(h.shape[1]):
            hn[d] = _exp_nonpositive(delta[d] * an[d]) * hn[d] + drive[d] * bn
            row[d] += hn[d] * cn


@numba.njit(parallel=True, fastmath=True, cache=True)
def _forward_cpu(dt, x, a_t, b, c, y):  # pragma: no cover - compiled
    """y (B, T, D) from dt, x (B, T, D), a_t = A transposed (N, D), b, c (B, T, N); one sequence per task."""
    batch, frames, width = x.shape
    states = a_t.shape[0]
    for s in numba.prange(batch):
        h = np.zeros((states, width), np.float32)
        drive = np.empty(width, np.float32)
        for t in range(frames):
            delta, row = dt[s, t], y[s, t]
            for d in range(width):
                drive[d] = delta[d] * x[s, t, d]
                row[d] = 0.0
            _scan_frame(h, delta, drive, a_t, b[s, t], c[s, t], row)


@numba.njit(parallel=True, fastmath=True, cache=True)
def _backward_cpu(dt, x, a_t, b, c, grad_y, grad_dt, grad_x, grad_a_t, grad_b, grad_c):  # pragma: no cover
    """Gradients of sum(grad_y · y) (shapes as the inputs; grad_a_t per sequence: (B, N, D))."""
    batch, frames, width = x.shape
    states = a_t.shape[0]
    for s in numba.prange(batch):
        h = np.zeros((frames + 1, states, width), np.float32)  # h[t + 1] = state after frame t
        for t in range(frames):
            delta = dt[s, t]
            for n in range(states):
                an, bn = a_t[n], b[s, t, n]
                for d in range(width):
                    h[t + 1, n, d] = _exp_nonpositive(delta[d] * an[d]) * h[t, n, d] + delta[d] * x[s, t, d] * bn
        adjoint = np.zeros((states, width), np.float32)  # a_{t+1} ⊙ dL/dh_{t+1}
        to_drive = np.empty(width, np.float32)  # dL/d(Δ_t x_t)
        to_log_decay = np.empty(width, np.float32)  # dL/dΔ_t through exp(Δ_t A)
        for t in range(frames - 1, -1, -1):
            delta = dt[s, t]
            xs, gy = x[s, t], grad_y[s, t]
            to_drive[:] = 0.0
            to_log_decay[:] = 0.0
            for n in range(states):
                an = a_t[n]
                bn, cn = b[s, t, n], c[s, t, n]
                gc = np.float32(0.0)
                gb = np.float32(0.0)
                for d in range(width):
                    decay = _exp_nonpositive(delta[d] * an[d])
                    gc += gy[d] * h[t + 1, n, d]
                    g = adjoint[n, d] + gy[d] * cn  # dL/dh_t
                    to_drive[d] += g * bn
                    gb += g * delta[d] * xs[d]
                    q = g * decay * h[t, n, d]  # dL/d(Δ_t A) elementwise
                    to_log_decay[d] += q * an[d]
                    grad_a_t[s, n, d] += q * delta[d]
                    adjoint[n, d] = decay * g
                grad_c[s, t, n] = gc
                grad_b[s, t, n] = gb
            for d in range(width):
                grad_dt[s, t, d] = to_log_decay[d] + to_drive[d] * xs[d]
                grad_x[s, t, d] = to_drive[d] * delta[d]


@numba.njit(parallel=True, fastmath=True, cache=True)
def _conv_silu_cpu(xz, w_t, bias, out):  # pragma: no cover - compiled
    """out (B, T, D) = SiLU of the causal depthwise convolution of xz[..., :D], taps w_t (K, D)."""
    batch, frames, width = out.shape
    taps = w_t.shape[0]
    for s in numba.prange(batch):
        for t in range(frames):
            row = out[s, t]
            row[:] = bias
            for j in range(max(0, taps - 1 - t), taps):  # tap j sees frame t - (K - 1) + j
                src = xz[s, t - (taps - 1) + j]
                for d in range(width):
                    row[d] += w_t[j, d] * src[d]
            for d in range(width):
                row[d] *= _sigmoid(row[d])


@numba.njit(parallel=True, fastmath=True, cache=True)
def _gated_scan_cpu(x, xz, proj, dt_w_t, dt_bias, a_t, d_skip, y):  # pragma: no cover - compiled
    """y (B, T, D) = (scan + D x) * SiLU(z): Δ = softplus(proj[..., :R] @ dt_w_t + dt_bias), B and C the
    next 2 N columns of proj (B, T, R + 2N), z = xz[..., D:]; the scan's frames as _forward_cpu's."""
    batch, frames, width = x.shape
    rank, states = dt_w_t.shape[0], a_t.shape[0]
    for s in numba.prange(batch):
        h = np.zeros((states, width), np.float32)
        delta = np.empty(width, np.float32)
        drive = np.empty(width, np.float32)
        for t in range(frames):
            p, xs, row = proj[s, t], x[s, t], y[s, t]
            delta[:] = dt_bias
            for j in range(rank):
                pj = p[j]
                for d in range(width):
                    delta[d] += pj * dt_w_t[j, d]
            for d in range(width):
                delta[d] = _softplus(delta[d])
                drive[d] = delta[d] * xs[d]
                row[d] = d_skip[d] * xs[d]
            _scan_frame(h, delta, drive, a_t, p[rank : rank + states], p[rank + states :], row)
            for d in range(width):
                gate = xz[s, t, width + d]
                row[d] *= gate * _sigmoid(gate)


def kernel_threads() -> int:
    """Threads for the numba kernels: torch's thread count, at most numba's."""
    return max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))


class _CPUScan(torch.autograd.Function):
    """The numba kernels as an autograd function; saves only its (B, T, D) and (B, T, N) inputs."""

    @staticmethod
    def forward(ctx, x, dt, A, b, c):
        x, dt, b, c = (v.detach().contiguous() for v in (x, dt, b, c))
        a_t = A.detach().t().contiguous()  # (N, D)
        y = torch.empty_like(x)
        numba.set_num_threads(kernel_threads())
        _forward_cpu(dt.numpy(), x.numpy(), a_t.numpy(), b.numpy(), c.numpy(), y.numpy())
        ctx.save_for_backward(x, dt, a_t, b, c)
        return y

    @staticmethod
    def backward(ctx, grad_y):
        x, dt, a_t, b, c = ctx.saved_tensors
        grad_x, grad_dt = torch.empty_like(x), torch.empty_like(x)
        grad_b, grad_c = torch.empty_like(b), torch.empty_like(c)
        grad_a_t = torch.zeros(x.shape[0], *a_t.shape, dtype=x.dtype)  # one (N, D) per sequence
        numba.set_num_threads(kernel_threads())
        _backward_cpu(
            dt.numpy(),
            x.numpy(),
            a_t.numpy(),
            b.numpy(),
            c.numpy(),
            grad_y.contiguous().numpy(),
            grad_dt.numpy(),
            grad_x.numpy(),
            grad_a_t.numpy(),
            grad_b.numpy(),
            grad_c.numpy(),
        )
        return grad_x, grad_dt, grad_a_t.sum(0).t(), grad_b, grad_c


def _cpu_float32(*tensors: torch.Tensor) -> list[np.ndarray]:
    return [v.detach().float().contiguous().numpy() for v in tensors]


@torch.no_grad()
def conv_silu(xz: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """SiLU(conv1d(x, padding K - 1)[..., :T]) for x = xz[..., :D], on CPU without autograd: (B, T, D) float32.

    xz (B, T, 2D) is the in-projection; weight (D, 1, K) and bias (D,) the depthwise convolution's."""
    batch, frames, double = xz.shape
    out = torch.empty(batch, frames, double // 2)
    xz_, taps, bias_ = _cpu_float32(xz, weight[:, 0].t(), bias)
    numba.set_num_threads(kernel_threads())
    _conv_silu_cpu(xz_, taps, bias_, out.numpy())
    return out


@torch.no_grad()
def gated_scan(
    x: torch.Tensor,
    xz: torch.Tensor,
    proj: torch.Tensor,
    dt_weight: torch.Tensor,
    dt_bias: torch.Tensor,
    A: torch.Tensor,
    D: torch.Tensor,
) -> torch.Tensor:
    """The rest of a Mamba mixer before its out-projection, on CPU without autograd: (B, T, D) float32,
    (selective_scan(x, Δ, A, B, C) + D x) * SiLU(z) with Δ = softplus(proj[..., :R] @ dt_weight.T + dt_bias).

    One kernel instead of a dozen (B, T, D) tensors passing through memory: x (B, T, D) after the
    convolution, xz (B, T, 2D) holds z in its second half, proj (B, T, R + 2N) is x_proj(x) = (dt, B, C),
    dt_weight (D, R), A (D, N)."""
    y = torch.empty(x.shape)
    arrays = _cpu_float32(x, xz, proj, dt_weight.t(), dt_bias, A.t(), D)
    numba.set_num_threads(kernel_threads())
    _gated_scan_cpu(*arrays, y.numpy())
    return y


@torch.no_grad()
def chunked_scan(a: torch.Tensor, x: torch.Tensor, h0: torch.Tensor) -> torch.Tensor:
    """All states of h_t = a_t * h_{t-1} + x_t (elementwise) over dim 1, from h_{-1} = h0.

    a, x: (B, T, *S); h0: (B, *S); returns (B, T, *S). Time is cut into chunks of L ≈ sqrt(T): a scan
    from zero inside all chunks at once (L steps), then the chunk-entry states carried across chunks
    (T/L steps), each added with the cumulative decay inside its chunk. Products of a in (0, 1] only,
    so no overflow (unlike a log-space cumulative sum).
    """
    b, t, *shape = a.shape
    length = max(1, math.isqrt(t))
    chunks = -(-t // length)
    pad = chunks * length - t
    if pad:  # a = 1, x = 0 leave the state unchanged
        a = torch.cat([a, a.new_ones(b, pad, *shape)], dim=1)
        x = torch.cat([x, x.new_zeros(b, pad, *shape)], dim=1)
    a = a.reshape(b, chunks, length, *shape)
    x = x.reshape(b, chunks, length, *shape)
    h = torch.empty_like(x)  # (B, C, L, *S)
    acc = h[:, :, 0] = x[:, :, 0]
    for i in range(1, length):  # inside every chunk at once, from a zero state
        acc = h[:, :, i] = torch.addcmul(x[:, :, i], a[:, :, i], acc)
    decay = a.cumprod(dim=2)  # (B, C, L, *S): decay from the chunk's entry
    carry = h0
    for c in range(chunks):  # across chunks
        h[:, c].addcmul_(decay[:, c], carry.unsqueeze(1))
        carry = h[:, c, -1]
    return h.reshape(b, chunks * length, *shape)[:, :t]


class _LinearRecurrence(torch.autograd.Function):
    """h = chunked_scan(a, x, h0) with the adjoint recurrence as backward (saves only a and h)."""

    @staticmethod
    def forward(ctx, a: torch.Tensor, x: torch.Tensor, h0: torch.Tensor) -> torch.Tensor:
        h = chunked_scan(a, x, h0)
        ctx.save_for_backward(a, h, h0)
        return h

    @staticmethod
    def backward(ctx, grad_h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        a, h, h0 = ctx.saved_tensors
        # dL/dh_t (total) = g_t + a_{t+1} * dL/dh_{t+1}: the same recurrence, backwards in time.
        a_next = torch.cat([a[:, 1:], a.new_ones(a[:, :1].shape)], dim=1)
        grad = chunked_scan(a_next.flip(1), grad_h.flip(1), torch.zeros_like(h0)).flip(1)
        h_prev = torch.cat([h0.unsqueeze(1), h[:, :-1]], dim=1)
        return grad * h_prev, grad, a[:, 0] * grad[:, 0]


def reference_scan(
    x: torch.Tensor, dt: torch.Tensor, A: torch.Tensor, b: torch.Tensor, c: torch.Tensor
) -> torch.Tensor:
    """The selective scan in PyTorch, on any device and dtype (materialises (B, T, D, N) tensors)."""
    decay = torch.exp(dt.unsqueeze(-1) * A)  # (B, T, D, N)
    drive = (dt * x).unsqueeze(-1) * b.unsqueeze(2)  # (B, T, D, N)
    h = _LinearRecurrence.apply(decay, drive, drive.new_zeros(drive.shape[0], *drive.shape[2:]))
    return torch.einsum("btdn,btn->btd", h, c)  # (B, T, D)


def selective_scan(
    x: torch.Tensor, dt: torch.Tensor, A: torch.Tensor, b: torch.Tensor, c: torch.Tensor
) -> torch.Tensor:
    """y (B, T, D) from x, dt (B, T, D; dt > 0, after softplus), A (D, N; A < 0), b, c (B, T, N)."""
    if x.is_cuda and selective_scan_fn is not None:
        x, dt, b, c = (v.float() for v in (x, dt, b, c))  # one dtype for the kernel (autocast mixes them)
        y = selective_scan_fn(
            x.transpose(1, 2).contiguous(),
            dt.transpose(1, 2).contiguous(),
            A.float(),
            b.transpose(1, 2).contiguous(),
            c.transpose(1, 2).contiguous(),
        )
        return y.transpose(1, 2)
    if x.device.type == "cpu" and all(v.dtype in (torch.float32, torch.bfloat16) for v in (x, dt, A, b, c)):
        return _CPUScan.apply(*(v.float() for v in (x, dt, A, b, c)))  # bfloat16 (autocast): in float32
    return reference_scan(x, dt, A, b, c)
