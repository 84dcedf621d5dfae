"""Ground-truth trash for field-style missions: what the simulated boats' cameras see.

The planner never reads this world; it only gets the detections that :meth:`FieldWorld.detect`
makes. The mission driver advances it in continuous time, asks each boat's camera what it sees,
and lets each cleaner collect what lies under it.

Frame. Items are stored as fractional (row, col) cell coordinates of the site's grid (row 0
northmost, col 0 westmost, cell (r, c) centred on integer (r, c)); metres in the site's local
UTM-aligned frame are cell coordinates times the cell size. So docs/world.md's trash rules apply
verbatim with every distance scaled by the cell size: generation, wind and fluctuation come from
:class:`sim.trash.TrashField` and the shore push-back is :func:`sim.trash.keep_on_water`.

Time. One planner step (``step_seconds``) of drift is one simulator step. Each item has a
fluctuation *velocity* that is constant within a step and redrawn, U(-f, f) per axis, at each
step boundary (an eddy with a one-step correlation time). ``advance(dt)`` integrates
``(wind + fluctuation_k) * dt / step_seconds`` piecewise over the steps it spans, with the
clip + push-back after every piece. Hence:

* ``advance(step_seconds)`` from a step boundary is exactly docs/world.md's ``b <- b + wind + U``;
* away from the shore, the trajectory does not depend on how a span of time is chopped into
  calls (wall-clock jitter in the mission loop cannot change the world), and ``advance(n*step)``
  equals ``n`` calls of ``advance(step)`` everywhere;
* over many steps the spread grows like a random walk of variance ``f^2/3`` per step, as in
  docs/world.md; within a step the motion is ballistic, as a finite-correlation eddy's is (a Brownian
  ``sqrt(dt)`` rule would give an unbounded velocity as ``dt -> 0`` and make the world depend
  on the call rate through how many random numbers are drawn).

All trash randomness comes from the generator seeded at :meth:`FieldWorld.reset`; the first
``config.episode_length`` steps' fluctuations are drawn there (by ``TrashField``, so a seed gives
the grid simulator's trash), later ones are drawn from the same generator when first needed,
in step order. Cameras draw their noise from the generator the caller passes.

Lat/lon conversions go through a :class:`CellFrame` (``planner.site.SiteGrid`` is one): its
``cell_to_latlon`` accepts fractional cells; the inverse for fractional cells is solved from it
by a few chord-Newton steps (the grid-to-geographic map is affine to ~1e-5 across a site), so no
projection maths is repeated here. This module does no I/O and imports nothing from ``planner``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .config import WorldConfig
from .detection import Detection
from .env import episode_rng
from .grid import Grid
from .trash import TrashField, keep_on_water

SNAP_STEPS = 1e-9  # a time this close to a step boundary is on it (float accumulation)
INVERSE_TOL_CELLS = 1e-7  # 1 um at 10 m cells
INVERSE_MAX_ITER = 8


class CellFrame(Protocol):
    """The site's grid geometry, as ``planner.site.SiteGrid`` provides it."""

    @property
    def cell_size_m(self) -> float: ...

    def cell_to_latlon(self, row: Any, col: Any) -> tuple[Any, Any]:
        """(lat, lon) of (fractional) cell coordinates; arrays broadcast."""
        ...


class SiteLike(Protocol):
    """What :meth:`FieldWorld.for_site` needs of a ``planner.site.Site``."""

    @property
    def grid(self) -> Grid: ...

    @property
    def geo(self) -> CellFrame: ...

    @property
    def step_seconds(self) -> float: ...

    @property
    def mission_steps(self) -> int: ...


@dataclass(frozen=True)
class CameraModel:
    """How a boat's camera reports the items within its radius.

    Attributes:
        position_noise_m: std of the Gaussian error added to each axis of a detection (metres).
        confidence_max: confidence of an item right under the boat.
        confidence_falloff: how much confidence drops from the centre to the rim of the
            radius (linear in distance / radius); the result is clipped to [0, 1].
        false_negative_rate: probability that an item in range is missed.
    """

    position_noise_m: float = 0.5
    confidence_max: float = 0.95
    confidence_falloff: float = 0.15
    false_negative_rate: float = 0.0

    def __post_init__(self) -> None:
        if self.position_noise_m < 0:
            raise ValueError(f"position_noise_m must be >= 0, got {self.position_noise_m}")
        if not 0.0 <= self.false_negative_rate <= 1.0:
            raise ValueError(f"false_negative_rate must be in [0, 1], got {self.false_negative_rate}")

    def confidence(self, distance_m: np.ndarray, radius_m: float) -> np.ndarray:
        """Confidence of detections at these distances from a camera of this radius."""
        share = distance_m / radius_m if radius_m > 0 else np.zeros_like(distance_m)
        return np.clip(self.confidence_max - self.confidence_falloff * share, 0.0, 1.0)


