"""The parameter protocol and what the mission sets in the autopilot (planner/autopilot_setup.py).

Encoding and the settings table are checked directly; the protocol runs as real MAVLink bytes
against the mock boat, which keeps ArduPilot's defaults and echoes like ArduPilot (the real
one is in tests/test_ardupilot_sitl.py).
"""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import ParamMissing, ParamNotSet
from bridge.params import ParamValue, decode, encode, same_value
from planner import autopilot_setup
from planner.autopilot_setup import ardupilot_settings, polygon_only, waypoint_radius_m
from tests.mavlink_fixtures import boats_fixture, bridge_fixture

boats = boats_fixture
bridge = bridge_fixture

INT8, INT32, REAL32 = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT32,
                       mavlink.MAV_PARAM_TYPE_REAL32)


@pytest.mark.parametrize("bytewise", [False, True])
@pytest.mark.parametrize(("value", "kind"), [(6, INT8), (-3, INT32), (300, INT32),
                                             (1.5, REAL32)])
def test_values_survive_both_encodings(value, kind, bytewise) -> None:
    assert decode(encode(value, kind, bytewise), kind, bytewise) == value


def test_px4_bytewise_integers_are_not_plain_floats() -> None:
    """PX4 puts an integer's bytes in the float: 300 reads as a tiny denormal, not 300.0."""
    assert encode(300, INT32, bytewise=True) != 300.0
    assert encode(300, INT32, bytewise=False) == 300.0


def test_read_back_comparison() -> None:
    assert same_value(4.0, 4.0, INT8) and not same_value(4.0, 5.0, INT8)
    assert same_value(1.5, 1.5000001, REAL32) and not same_value(1.5, 1.6, REAL32)
    assert not same_value(float("nan"), float("nan"), REAL32)


def test_fence_type_keeps_the_polygon_and_drops_the_circle() -> None:
    def fence_type(value: float) -> float:
        return polygon_only(ParamValue("FENCE_TYPE", value, INT8))

    assert fence_type(6) == 4  # ArduPilot Rover's default: circle + polygon
    assert fence_type(7) == 5  # an altitude bit a person set stays
    assert fence_type(0) == 4


def test_waypoint_radius_sits_inside_the_arrival_radius() -> None:
    for arrival in (0.5, 3.5, 10.0, 35.0):
        radius = waypoint_radius_m(arrival)
        assert radius < arrival or radius == autopilot_setup.MIN_WAYPOINT_RADIUS_M


def test_ardupilot_settings_name_what_the_mission_depends_on() -> None:
    settings = {s.names[0]: s for s in ardupilot_settings(1.5, 3.5, "hold")}
    assert set(settings) == {"FENCE_TYPE", "FENCE_ACTION", "WP_SPEED", "WP_RADIUS"}
    assert settings["WP_SPEED"].names == ("WP_SPEED", "CRUISE_SPEED")
    assert settings["FENCE_ACTION"].value == 6  # Loiter-or-Hold: Rover's plain Hold drifts
    assert {s.names[0]: s.value for s in ardupilot_settings(1.5, 3.5, "rtl")}["FENCE_ACTION"] == 1


async def test_configure_sets_reads_back_and_restores_on_the_mock(boats, bridge) -> None:
    sitl = await boats(1, params=None)  # ArduPilot's defaults (WP_SPEED 5, WP_RADIUS 3)
    await bridge.add_link(sitl.address)
    boat = await bridge.wait_vehicle(sitl.sysid)
    before = {n: (await boat.get_param(n)).value
              for n in ("FENCE_TYPE", "FENCE_ACTION", "WP_SPEED", "WP_RADIUS")}
    assert before == {"FENCE_TYPE": 6.0, "FENCE_ACTION": 1.0, "WP_SPEED": 5.0, "WP_RADIUS": 3.0}
    changes = await autopilot_setup.configure(boat, ardupilot_settings(0.8, 3.5, "hold"))
    assert {c.name: c.record() for c in changes} == {  # float32 read-backs, logged as set
        "FENCE_TYPE": {"was": 6, "now": 4}, "FENCE_ACTION": {"was": 1, "now": 6},
        "WP_SPEED": {"was": 5, "now": 0.8}, "WP_RADIUS": {"was": 3, "now": waypoint_radius_m(3.5)}}
    assert (await boat.get_param("WP_SPEED")).value == pytest.approx(0.8)
    await autopilot_setup.restore(boat, {c.name: c.was for c in changes})
    assert {n: (await boat.get_param(n)).value for n in before} == before


async def test_a_missing_parameter_and_a_refused_value_say_which(boats, bridge) -> None:
    sitl = await boats(1, params=None)  # ArduPilot's defaults (WP_SPEED 5, WP_RADIUS 3)
    await bridge.add_link(sitl.address)
    boat = await bridge.wait_vehicle(sitl.sysid)
    with pytest.raises(ParamMissing, match="NO_SUCH_PARAM"):
        await boat.get_param("NO_SUCH_PARAM")
    current = await boat.get_param("FENCE_TYPE")
    # an int8 cannot hold 300: the autopilot keeps another value, and the read-back says so
    with pytest.raises(ParamNotSet, match="FENCE_TYPE"):
        await boat.set_param("FENCE_TYPE", 300, current)


async def test_a_warm_boat_in_guided_sails_at_the_sites_speed_after_the_mission_sets_it(
        tmp_path) -> None:
    """Rover reads WP_SPEED on entering GUIDED: a boat left armed in GUIDED at another speed
    (a planner killed, a person's setting) is taken out of GUIDED and back in."""
    from bridge import Bridge
    from planner.field_run import run_mission
    from planner.site import load_site
    from tests.mavlink_fixtures import ready_boat
    from tests.test_mission import POND, SPEEDUP, listening_on_free_ports, start_site_boats

    site = listening_on_free_ports(load_site(POND))
    boats = await start_site_boats(site, ekf_gps_delay_s=0.0)  # armed GUIDED at the fix
    try:
        async with Bridge() as bridge:
            for boat in boats:
                vehicle = await ready_boat(bridge, boat, "GUIDED")
                await vehicle.set_param("WP_SPEED", 4.0)
        assert all(b.mode == "GUIDED" and b.model.cruise_speed_m_s == 5.0 for b in boats)
        fastest = [0.0] * len(boats)

        async def watch() -> None:  # the speeds while the mission flies (it ends in LOITER,
            while True:             # which reads WP_SPEED again)
                for i, boat in enumerate(boats):
                    fastest[i] = max(fastest[i], boat.model.speed_m_s)
                await asyncio.sleep(0.005)

        watcher = asyncio.create_task(watch())
        async with asyncio.timeout(60):
            result = await run_mission(site, tmp_path / "run", steps=2, speedup=SPEEDUP)
        watcher.cancel()
        assert result.reason == "completed"
        for boat, v, top in zip(boats, site.vehicles, fastest, strict=True):
            assert boat.parameters["WP_SPEED"] == pytest.approx(v.speed_mps)
            assert 0.5 * v.speed_mps < top <= v.speed_mps + 0.05, (v.id, top)
    finally:
        for boat in boats:
            await boat.stop()
