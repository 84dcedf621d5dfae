"""The simulated boats' physics under load: fence avoidance asks only the nearby edges, with
the same result, and a boat that cannot keep up with its speed-up slows down instead of
simulating ever longer steps (which starved the event loop on a port's fence at 200x)."""

from __future__ import annotations

import random

from bridge.geo import moved
from planner.site import load_site, shipped_sites
from sim.sitl.boat import SitlBoat
from sim.sitl.boat_model import BoatModel, PolygonEdges, ray_to_polygon_m

GAIN, MARGIN, TICK_S = 0.2, 2.0, 4.0  # avoidance gain and margin; one 50 Hz tick at 200x


def _port_fence() -> list[list[tuple[float, float]]]:
    """The polygons of the shipped port with pontoons (its inclusion ring and the holes)."""
    port = next(p for p in shipped_sites() if "antibes" in p.name)
    fence = load_site(port).fence
    return [list(map(tuple, ring)) for ring in [*fence.inclusion_rings, *fence.exclusion_rings]]


def _drive(polygons, pruned: bool, seed: int) -> list[tuple[float, float, float, float]]:
    """A boat sent to random targets across the port with fence avoidance, tick by tick."""
    rng = random.Random(seed)
    edges = PolygonEdges(polygons)
    lat0 = sum(v[0] for v in polygons[0]) / len(polygons[0])
    lon0 = sum(v[1] for v in polygons[0]) / len(polygons[0])
    boat = BoatModel(lat0 + rng.uniform(-0.002, 0.002), lon0 + rng.uniform(-0.002, 0.002),
                     rng.uniform(0, 360))
    boat.cruise_speed_m_s = 1.2
    track = []
    for tick in range(200):
        if tick % 50 == 0:
            boat.set_target(*moved(boat.lat, boat.lon, rng.uniform(-150, 150), rng.uniform(-150, 150)))
        asked = edges
        if pruned:  # what SitlBoat.avoidance_cap_for keeps for this tick
            reach = (boat.cruise_speed_m_s / GAIN + MARGIN
                     + max(boat.speed_m_s, boat.cruise_speed_m_s) * TICK_S + 1.0)
            asked = edges.near(boat.lat, boat.lon, reach)

        def cap(lat, lon, heading, asked=asked):
            return GAIN * max(0.0, asked.ray_m(lat, lon, heading) - MARGIN)
        boat.step(TICK_S, powered=True, speed_cap=cap)
        track.append((boat.lat, boat.lon, boat.speed_m_s, boat.heading_deg))
    return track


def test_avoidance_on_the_nearby_edges_drives_exactly_as_on_all_of_them() -> None:
    polygons = _port_fence()
    slowed = 0
    for seed in range(6):
        full = _drive(polygons, pruned=False, seed=seed)
        assert _drive(polygons, pruned=True, seed=seed) == full
        slowed += sum(speed < 1.19 for _, _, speed, _ in full)
    assert slowed > 100  # the fence did slow the boats: the comparison means something


def test_edges_ray_is_the_polygon_ray_and_near_keeps_what_is_within_reach() -> None:
    polygons = _port_fence()
    edges = PolygonEdges(polygons)
    rng = random.Random(3)
    lats = [v[0] for p in polygons for v in p]
    lons = [v[1] for p in polygons for v in p]
    for _ in range(2000):
        lat, lon = rng.uniform(min(lats), max(lats)), rng.uniform(min(lons), max(lons))
        heading = rng.uniform(0, 360)
        full = edges.ray_m(lat, lon, heading)
        assert full == min(ray_to_polygon_m(lat, lon, heading, p) for p in polygons)
        near = edges.near(lat, lon, 30.0)
        assert len(near.edges) < len(edges.edges) or full <= 30.0
        if full <= 30.0:  # the first crossing within reach is among the edges kept
            assert near.ray_m(lat, lon, heading) == full


def test_a_boat_that_falls_behind_its_speed_up_simulates_at_most_a_few_ticks_at_once() -> None:
    boat = SitlBoat(1, (50.0, -4.0), speedup=200.0, tick_hz=50.0)
    boat._wall0, boat._sim_now = 100.0, 0.0
    assert boat._sim_clock(100.02, 0.1) == (100.02 - 100.0) * 200.0  # on time: wall x speed-up
    boat._sim_now = 4.0
    late = boat._sim_clock(110.0, 0.1)  # 10 s of wall since: a starved or overloaded tick
    assert abs(late - (4.0 + 0.1 * 200.0)) < 1e-6  # 0.1 s of wall simulated, not 10 s
    boat._sim_now = late
    assert abs(boat._sim_clock(110.02, 0.1) - (late + 0.02 * 200.0)) < 1e-6  # on from there


def test_a_stall_is_not_called_a_machine_that_cannot_keep_up_but_a_lasting_lag_is(caplog) -> None:
    import logging

    from sim.sitl.boat import SLOW_WARN_MIN_S

    boat = SitlBoat(1, (50.0, -4.0), speedup=50.0, tick_hz=50.0)
    boat._wall0 = boat._started_wall = 100.0
    wall, tick = 100.0, 0.02
    with caplog.at_level(logging.WARNING, logger="sim.sitl.boat"):
        wall += 0.5  # one half-second pause of the event loop (a policy loading)
        boat._sim_now = boat._sim_clock(wall, 5 * tick)
        for _ in range(500):  # then 10 s on time
            wall += tick
            boat._sim_now = boat._sim_clock(wall, 5 * tick)
        assert "cannot keep up" not in caplog.text
        for _ in range(200):  # then every tick takes three times its period
            wall += 3 * 5 * tick
            boat._sim_now = boat._sim_clock(wall, 5 * tick)
    warnings = [r for r in caplog.records if "cannot keep up" in r.getMessage()]
    assert len(warnings) == 1 and boat._slipped_s > SLOW_WARN_MIN_S