class _FractionalInverse:
    """lat/lon -> fractional (row, col), solved from the frame's own forward map."""

    def __init__(self, frame: CellFrame, shape: tuple[int, int]):
        self._forward = frame.cell_to_latlon
        self._centre = np.array([(shape[0] - 1) / 2.0, (shape[1] - 1) / 2.0])
        self._centre_ll = self._latlon(self._centre[0], self._centre[1])
        # Central differences over one cell: the Jacobian of (lat, lon) w.r.t. (row, col).
        cols = []
        for axis in range(2):
            d = np.zeros(2)
            d[axis] = 0.5
            hi, lo = self._centre + d, self._centre - d
            cols.append(self._latlon(hi[0], hi[1]) - self._latlon(lo[0], lo[1]))
        self._jinv = np.linalg.inv(np.stack(cols, axis=1))

    def _latlon(self, row: Any, col: Any) -> np.ndarray:
        lat, lon = self._forward(np.asarray(row, float), np.asarray(col, float))
        return np.stack([np.asarray(lat, float), np.asarray(lon, float)], axis=-1)

    def __call__(self, lat: Any, lon: Any) -> np.ndarray:
        """(..., 2) fractional (row, col) of the points; off-grid points extrapolate."""
        target = np.stack(np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float)), -1)
        rc = self._centre + (target - self._centre_ll) @ self._jinv.T
        for _ in range(INVERSE_MAX_ITER):
            step = (target - self._latlon(rc[..., 0], rc[..., 1])) @ self._jinv.T
            rc = rc + step
            if np.abs(step).max(initial=0.0) < INVERSE_TOL_CELLS:
                break
        return rc


