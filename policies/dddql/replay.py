"""Proportional prioritized replay (Schaul et al. 2016) with a vectorised sum tree.

Memory: a transition refers to its state and next state by index into a ring of stored
states, so each agent-step's features (18 x 15 x 15 uint8 + 4 scalars + an 8-bit move mask,
about 4.1 kB) are stored once, not twice. One million transitions take about 4 GB.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypedDict

import numpy as np

from .features import N_CHANNELS, N_SCALARS, WINDOW, Features


class SumTree:
    """Binary sum tree over ``capacity`` leaves; batched updates and stratified sampling."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.leaf0 = 1 << int(np.ceil(np.log2(max(capacity, 2))))
        self.nodes = np.zeros(2 * self.leaf0)  # node 1 is the root; leaves start at leaf0

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def leaves(self, index: np.ndarray) -> np.ndarray:
        return self.nodes[self.leaf0 + np.asarray(index)]

    def update(self, index: np.ndarray, priority: np.ndarray) -> None:
        """Set leaf priorities (the last write wins for repeated indices) and fix the sums."""
        node = self.leaf0 + np.asarray(index, np.int64)
        self.nodes[node] = priority
        node = np.unique(node // 2)
        while node[0] >= 1:
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1]
            if node[0] == 1:
                break
            node = np.unique(node // 2)

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Leaf index whose cumulative-priority interval contains each mass in [0, total)."""
        mass = np.asarray(mass, float).copy()
        node = np.ones(mass.shape, np.int64)
        while node[0] < self.leaf0:
            left = 2 * node
            go_right = mass >= self.nodes[left]
            mass = np.where(go_right, mass - self.nodes[left], mass)
            node = np.where(go_right, left + 1, left)
        return np.minimum(node - self.leaf0, self.capacity - 1)


class ReplayState(TypedDict):
    """A :class:`PrioritizedReplay`'s contents, as :meth:`PrioritizedReplay.state_dict` gives
    them (saved as one npz): its rings, the sum tree's nodes and the counters."""

    views: np.ndarray
    scalars: np.ndarray
    valid: np.ndarray
    state_index: np.ndarray
    next_index: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    tree: np.ndarray
    max_priority: float
    size: int
    next: int
    state_next: int


class PrioritizedReplay:
    """One team's replay: states ring + transitions ring + sum tree over transitions."""

    def __init__(self, capacity: int, alpha: float = 0.2, eps: float = 1e-3, seed: int = 0,
                 n_scalars: int = N_SCALARS):
        self.capacity, self.alpha, self.eps = capacity, alpha, eps
        # a transition is added one step after its state, so keep a little more state history
        self.state_capacity = capacity + 4096
        self.views = np.zeros((self.state_capacity, N_CHANNELS, WINDOW, WINDOW), np.uint8)
        self.scalars = np.zeros((self.state_capacity, n_scalars), np.float16)
        self.valid = np.zeros((self.state_capacity, 8), bool)
        self.state_next = 0
        self.state_index = np.zeros(capacity, np.int64)
        self.next_index = np.zeros(capacity, np.int64)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, bool)
        self.tree = SumTree(capacity)
        self.max_priority = 1.0
        self.size = 0
        self.next = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add_states(self, views: np.ndarray, scalars: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Store (B, ...) states; returns their indices."""
        index = (self.state_next + np.arange(len(views))) % self.state_capacity
        self.views[index], self.scalars[index], self.valid[index] = views, scalars, valid
        self.state_next = int((self.state_next + len(views)) % self.state_capacity)
        return index

    def add(self, state: np.ndarray, action: np.ndarray, reward: np.ndarray,
            done: np.ndarray, next_state: np.ndarray, td_error: np.ndarray | None = None) -> None:
        """Add transitions (indices into the state ring) at the current max priority, or at
        the priority of ``td_error`` where the sender measured one (an Ape-X actor)."""
        index = (self.next + np.arange(len(state))) % self.capacity
        self.state_index[index], self.next_index[index] = state, next_state
        self.action[index], self.reward[index], self.done[index] = action, reward, done
        if td_error is None:
            self.tree.update(index, np.full(len(index), self.max_priority**self.alpha))
        elif len(index):
            self.update_priorities(index, td_error)
        self.next = int((self.next + len(index)) % self.capacity)
        self.size = min(self.size + len(index), self.capacity)

    def sample(self, batch: int, beta: float) -> dict[str, np.ndarray]:
        """A stratified proportional batch with normalised importance weights."""
        bounds = np.linspace(0.0, self.tree.total, batch + 1)
        mass = self.rng.uniform(bounds[:-1], bounds[1:])
        index = self.tree.find(np.minimum(mass, np.nextafter(self.tree.total, 0)))
        probability = self.tree.leaves(index) / self.tree.total
        weight = (self.size * np.maximum(probability, 1e-12)) ** (-beta)
        weight /= weight.max()
        s, s2 = self.state_index[index], self.next_index[index]
        return {
            "index": index, "weight": weight.astype(np.float32),
            "views": self.views[s], "scalars": self.scalars[s],
            "action": self.action[index], "reward": self.reward[index], "done": self.done[index],
            "next_views": self.views[s2], "next_scalars": self.scalars[s2],
            "next_valid": self.valid[s2],
        }

    def update_priorities(self, index: np.ndarray, td_error: np.ndarray) -> None:
        priority = np.abs(td_error) + self.eps
        self.max_priority = max(self.max_priority, float(priority.max()))
        self.tree.update(index, priority**self.alpha)

    def state_dict(self) -> ReplayState:
        """The arrays (not copies) and counters that :meth:`load_state_dict` restores."""
        return {
            "views": self.views, "scalars": self.scalars, "valid": self.valid,
            "state_index": self.state_index, "next_index": self.next_index,
            "action": self.action, "reward": self.reward, "done": self.done,
            "tree": self.tree.nodes, "max_priority": self.max_priority, "size": self.size,
            "next": self.next, "state_next": self.state_next,
        }

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore from the arrays of a saved :meth:`state_dict` (an ``np.load`` of its npz)."""
        for key in ("views", "scalars", "valid", "state_index", "next_index", "action",
                    "reward", "done"):
            getattr(self, key)[...] = state[key]
        self.tree.nodes[...] = state["tree"]
        self.max_priority = float(state["max_priority"])
        self.size, self.next = int(state["size"]), int(state["next"])
        self.state_next = int(state["state_next"])


class TransitionChunk:
    """What an Ape-X actor records in place of a replay (the same ``add_states``/``add`` calls):
    states under ids of its own, transitions pointing at them; :meth:`drain` hands over the
    transitions so far with just the states they point at."""

    def __init__(self) -> None:
        self._first_id = 0  # the id of the first state kept
        self._next_id = 0
        self._views: list[np.ndarray] = []
        self._scalars: list[np.ndarray] = []
        self._valid: list[np.ndarray] = []
        self._transitions: list[tuple[np.ndarray, ...]] = []

    def add_states(self, views: np.ndarray, scalars: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Keep (B, ...) states; returns their ids."""
        ids = self._next_id + np.arange(len(views))
        self._next_id += len(views)
        self._views.append(views.copy())
        self._scalars.append(scalars.copy())
        self._valid.append(valid.copy())
        return ids

    def add(self, state: np.ndarray, action: np.ndarray, reward: np.ndarray,
            done: np.ndarray, next_state: np.ndarray) -> None:
        """Record transitions between kept states (by id)."""
        self._transitions.append((state, action, reward, done, next_state))

    def drain(self, keep_from: int) -> dict[str, np.ndarray]:
        """The transitions recorded since the last drain, their ``state``/``next_state``
        re-numbered into the ``views``/``scalars``/``valid`` rows sent with them; states older
        than ``keep_from`` (which no later transition can point at) are dropped."""
        views, scalars, valid = (np.concatenate(b) for b in (self._views, self._scalars, self._valid))
        state, action, reward, done, next_state = (
            np.concatenate(parts) for parts in zip(*self._transitions, strict=True)
        ) if self._transitions else (np.zeros(0, np.int64), np.zeros(0, np.int64),
                                     np.zeros(0, np.float32), np.zeros(0, bool),
                                     np.zeros(0, np.int64))
        sent = np.unique(np.concatenate([state, next_state]))
        rows = sent - self._first_id
        chunk = {"views": views[rows], "scalars": scalars[rows], "valid": valid[rows],
                 "state": np.searchsorted(sent, state), "next_state": np.searchsorted(sent, next_state),
                 "action": action, "reward": reward, "done": done}
        kept = slice(keep_from - self._first_id, None)
        self._views, self._scalars, self._valid = [views[kept]], [scalars[kept]], [valid[kept]]
        self._first_id, self._transitions = keep_from, []
        return chunk


def features_rows(features: Features, agents: np.ndarray) -> tuple[np.ndarray, ...]:
    """Flatten the given agents' features to (E * len(agents), ...) rows, episode-major."""
    assert features.valid is not None  # stored states keep their masks (built with_valid)
    views = features.views[:, agents].reshape(-1, N_CHANNELS, WINDOW, WINDOW)
    scalars = features.scalars[:, agents].reshape(-1, features.scalars.shape[2])
    valid = features.valid[:, agents].reshape(-1, 8)
    return views, scalars, valid
