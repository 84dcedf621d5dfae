"""One probe, two autopilots: our mock boat (sim.sitl.boat) against ArduPilot Rover SITL.

:mod:`tests.autopilot_probe` takes the same steps on both, in the same order, over real MAVLink
bytes on loopback TCP, and records what each answers. Here the two records are compared field by
field (exactly, or within a stated tolerance where two physics or two clocks meet), and what
still differs must be exactly :data:`KNOWN_DIFFERENCES`, each with why it is harmless.

The mock is always compared with :data:`ARDUPILOT_RECORD`, what the probe recorded on ArduPilot
Rover 4.7.0-dev SITL (``../shared/sitl/ardurover``, motorboat, speed-up 10), so a user's machine
catches the mock drifting away from ArduPilot too. Where SITL is present a fresh SITL boat is
probed as well, beside a fresh mock: the two must differ only in the known ways, and SITL must
still agree with the stored record (when it stops, re-record it from the failure's output).

After those, a few mock-only tests of what the probe's single path does not reach.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.sitl.boat import SitlBoat
from sim.sitl.boat_model import BoatParams
from sim.sitl.ports import port_free
from tests.autopilot_probe import Link, Probe, distance_m, offset, run_probe

SITL = Path(__file__).resolve().parents[2] / "shared" / "sitl"
SITL_MISSING = ("needs ../shared/sitl/ardurover (ArduPilot Rover SITL; absent on a user's "
                "machine)")
HOME = (50.36, -4.14)
SYSID = 7
SITL_SPEEDUP = 10  # the real boat: ~21 s of wall time for the probe's ~200 simulated seconds
MOCK_SPEEDUP, MOCK_TICK_HZ = 30.0, 150.0  # the mock: ~7 s; ticks fine enough for 0.3 s steps

Compare = Callable[[Any, Any], bool]


def within(tolerance: float) -> Compare:
    """Numbers no further apart than ``tolerance``."""
    return lambda a, b: a is not None and b is not None and abs(a - b) <= tolerance


def both_at_most(bound: float) -> Compare:
    """Both numbers at most ``bound`` (how closely a boat holds, not how it wanders)."""
    return lambda a, b: a is not None and b is not None and max(a, b) <= bound


def both_in(*values: Any) -> Compare:
    """Both values among ``values`` (SITL answers either, run to run)."""
    return lambda a, b: a in values and b in values


# Fields compared with a tolerance (the rest: exactly). Figures: ArduPilot's at speed-up 10.
TOLERANCES: dict[str, Compare] = {
    "prearm_ok_manual_s": within(3.0),  # SITL 24 s; ours at its GPS_FIX_S, seen at 1 Hz
    "armed_guided_s": within(3.0),  # SITL ~42 s ("EKF3 IMU0 is using GPS")
    "fence_enable_first": both_in(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED),
    "fence_enable_after_s": within(1.0),  # SITL's polygon loader runs at 10 Hz: refused or not
    # ours has no throttle lag: it peaks 1.2 s earlier and 0.3 m/s faster before the fence's cap
    "drive_peak_speed_m_s": within(0.5),
    "drive_speed_at_25m_north_after_change_m_s": within(0.3),  # the cap: where, not when
    "outside_target_max_north_m": within(1.5),  # both stop FENCE_MARGIN short of 40 m
    "outside_target_final_north_m": within(1.5),
    "outside_target_final_speed_m_s": within(0.2),
    "rtl_home_m": within(2.0),
    "rtl_reached_from_home_m": within(2.0),
    "loiter_spread_m": both_at_most(2.5),  # SITL wanders within LOIT_RADIUS (2 m); ours holds
    "guided_hold_spread_m": both_at_most(2.5),
    "guided_arrival_m": within(1.0),
    "guided_arrival_s": within(4.0),  # SITL creeps the last metre
    "hold_entry_speed_m_s": within(0.3),
    "hold_coast_m_5s": within(1.0),  # the glide: ours fitted to SITL's quadratic drag
    "hold_coast_m_10s": within(1.3),
    "hold_coast_m_20s": within(1.6),
    "hold_coast_m_40s": within(2.0),
    "hold_speed_after_40s_m_s": within(0.08),
}
IGNORED = {"_sim_s", "param_list_wall_s"}  # the probe's bookkeeping, not the autopilot's answer

KNOWN_DIFFERENCES: dict[str, str] = {
    "param_list_count": "we hold the 66 parameters that change what the boat does or that a "
                        "ground station reads, not all 1236; the download still completes "
                        "(every index once, one count), which is what a ground station needs",
    "stream_kinds": "SITL streams ~38 message types; we stream the 9 the planner reads "
                    "(field `streams`, equal) and none of the IMU, RC or EKF reports",
    "hb_INITIALISING/disarmed": "SITL's first heartbeats come while it initialises (a fraction "
                                "of a second); ours boots straight into MANUAL, as SITL then is",
    "early_arm_texts": "the wording of an arm attempt in the first second: SITL names its IMU "
                       "and battery warm-up ('Arm: Accels inconsistent'), we have no IMU and "
                       "say 'Arm: AHRS: waiting for home' (same 'Arm: ' shape, same FAILED)",
}
# SITL itself differs from run to run here (which warm-up check fails first at boot)
SITL_RUN_TO_RUN = {"early_arm_texts"}

# The probe's record on ArduPilot Rover 4.7.0-dev SITL (6a8c9b91), motorboat, speed-up 10.
ARDUPILOT_RECORD: dict[str, Any] = {
    "after_breach_fence_status": 0,
    "arm_refusal_results": [4],
    "arm_refusal_severities": [2],
    "arm_refusals": ["Arm: AHRS: not using configured AHRS type"],
    "armed_guided_s": 42.0,
    "armed_mode": "GUIDED",
    "armed_texts": ["Throttle armed"],
    "boot_base_mode": 65,
    "boot_mode": "MANUAL",
    "boot_system_status": 4,
    "breach_enable_result": 0,
    "breach_fence_bits": [True, True, False],
    "breach_fence_status": [1, 3],
    "breach_mode": "RTL",
    "breach_texts": ["Manual recovery started"],
    "change_speed_driving": 0,
    "change_speed_stationary": 4,
    "disarm_result": 0,
    "drive_peak_speed_m_s": 4.7,
    "drive_speed_at_25m_north_after_change_m_s": 2.5,
    "early_arm_result": 4,
    "early_arm_texts": ["Arm: Accels inconsistent", "Arm: Battery 1 unhealthy"],
    "fence_bits_before": [True, False, True],
    "fence_bits_disabled": [True, False, True],
    "fence_bits_enabled": [True, True, True],
    "fence_count_at_boot": 0,
    "fence_count_read_back": 4,
    "fence_disable_result": 0,
    "fence_enable_after_s": 0.4,
    "fence_enable_first": 4,
    "fence_request_styles": ["MISSION_REQUEST"],
    "fence_status_enabled": [0, 1],
    "fence_upload_ack": 0,
    "fence_upload_texts": [
        "Fence Indexed OK",
        "got MISSION_ITEM; GCS should send MISSION_ITEM_INT",
    ],
    "guided_arrival_m": 0.2,
    "guided_arrival_s": 13.0,
    "guided_disarmed_no_position": [0, False],
    "guided_hold_spread_m": 0.5,
    "guided_mode_arrived": "GUIDED",
    "guided_result": 0,
    "guided_texts": [],
    "hb_GUIDED/armed": [137, 4],
    "hb_GUIDED/disarmed": [9, 4],
    "hb_HOLD/armed": [129, 3],
    "hb_INITIALISING/disarmed": [65, 2],
    "hb_LOITER/armed": [137, 4],
    "hb_MANUAL/disarmed": [65, 4],
    "hb_RTL/armed": [137, 4],
    "hb_autopilot": 3,
    "hb_type": 11,
    "hold_coast_m_10s": 8.8,
    "hold_coast_m_20s": 11.3,
    "hold_coast_m_40s": 14.0,
    "hold_coast_m_5s": 6.4,
    "hold_entry_speed_m_s": 3.0,
    "hold_result": 0,
    "hold_speed_after_40s_m_s": 0.11,
    "home_answered": True,
    "home_at_arming_point_m": 0.0,
    "home_request_ack": 0,
    "home_sent_before_arming": True,
    "home_sent_on_arming": False,
    "loiter_result": 0,
    "loiter_spread_m": 1.1,
    "mission_count": 1,
    "mission_item0_from_home_m": 0.0,
    "mode_at_5s": "MANUAL",
    "outside_target_final_north_m": 38.0,
    "outside_target_final_speed_m_s": 0.0,
    "outside_target_max_north_m": 38.0,
    "outside_target_mode": "GUIDED",
    "outside_target_texts": [],
    "param_CRUISE_SPEED": [5.0, 9, 65535],
    "param_FENCE_ACTION": [1.0, 2, 65535],
    "param_FENCE_ENABLE": [0.0, 2, 65535],
    "param_FENCE_MARGIN": [2.0, 9, 65535],
    "param_FENCE_RADIUS": [300.0, 9, 65535],
    "param_FENCE_TYPE": [6.0, 2, 65535],
    "param_FRAME_CLASS": [2.0, 2, 65535],
    "param_FS_ACTION": [2.0, 2, 65535],
    "param_LOIT_RADIUS": [2.0, 9, 65535],
    "param_MAV_SYSID": [7.0, 4, 65535],
    "param_WP_RADIUS": [3.0, 9, 65535],
    "param_WP_SPEED": [5.0, 9, 65535],
    "param_list_banner": True,
    "param_list_complete": True,
    "param_list_count": 1236,
    "param_list_count_consistent": True,
    "param_list_duplicates": 0,
    "param_list_has_probed": True,
    "param_list_wall_s": 0.08,
    "param_read_unknown": None,
    "param_set_FENCE_TYPE": [4.0, 2, 65535],
    "param_set_WP_SPEED": [3.0, 9, 65535],
    "param_set_unknown": None,
    "position_interval_ack": 0,
    "position_known_by_prearm": True,
    "position_target_in_guided": True,
    "position_target_is_goal_m": 0.0,
    "prearm_ok_manual_s": 24.0,
    "rtl_home_m": 0.0,
    "rtl_mode_after": "RTL",
    "rtl_reached_from_home_m": 0.0,
    "rtl_reached_text": True,
    "stream_kinds": 38,
    "streams": [
        "ATTITUDE",
        "BATTERY_STATUS",
        "GLOBAL_POSITION_INT",
        "GPS_RAW_INT",
        "HEARTBEAT",
        "HOME_POSITION",
        "POSITION_TARGET_GLOBAL_INT",
        "SYS_STATUS",
        "VFR_HUD",
    ],
}


def differences(real: dict[str, Any], mock: dict[str, Any]) -> set[str]:
    """The fields on which two records disagree (by :data:`TOLERANCES`, else exactly)."""
    different = set()
    for key in (real.keys() | mock.keys()) - IGNORED:
        if key not in real or key not in mock:
            different.add(key)
            continue
        same = TOLERANCES.get(key, lambda a, b: a == b)
        if not same(real[key], mock[key]):
            different.add(key)
    return different


def explain(real: dict[str, Any], mock: dict[str, Any], fields: set[str]) -> str:
    """The two values of each field in ``fields``, one line each (for a failing assert)."""
    return "\n".join(f"{k}: ardupilot={json.dumps(real.get(k, '<absent>'))} "
                     f"mock={json.dumps(mock.get(k, '<absent>'))}" for k in sorted(fields))


async def probe_mock(**options: Any) -> dict[str, Any]:
    """Run the probe on a fresh mock boat (its defaults: ArduPilot's) over loopback TCP."""
    boat = SitlBoat(SYSID, HOME, transport="tcp", speedup=MOCK_SPEEDUP, tick_hz=MOCK_TICK_HZ,
                    **options)
    async with boat:
        return await asyncio.to_thread(run_probe, "127.0.0.1", boat.port, 60.0)


# -- the mock against ArduPilot ----------------------------------------------------------------


async def test_mock_answers_the_probe_as_ardupilot_did() -> None:
    # how long it may take is the probe's own wall limit (ProbeError) and pytest-timeout's, not
    # an assert here: a busy machine is slower, not wrong
    record = await probe_mock()
    found = differences(ARDUPILOT_RECORD, record)
    assert found == set(KNOWN_DIFFERENCES), explain(
        ARDUPILOT_RECORD, record, found ^ set(KNOWN_DIFFERENCES))


def free_sitl_instance() -> int:
    """An instance number (20 and up: 0-5 are other sessions') whose ports are all free."""
    for instance in range(20, 80):
        tcp = [5760 + 10 * instance + k for k in (0, 2, 3)]
        udp = [5501 + 10 * instance]  # SITL's RC input
        if all(port_free(port, socket.SOCK_STREAM) for port in tcp) and \
                all(port_free(port, socket.SOCK_DGRAM) for port in udp):
            return instance
    raise RuntimeError("no free SITL instance between 20 and 79")


def probe_sitl(folder: Path) -> dict[str, Any]:
    """Boot one fresh ArduPilot motorboat (system id 7) in ``folder`` and probe it."""
    instance = free_sitl_instance()
    (folder / "id.parm").write_text(f"MAV_SYSID {SYSID}\n")
    params = SITL / "params"
    command = [str(SITL / "ardurover"), "-w", "--model", "motorboat", "--speedup",
               str(SITL_SPEEDUP), "--home", f"{HOME[0]},{HOME[1]},0,0", "-I", str(instance),
               "--defaults", f"{params}/rover.parm,{params}/motorboat.parm,{folder}/id.parm"]
    with open(folder / "sitl.log", "wb") as log:
        process = subprocess.Popen(command, cwd=folder, stdout=log, stderr=subprocess.STDOUT)
        try:
            return run_probe("127.0.0.1", 5760 + 10 * instance, 60.0)
        finally:
            process.terminate()
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


async def test_mock_and_a_fresh_ardupilot_boat_answer_alike(tmp_path: Path) -> None:
    if not (SITL / "ardurover").is_file():
        pytest.skip(SITL_MISSING)
    real, mock = await asyncio.gather(asyncio.to_thread(probe_sitl, tmp_path), probe_mock())
    found = differences(real, mock)
    assert found == set(KNOWN_DIFFERENCES), explain(real, mock, found ^ set(KNOWN_DIFFERENCES))
    drift = differences(ARDUPILOT_RECORD, real) - SITL_RUN_TO_RUN
    assert not drift, ("SITL no longer answers as ARDUPILOT_RECORD says; re-record it:\n"
                       + explain(ARDUPILOT_RECORD, real, drift)
                       + "\nfresh record: " + json.dumps(real, sort_keys=True))


# -- mock-only: what the probe's one path does not reach ----------------------------------------


def run_steps(boat: SitlBoat, steps: Callable[[Probe], Any]) -> Any:
    """Connect a plain-pymavlink ground station to ``boat`` (TCP) and run ``steps`` on it."""
    link = Link("127.0.0.1", boat.port)
    try:
        probe = Probe(link, 30.0)
        probe.until(lambda m: m.get_type() == "HEARTBEAT", 10.0)
        return steps(probe)
    finally:
        link.close()


def quick_boat(**options: Any) -> SitlBoat:
    """A mock boat with a position from the start, no RC, fast; ``options`` override."""
    settings = {"transport": "tcp", "speedup": 20.0, "gps_fix_delay_s": 0.0,
                "ekf_gps_delay_s": 0.0, "rc_mode_switch_s": None, "tick_hz": 100.0}
    settings.update(options)
    return SitlBoat(SYSID, HOME, **settings)


async def test_parameter_download_over_udp_is_complete_and_consistent() -> None:
    """What MAVProxy's download needs: every index 0..count-1 once, one count throughout, and
    a missed index answered when asked for by index."""
    async with quick_boat(transport="udp") as boat:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        loop = asyncio.get_running_loop()

        def send(msg: mavlink.MAVLink_message) -> None:
            sock.sendto(msg.pack(codec), ("127.0.0.1", boat.port))

        async def values(until: Callable[[dict], bool]) -> dict[int, tuple[str, int]]:
            got: dict[int, tuple[str, int]] = {}
            async with asyncio.timeout(5):
                while not until(got):
                    for msg in codec.parse_buffer(await loop.sock_recv(sock, 65536)) or ():
                        if msg.get_type() == "PARAM_VALUE" and msg.param_index != 65535:
                            assert msg.param_index not in got, "an index came twice"
                            got[msg.param_index] = (msg.param_id, msg.param_count)
            return got

        send(mavlink.MAVLink_param_request_list_message(SYSID, 1))
        listed = await values(lambda g: g and len(g) == next(iter(g.values()))[1])
        count = len(boat.parameters)
        assert set(listed) == set(range(count)) and {c for _, c in listed.values()} == {count}
        send(mavlink.MAVLink_param_request_read_message(SYSID, 1, b"", 5))
        again = await values(lambda g: 5 in g)
        assert again[5] == listed[5]
        sock.close()


async def test_param_set_stores_as_ardupilot_and_unknown_names_get_no_answer() -> None:
    async with quick_boat() as boat:
        def steps(p: Probe) -> tuple:
            return (p.param_set("FENCE_ACTION", 2.9999, mavlink.MAV_PARAM_TYPE_REAL32),
                    p.param_set("FENCE_RADIUS", 123.456, mavlink.MAV_PARAM_TYPE_INT8),
                    p.param_read("FENCE_ACTION"),
                    p.param_set("NOT_A_PARAM", 1, mavlink.MAV_PARAM_TYPE_REAL32, wait_s=1.0))
        action, radius, read, unknown = await asyncio.to_thread(run_steps, boat, steps)
    # ints: ArduPilot adds 0.01 and truncates; the type is the parameter's, not the sender's
    assert action == [3.0, mavlink.MAV_PARAM_TYPE_INT8, 65535] == read
    assert radius == [pytest.approx(123.456, abs=1e-3), mavlink.MAV_PARAM_TYPE_REAL32, 65535]
    assert unknown is None


@pytest.mark.parametrize("style, expected", [("request", "MISSION_REQUEST"),
                                             ("request_int", "MISSION_REQUEST_INT")])
async def test_upload_request_style_is_a_choice(style: str, expected: str) -> None:
    async with quick_boat(request_style=style) as boat:
        square = [offset(HOME, n, e) for n, e in ((-50, -50), (-50, 50), (50, 50), (50, -50))]
        styles, ack = await asyncio.to_thread(run_steps, boat, lambda p: p.upload_fence(square))
        assert styles == [expected] and ack == mavlink.MAV_MISSION_ACCEPTED
        flat = [x for vertex in boat.fence_polygons[0][0] for x in vertex]
        # legacy MISSION_ITEM carries float32 degrees: ~0.1 m
        assert flat == pytest.approx([x for vertex in square for x in vertex], abs=1e-5)


def test_boat_params_seed_wp_speed_and_wp_radius_else_ardupilot_defaults() -> None:
    seeded = SitlBoat(1, HOME, params=BoatParams(cruise_speed_m_s=3.0, acceptance_radius_m=1.5))
    assert (seeded.parameters["WP_SPEED"], seeded.parameters["WP_RADIUS"]) == (3.0, 1.5)
    assert seeded.model.acceptance_radius_m == 1.5
    plain = SitlBoat(1, HOME)
    assert (plain.parameters["WP_SPEED"], plain.parameters["WP_RADIUS"]) == (5.0, 3.0)
    assert plain.parameters["MAV_SYSID"] == 1 and plain.mode == "MANUAL"
    assert SitlBoat(9, HOME, param_overrides={"FENCE_TYPE": 4}).parameters["FENCE_TYPE"] == 4


def _breach_run(p: Probe, north_m: float, enable_at_m: float | None) -> tuple[str, bool, float]:
    """Arm, GUIDED toward ``north_m``; with ``enable_at_m`` the fence is enabled once the boat
    is that far out (else from the start). (mode, armed, metres out) after the breach."""
    assert p.arm() == mavlink.MAV_RESULT_ACCEPTED and p.set_mode("GUIDED") == 0
    if enable_at_m is None:
        p.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1)
    p.goto(offset(HOME, north_m, 0))
    if enable_at_m is not None:
        p.until(lambda m: p.position and distance_m(HOME, p.position) >= enable_at_m, 60.0)
        p.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1)
    p.until(lambda m: p.mode != "GUIDED" or not p.armed, 25.0)
    p.sleep(1.0)
    return p.mode, p.armed, distance_m(HOME, p.position)