class FieldWorld:
    """One episode of ground-truth trash on a site's grid, in continuous time.

    Before the first :meth:`reset` the world is empty.
    """

    def __init__(
        self,
        grid: Grid,
        frame: CellFrame,
        step_seconds: float,
        config: WorldConfig | None = None,
        camera: CameraModel | None = None,
    ):
        """
        Args:
            grid: the site's simulator grid (``site.grid``); its mask must match ``frame``.
            frame: cell <-> lat/lon geometry (``site.geo``, a ``SiteGrid``).
            step_seconds: the planner's step period; one step of drift takes this long.
            config: trash rules (docs/world.md defaults); ``episode_length`` is how many steps of
                fluctuation are drawn at reset (later ones are drawn on demand).
            camera: detection model (defaults of :class:`CameraModel`).
        """
        if not step_seconds > 0:
            raise ValueError(f"step_seconds must be > 0, got {step_seconds}")
        self.grid, self.frame = grid, frame
        self.step_seconds = float(step_seconds)
        self.cell_size_m = float(frame.cell_size_m)
        self.config = config or WorldConfig()
        self.camera = camera or CameraModel()
        self._trash = TrashField(grid, self.config, n_envs=1)
        self._inverse = _FractionalInverse(frame, grid.shape)
        self._rng = episode_rng(0)
        self._pos = np.zeros((0, 2))
        self._alive = np.zeros(0, bool)
        self._fluct = np.zeros((0, 0, 2), np.float32)
        self._wind = np.zeros(2)
        self._source = np.zeros(2, np.int64)
        self._t = 0.0  # elapsed time in steps

    @classmethod
    def for_site(
        cls, site: SiteLike, config: WorldConfig | None = None, camera: CameraModel | None = None
    ) -> FieldWorld:
        """The field world of a loaded ``planner.site.Site`` (its grid, frame and step)."""
        config = config or WorldConfig(episode_length=site.mission_steps)
        return cls(site.grid, site.geo, site.step_seconds, config, camera)

    # -- episode -------------------------------------------------------------------------------
    def reset(self, seed: int | np.random.Generator) -> None:
        """New trash (docs/world.md rules) from a generator seeded here; time goes back to 0.

        An int seed gives the trash of ``TrashField.reset`` with ``episode_rng(seed)``. It is
        not the grid simulator's episode of that seed: ``CleanupEnv.reset`` draws the start
        cells from the stream first (a field mission launches from the site's own cells).
        """
        rng = seed if isinstance(seed, np.random.Generator) else episode_rng(seed)
        self._trash.reset(np.array([0]), [rng])
        k = int(self._trash.total[0])
        self._rng = rng  # later fluctuations continue this stream
        self._pos = self._trash.pos[0, :k].copy()
        self._alive = np.ones(k, bool)
        self._fluct = self._trash.fluct[0, :, :k].copy()
        self._wind = self._trash.wind[0].copy()
        self._source = self._trash.source[0].copy()
        self._t = 0.0

    def snapshot(self) -> dict[str, np.ndarray]:
        """The whole world state as plain arrays (a resumed simulated mission restores it)."""
        return {"pos": self._pos.copy(), "alive": self._alive.copy(),
                "fluct": self._fluct.copy(), "wind": self._wind.copy(),
                "source": self._source.copy(), "t": np.array(self._t),
                "rng": np.array(json.dumps(self._rng.bit_generator.state))}

    def restore(self, snapshot: dict[str, np.ndarray]) -> None:
        """Go back to a :meth:`snapshot` of a world on the same grid."""
        self._pos = np.array(snapshot["pos"], float)
        self._alive = np.array(snapshot["alive"], bool)
        self._fluct = np.array(snapshot["fluct"], np.float32)
        self._wind = np.array(snapshot["wind"], float)
        self._source = np.array(snapshot["source"], np.int64)
        self._t = float(snapshot["t"])
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = json.loads(str(snapshot["rng"]))

    def advance(self, dt_seconds: float) -> None:
        """Let the trash drift for ``dt_seconds`` (see the module doc for the time rule)."""
        if not (math.isfinite(dt_seconds) and dt_seconds >= 0):
            raise ValueError(f"dt_seconds must be a finite number >= 0, got {dt_seconds}")
        left = dt_seconds / self.step_seconds
        while left > SNAP_STEPS * 1e-3:
            k = math.floor(self._t)
            take = min(left, k + 1 - self._t)
            self._drift(k, take)
            self._t += take
            left -= take
            if abs(self._t - round(self._t)) < SNAP_STEPS:
                self._t = float(round(self._t))

    def _drift(self, k: int, share: float) -> None:
        """Move live items by ``share`` of step ``k``'s wind + fluctuation, then shore rules."""
        if not self._alive.any():
            return
        p = self._pos[self._alive]
        # two adds in this order keep a whole step bit-identical to TrashField.drift
        p += self._wind * share
        p += self._fluctuation(k)[self._alive] * share
        self._pos[self._alive] = keep_on_water(p, self.grid)

    def _fluctuation(self, k: int) -> np.ndarray:
        """(K, 2) fluctuation of step ``k``; steps past the drawn horizon are drawn in order."""
        have = self._fluct.shape[0]
        if k >= have:
            f, n = self.config.fluctuation, max(k + 1, 2 * have) - have
            extra = self._rng.uniform(-f, f, (n, len(self._pos), 2)).astype(np.float32)
            self._fluct = np.concatenate([self._fluct, extra])
        return self._fluct[k]

    # -- cameras and cleaners --------------------------------------------------------------------
    def detect(
        self,
        boat_lat: float,
        boat_lon: float,
        camera_radius_m: float,
        rng: np.random.Generator,
    ) -> list[Detection]:
        """What a camera at (lat, lon) sees: every live item within ``camera_radius_m``.

        Range is the Euclidean ground distance to the true item (cameras see over land, as in
        docs/world.md). Each detection gets the camera's position noise, a confidence falling with
        distance, and may be dropped with the false-negative rate; noise comes from ``rng``.
        """
        if camera_radius_m < 0:
            raise ValueError(f"camera_radius_m must be >= 0, got {camera_radius_m}")
        idx, dist_m = self._within(boat_lat, boat_lon, camera_radius_m)
        cam = self.camera
        noise = rng.normal(0.0, cam.position_noise_m, (len(idx), 2)) / self.cell_size_m
        if cam.false_negative_rate > 0:
            seen = rng.random(len(idx)) >= cam.false_negative_rate
            idx, dist_m, noise = idx[seen], dist_m[seen], noise[seen]
        if len(idx) == 0:
            return []
        rc = self._pos[idx] + noise
        lat, lon = self.frame.cell_to_latlon(rc[:, 0], rc[:, 1])
        conf = cam.confidence(dist_m, camera_radius_m)
        return [Detection(float(a), float(o), float(c)) for a, o, c in zip(lat, lon, conf, strict=True)]

    def collect(self, boat_lat: float, boat_lon: float, radius_m: float | None = None) -> int:
        """Remove the live items in the cleaner's cell (the cell :meth:`counts` puts them in),
        or within ``radius_m`` of it when given.

        A cell, not a circle, by default: docs/world.md's cleaner collects its node's trash, and
        items the shore pushes back sit on the cell's edge, where a half-cell circle round a
        boat at the node misses them (cleaners held on such cells for 45 steps, collecting
        nothing).

        Returns:
            how many items were collected.
        """
        if radius_m is None:
            idx = self._in_cell_of(boat_lat, boat_lon)
        else:
            idx, _ = self._within(boat_lat, boat_lon, float(radius_m))
        self._alive[idx] = False
        return len(idx)

    def _in_cell_of(self, lat: float, lon: float) -> np.ndarray:
        """Indices of the live items in the cell that holds (lat, lon)."""
        boat = _cell_of(self.latlon_to_cell(lat, lon))
        live = np.flatnonzero(self._alive)
        return live[(_cell_of(self._pos[live]) == boat).all(axis=1)]

    def _within(self, lat: float, lon: float, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Indices of live items within ``radius_m`` of (lat, lon), and their distances (m)."""
        boat = self.latlon_to_cell(lat, lon)
        live = np.flatnonzero(self._alive)
        dist_m = np.hypot(*(self._pos[live] - boat).T) * self.cell_size_m
        near = dist_m <= radius_m
        return live[near], dist_m[near]

    # -- frame ---------------------------------------------------------------------------------
    def latlon_to_cell(self, lat: Any, lon: Any) -> np.ndarray:
        """(..., 2) fractional (row, col) of lat/lon points (inverse of ``cell_to_latlon``)."""
        return self._inverse(lat, lon)

    def cell_to_latlon(self, row: Any, col: Any) -> tuple[Any, Any]:
        """(lat, lon) of fractional cell coordinates (the frame's own mapping)."""
        return self.frame.cell_to_latlon(row, col)

    # -- ground truth --------------------------------------------------------------------------
    def counts(self) -> np.ndarray:
        """(H, W) int Y: live items per cell, an item being in cell (rint(row), rint(col))."""
        h, w = self.grid.shape
        rc = _cell_of(self._pos[self._alive])
        return np.bincount(rc[:, 0] * w + rc[:, 1], minlength=h * w).reshape(h, w)

    def item_cells(self) -> np.ndarray:
        """(remaining, 2) fractional (row, col) of the live items (a copy); x cell size = m."""
        return self._pos[self._alive].copy()

    def item_latlons(self) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) arrays of the live items' true positions."""
        rc = self._pos[self._alive]
        lat, lon = self.frame.cell_to_latlon(rc[:, 0], rc[:, 1])
        return np.asarray(lat, float), np.asarray(lon, float)

    @property
    def total(self) -> int:
        """K, items generated this episode."""
        return len(self._alive)

    @property
    def remaining(self) -> int:
        """Items still on the water."""
        return int(self._alive.sum())

    @property
    def collected(self) -> int:
        """Items collected so far this episode."""
        return self.total - self.remaining

    @property
    def time_s(self) -> float:
        """Simulated seconds since reset."""
        return self._t * self.step_seconds

    @property
    def steps_elapsed(self) -> float:
        """Time since reset in planner steps (fractional)."""
        return self._t

    @property
    def wind(self) -> np.ndarray:
        """This episode's wind, (row, col) cells per step (x cell size / step_seconds = m/s)."""
        return self._wind.copy()

    @property
    def source(self) -> np.ndarray:
        """(row, col) of this episode's pollution source cell."""
        return self._source.copy()


def _cell_of(rc: np.ndarray) -> np.ndarray:
    """(..., 2) fractional (row, col) -> the (row, col) of the cell holding each point (the
    nearest cell centre): the one rule for which cell an item, or a boat, is in."""
    return np.rint(rc).astype(np.int64)
