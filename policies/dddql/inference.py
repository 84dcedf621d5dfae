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
from collections.abc import Callable, Iterator, Mapping
from functools import lru_cache
from typing import cast

import numpy as np
import torch
from threadpoolctl import ThreadpoolController

from sim.team import Team

from .checkpoint import TEAMS
from .features import N_CHANNELS, WINDOW, Features
from .network import DuelingQNet

KERNEL, STRIDE, PAD = 3, 2, 1
SMALL_BATCH = 32  # rows (agents x episodes) up to which a decision runs the numpy copy
# rows per network up to which the largest product (conv features -> hidden, 0.5 MB of weights)
# runs as matrix-vector products: a matrix product packs the whole weight matrix first, which
# for a fleet's 2 rows per team cost twice the arithmetic (90 us against 40 us)
VECTOR_ROWS = 4

# (views (B, 18, 15, 15) uint8, scalars (B, 4) float32) -> (B, 8) Q-values
QFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]
# (features of E episodes, (N,) team of each agent) -> (E, N, 8) Q-values of every agent
FleetQFunction = Callable[[Features, np.ndarray], np.ndarray]


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(np.float32)


def _out_side(side: int) -> int:
    return (side + 2 * PAD - KERNEL) // STRIDE + 1


@lru_cache(maxsize=8)
def _patch_index(side: int, channels: int, channels_last: bool) -> np.ndarray:
    """(positions, taps) flat indices into one zero-padded sample, in the tap order of
    :class:`NumpyQNets` weights: channel-major (c, kh, kw) for a channels-first sample, (kh, kw,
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


class NumpyQNets:
    """Q(s, .) of T :class:`DuelingQNet` of one shape side by side (a fleet's team networks),
    evaluated with numpy: each layer is one stacked product for all T, so a fleet decision
    pays each layer's call overheads once rather than once per team."""

    # (T, ...) per layer, set in __init__ from the keys of _numpy_layers (shapes there)
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    w_mix_conv: np.ndarray
    w_mix_scalars: np.ndarray
    b_mix: np.ndarray
    w_q: np.ndarray
    b_q: np.ndarray

    def __init__(self, nets: list[DuelingQNet]):
        layers = [_numpy_layers(net) for net in nets]
        if len({tuple(w.shape for w in layer.values()) for layer in layers}) != 1:
            raise ValueError("networks stacked for one numpy pass must have the same shape")
        for key in layers[0]:  # (T, ...) per weight; biases (T, 1, units) broadcast over rows
            stacked = np.stack([layer[key] for layer in layers])
            setattr(self, key, stacked[:, None] if key.startswith("b") else stacked)
        self.channels = self.w1.shape[2]
        self.w_mix_conv_rows = np.ascontiguousarray(self.w_mix_conv.transpose(0, 2, 1))  # (T, hidden, n)
        self.index1 = _patch_index(WINDOW, N_CHANNELS, channels_last=False)
        self.index2 = _patch_index(_out_side(WINDOW), self.channels, channels_last=True)

    def __call__(self, views: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        """(T, B, 18, 15, 15) uint8 views and (T, B, n_scalars) scalars, network t's rows at
        t -> (T, B, 8) float32 Q-values."""
        teams, batch = views.shape[:2]
        rows = teams * batch
        x = _padded(views.reshape(rows, *views.shape[2:]), channels_last=False)
        patches = np.take(x, self.index1, axis=1).astype(np.float32)  # (T*B, 64, taps)
        h1 = patches.reshape(teams, -1, patches.shape[2]) @ self.w1  # (T, B*64, C)
        h1 += self.b1
        np.maximum(h1, 0.0, out=h1)
        side1 = _out_side(WINDOW)
        h1 = _padded(h1.reshape(rows, side1, side1, self.channels), channels_last=True)
        patches = np.take(h1, self.index2, axis=1)  # (T*B, 16, taps)
        h2 = patches.reshape(teams, -1, patches.shape[2]) @ self.w2  # (T, B*16, C)
        h2 += self.b2
        np.maximum(h2, 0.0, out=h2)
        if batch <= VECTOR_ROWS:  # (T, 1, hidden, n) @ (T, B, n, 1): one matrix-vector each
            hidden = (self.w_mix_conv_rows[:, None] @ h2.reshape(teams, batch, -1, 1))[..., 0]
        else:
            hidden = h2.reshape(teams, batch, -1) @ self.w_mix_conv
        hidden += scalars.astype(np.float32, copy=False) @ self.w_mix_scalars
        hidden += self.b_mix
        np.maximum(hidden, 0.0, out=hidden)
        q = hidden @ self.w_q
        q += self.b_q
        return q


def _numpy_layers(net: DuelingQNet) -> dict[str, np.ndarray]:
    """One network's weights rearranged for :class:`NumpyQNets`: products take rows on the
    left, conv1 reads uint8 (its 1/255 goes into the weights), conv2 reads channels-last."""
    # indexing a Sequential gives a bare Module: these are the layers DuelingQNet builds
    conv1 = cast(torch.nn.Conv2d, net.trunk[0])
    conv2 = cast(torch.nn.Conv2d, net.trunk[2])
    mix = cast(torch.nn.Linear, net.mix[0])
    assert conv1.bias is not None and conv2.bias is not None  # built with bias=True (the default)
    channels = conv1.out_channels
    side2 = _out_side(_out_side(WINDOW))
    mix_w = _numpy(mix.weight)  # (hidden, C * side2^2 + scalars)
    n_conv = channels * side2 * side2
    # torch flattens conv2's output channel-major (c, y, x); ours is (y, x, c)
    conv_part = mix_w[:, :n_conv].reshape(-1, channels, side2, side2).transpose(0, 2, 3, 1)
    # Q = V + A - mean(A) is linear in the hidden layer: one (hidden, 8) product gives it
    value_w, advantage_w = _numpy(net.value.weight), _numpy(net.advantage.weight)
    value_b, advantage_b = _numpy(net.value.bias), _numpy(net.advantage.bias)
    return {
        "w1": (_numpy(conv1.weight).reshape(channels, -1) / np.float32(255.0)).T.copy(),
        "b1": _numpy(conv1.bias),
        "w2": _numpy(conv2.weight).transpose(0, 2, 3, 1).reshape(channels, -1).T.copy(),
        "b2": _numpy(conv2.bias),
        "w_mix_conv": conv_part.reshape(mix_w.shape[0], -1).T.copy(),
        "w_mix_scalars": mix_w[:, n_conv:].T.copy(),
        "b_mix": _numpy(mix.bias),
        "w_q": (value_w + advantage_w - advantage_w.mean(axis=0)).T.copy(),  # (hidden, 8)
        "b_q": value_b + advantage_b - advantage_b.mean(),
    }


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
        self.small = NumpyQNets([net])
        self.large = torch_q(net.eval(), one_thread=True)

    def __call__(self, views: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        """(B, 18, 15, 15) uint8 views and (B, 4) scalars -> (B, 8) Q-values."""
        if len(views) > SMALL_BATCH:
            return self.large(views, scalars)
        return self.small(views[None], scalars[None])[0]


def team_q_values(
    q_functions: Mapping[str, QFunction], features: Features, team: np.ndarray
) -> np.ndarray:
    """(E, N, 8) Q-values of every agent from its team's network."""
    n_envs, n_agents = features.views.shape[:2]
    q = np.zeros((n_envs, n_agents, 8), np.float32)
    for name, agents in team_members(team):
        if name not in q_functions:
            continue
        views = features.views[:, agents].reshape(-1, *features.views.shape[2:])
        scalars = features.scalars[:, agents].reshape(-1, features.scalars.shape[2])
        q[:, agents] = q_functions[name](views, scalars).reshape(n_envs, -1, 8)
    return q


def team_members(team: np.ndarray) -> list[tuple[str, slice | np.ndarray]]:
    """Each team present in the fleet with its agents: a slice where they are contiguous (the
    usual fleet order), so that selecting them copies nothing."""
    return _team_members(tuple(int(t) for t in team))


@lru_cache(maxsize=64)
def _team_members(team: tuple[int, ...]) -> list[tuple[str, slice | np.ndarray]]:
    codes = np.array(team)
    members: list[tuple[str, slice | np.ndarray]] = []
    for name in TEAMS:
        agents = np.flatnonzero(codes == Team.from_label(name))
        if len(agents) == 0:
            continue
        contiguous = agents[-1] - agents[0] + 1 == len(agents)
        members.append((name, slice(int(agents[0]), int(agents[-1]) + 1) if contiguous else agents))
    return members


class FleetDecision:
    """Every agent's Q-values for a decision, from the team networks. A fleet's few agents with
    equal team sizes go through both networks in one stacked numpy pass; anything else (large
    batches, uneven teams) goes team by team through :class:`DecisionNet`."""

    def __init__(self, networks: dict[str, DuelingQNet]):
        self.per_team = {team: DecisionNet(net) for team, net in networks.items()}
        self.teams = [team for team in TEAMS if team in networks]
        shapes = {tuple(p.shape for p in networks[team].parameters()) for team in self.teams}
        self.stacked = NumpyQNets([networks[team] for team in self.teams]) if len(shapes) == 1 else None

    def __call__(self, features: Features, team: np.ndarray) -> np.ndarray:
        """(E, N, 8) Q-values of every agent from its team's network."""
        members = team_members(team)
        n_envs = features.views.shape[0]
        sizes = {_count(agents, len(team)) for _, agents in members}
        rows = n_envs * max(sizes, default=0)  # per team, when the teams are equal
        if (self.stacked is None or [name for name, _ in members] != self.teams
                or len(sizes) != 1 or rows > SMALL_BATCH):
            return team_q_values(self.per_team, features, team)
        tiled = _tiled(members, len(team))  # the usual fleet order: no copies at E = 1
        teams = len(members)
        views = _by_team(features.views, members, tiled).reshape(teams, rows, *features.views.shape[2:])
        q_teams = self.stacked(views, _by_team(features.scalars, members, tiled).reshape(teams, rows, -1))
        if tiled:
            return q_teams.reshape(teams, n_envs, -1, 8).swapaxes(0, 1).reshape(n_envs, len(team), 8)
        q = np.empty((n_envs, len(team), 8), np.float32)
        for (_, agents), q_team in zip(members, q_teams, strict=True):
            q[:, agents] = q_team.reshape(n_envs, -1, 8)
        return q


def _tiled(members: list[tuple[str, slice | np.ndarray]], n_agents: int) -> bool:
    """True where the teams' agents are contiguous slices one after another, covering all."""
    start = 0
    for _, agents in members:
        if not isinstance(agents, slice) or agents.start != start:
            return False
        start = agents.stop
    return start == n_agents


def _by_team(array: np.ndarray, members: list[tuple[str, slice | np.ndarray]], tiled: bool) -> np.ndarray:
    """(E, N, ...) per agent -> (T, E, n, ...) per team of equal size n: a view where the teams
    tile the agents in order (``tiled``, see :func:`_tiled`), else a stacked copy."""
    if tiled:
        n_envs, teams = array.shape[0], len(members)
        return array.reshape(n_envs, teams, -1, *array.shape[2:]).swapaxes(0, 1)
    return np.stack([array[:, agents] for _, agents in members])


def _count(agents: slice | np.ndarray, n_agents: int) -> int:
    return len(range(n_agents)[agents]) if isinstance(agents, slice) else len(agents)


def torch_q(net: torch.nn.Module, one_thread: bool = False) -> QFunction:
    """A torch network as a QFunction (no autograd), e.g. the online network in training;
    ``one_thread``: run it on one torch thread, as decisions do."""

    def q(views: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        with one_torch_thread() if one_thread else contextlib.nullcontext(), torch.inference_mode():
            return net(torch.from_numpy(views), torch.from_numpy(scalars)).numpy()

    return q


@lru_cache(maxsize=1)
def _blas_libraries() -> list:
    """numpy's BLAS libraries (threadpoolctl inspects the loaded ones once: milliseconds)."""
    return ThreadpoolController().select(user_api="blas").lib_controllers


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's BLAS on one thread (about 5 us to enter and leave): OpenBLAS splits even a
    fleet decision's small products over both cores, and next to another busy process the
    decision took 1.13 ms that way against 1.02 ms on one thread."""
    libraries = _blas_libraries()
    before = [library.num_threads for library in libraries]
    for library in libraries:
        library.set_num_threads(1)
    try:
        yield
    finally:
        for library, threads in zip(libraries, before, strict=True):
            library.set_num_threads(threads)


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