@pytest.mark.parametrize("action, mode, armed", [(2, "HOLD", True), (5, "GUIDED", False),
                                                 (6, "LOITER", True), (0, "GUIDED", True)])
async def test_fence_action_on_a_breach(action: int, mode: str, armed: bool) -> None:
    """Avoidance off, so the boat crosses a 30 m circle; FENCE_ACTION decides what follows
    (0: report only, so it sails on)."""
    overrides = {"FENCE_TYPE": 2, "FENCE_RADIUS": 30, "FENCE_ACTION": action,
                 "AVOID_ENABLE": 0, "WP_SPEED": 4}
    async with quick_boat(param_overrides=overrides) as boat:
        found = await asyncio.to_thread(run_steps, boat, lambda p: _breach_run(p, 60, None))
        assert found[:2] == (mode, armed)
        assert found[2] >= 30 - 1
        if armed:  # (disarmed, its home follows it: no longer outside)
            assert boat.fence_breaches == 2  # the circle (FENCE_TYPE bit 2)


async def test_far_outside_the_fence_a_breach_means_hold() -> None:
    """More than 100 m outside when the fence comes on: HOLD, whatever FENCE_ACTION says."""
    overrides = {"FENCE_TYPE": 2, "FENCE_RADIUS": 30, "FENCE_ACTION": 1, "WP_SPEED": 8}
    async with quick_boat(param_overrides=overrides) as boat:
        mode, armed, out = await asyncio.to_thread(run_steps, boat,
                                                   lambda p: _breach_run(p, 300, 140))
    assert (mode, armed) == ("HOLD", True) and out > 130


async def test_fence_enable_parameter_and_avoidance_at_the_circle() -> None:
    """FENCE_ENABLE 1 enables FENCE_TYPE's fences; a target beyond the circle is taken and the
    boat stops FENCE_MARGIN short of it, in GUIDED, without a breach."""
    overrides = {"FENCE_RADIUS": 40, "WP_SPEED": 4}
    async with quick_boat(param_overrides=overrides) as boat:
        def steps(p: Probe) -> float:
            p.param_set("FENCE_ENABLE", 1, mavlink.MAV_PARAM_TYPE_INT8)
            p.arm()
            p.set_mode("GUIDED")
            p.goto(offset(HOME, 0, 80))
            p.sleep(40.0)
            return distance_m(HOME, p.position)
        out = await asyncio.to_thread(run_steps, boat, steps)
        assert boat.fence_enabled and boat.mode == "GUIDED" and not boat.fence_breaches
        assert 40 - 2 - 1.0 < out < 40 - 2 + 0.1
        assert math.isclose(boat.model.speed_m_s, 0.0, abs_tol=0.1)
