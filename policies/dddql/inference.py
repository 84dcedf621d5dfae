"""The trained Q-networks' forward pass in numpy, for decisions of a few agents at a time.

A fleet decision runs a handful of agents through two small networks. In torch each of the
~15 operators of a forward costs a dispatcher round trip (5-10 us) and, right after the
features have run, cache misses in its own code and data, so the arithmetic (0.6 M multiply-adds
per agent) is a small part of the time. Here both convolutions are an index gather
(im2col with precomputed indices) and one BLAS matmul each, on weights rearranged once when a
checkpoint is loaded; the same float32 maths as torch up to the order of summation.

Training and the replay keep the torch network; this is only its inference copy, used up to
``SMALL_BATCH`` rows. Larger batches (evaluating 100 episodes at once) go to torch on one
thread: there numpy's multi-threaded BLAS, next to another busy process, was 6x slower.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from functools import lru_cache

import numpy as np
import torch

from .features import N_CHANNELS, WINDOW
from .network import DuelingQNet

KERNEL, STRIDE, PAD = 3, 2, 1
SMALL_BATCH = 32  # rows (agents x episodes) up to which a decision runs the numpy copy

# (views (B, 18, 15, 15) uint8, scalars (B, 4) float32) -> (B, 8) Q-values
QFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(np.float32)


def _out_side(side: int) -> int:
    return (side + 2 * PAD - KERNEL) // STRIDE + 1


@lru_cache(maxsize=8)
def _patch_index(side: int, channels: int, channels_last: bool) -> np.ndarray:
    """(positions, taps) flat indices into one zero-padded sample, in the tap order of
    :meth:`NumpyQNet` weights: channel-major (c, kh, kw) for a channels-first sample, (kh, kw,
    c) for a channels-last one."""
    padded, out = side + 2 * PAD, _out_side(side)
    rows = np.arange(out)[:, None] * STRIDE + np.arange(KERNEL)[None, :]  # (out, k)
    r = rows[:, None, :, None]  # (oy, ox, kh, kw)
    c = rows[None, :, None, :]
    spatial = (r * padded + c).reshape(out * out, KERNEL * KERNEL)  # (P, k*k)
    plane = padded * padded
    if channels_last:
        return (spatial[:, :, None] * channels + np.arange(channels)).reshape(out * out, -1)
    return (np.arange(channels)[None, :, None] * plane + spatial[:, None, :]).reshape(out * out, -1)


class NumpyQNet:
    """Q(s, .) of one :class:`DuelingQNet`, evaluated with numpy (same inputs and outputs)."""

    def __init__(self, net: DuelingQNet):
        conv1, conv2, mix = net.trunk[0], net.trunk[2], net.mix[0]
        channels = conv1.out_channels
        self.channels = channels
        # conv1 reads uint8 / 255: the scale goes into its weights
        self.w1 = (_numpy(conv1.weight).reshape(channels, -1) / np.float32(255.0)).T.copy()
        self.b1 = _numpy(conv1.bias)
        # conv2 reads conv1's output channels-last: taps ordered (kh, kw, c)
        self.w2 = _numpy(conv2.weight).transpose(0, 2, 3, 1).reshape(channels, -1).T.copy()
        self.b2 = _numpy(conv2.bias)
        # torch flattens conv2's output channel-major (c, y, x); ours is (y, x, c)
        side2 = _out_side(_out_side(WINDOW))
        mix_w = _numpy(mix.weight)  # (hidden, C * side2^2 + scalars)
        n_conv = channels * side2 * side2
        conv_part = mix_w[:, :n_conv].reshape(-1, channels, side2, side2).transpose(0, 2, 3, 1)
        self.w_mix_conv = conv_part.reshape(mix_w.shape[0], -1).T.copy()
        self.w_mix_scalars = mix_w[:, n_conv:].T.copy()
        self.b_mix = _numpy(mix.bias)
        # Q = V + A - mean(A) is linear in the hidden layer: one (hidden, 8) product gives it
        value_w, advantage_w = _numpy(net.value.weight), _numpy(net.advantage.weight)
        value_b, advantage_b = _numpy(net.value.bias), _numpy(net.advantage.bias)
        self.w_q = (value_w + advantage_w - advantage_w.mean(axis=0)).T.copy()  # (hidden, 8)
        self.b_q = value_b + advantage_b - advantage_b.mean()
        self.index1 = _patch_index(WINDOW, N_CHANNELS, channels_last=False)
        self.index2 = _patch_index(_out_side(WINDOW), channels, channels_last=True)

    def __call__(self, views: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        """(B, 18, 15, 15) uint8 views and (B, 4) scalars -> (B, 8) float32 Q-values."""
        batch = views.shape[0]
        x = _padded(views, channels_last=False)  # (B, C*(W+2)^2) uint8
        h1 = np.take(x, self.index1, axis=1).astype(np.float32) @ self.w1  # (B, 64, 32)
        h1 += self.b1
        np.maximum(h1, 0.0, out=h1)
        side1 = _out_side(WINDOW)
        h1 = _padded(h1.reshape(batch, side1, side1, self.channels), channels_last=True)
        h2 = np.take(h1, self.index2, axis=1) @ self.w2  # (B, 16, 32)
        h2 += self.b2
        np.maximum(h2, 0.0, out=h2)
        hidden = h2.reshape(batch, -1) @ self.w_mix_conv
        hidden += scalars.astype(np.float32, copy=False) @ self.w_mix_scalars
        hidden += self.b_mix
        np.maximum(hidden, 0.0, out=hidden)
        q = hidden @ self.w_q
        q += self.b_q
        return q


def _padded(x: np.ndarray, channels_last: bool) -> np.ndarray:
    """Zero-pad the two spatial axes by PAD and flatten each sample."""
    if channels_last:  # (B, H, W, C)
        b, h, w, c = x.shape
        out = np.zeros((b, h + 2 * PAD, w + 2 * PAD, c), x.dtype)
        out[:, PAD:-PAD, PAD:-PAD] = x
    else:  # (B, C, H, W)
        b, c, h, w = x.shape
        out = np.zeros((b, c, h + 2 * PAD, w + 2 * PAD), x.dtype)
        out[:, :, PAD:-PAD, PAD:-PAD] = x
    return out.reshape(b, -1)


class DecisionNet:
    """A team's network for decisions: the numpy copy for a fleet's few agents, torch on one
    thread for large batches. Both compute the same float32 function up to summation order."""

    def __init__(self, net: DuelingQNet):
        self.small = NumpyQNet(net)
        self.large = torch_q(net.eval(), one_thread=True)

    def __call__(self, views: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        """(B, 18, 15, 15) uint8 views and (B, 4) scalars -> (B, 8) Q-values."""
        return (self.small if len(views) <= SMALL_BATCH else self.large)(views, scalars)


def torch_q(net: torch.nn.Module, one_thread: bool = False) -> QFunction:
    """A torch network as a QFunction (no autograd), e.g. the online network in training;
    ``one_thread``: run it on one torch thread, as decisions do."""

    def q(views: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        with one_torch_thread() if one_thread else contextlib.nullcontext(), torch.inference_mode():
            return net(torch.from_numpy(views), torch.from_numpy(scalars)).numpy()

    return q


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """torch on one thread: a second one only waits on this 2-core machine, and with another
    busy process a decision took 50 ms on two threads against 1.3 ms on one."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
