"""One probe of what an autopilot answers, run the same way on ArduPilot Rover SITL and our mock.

:func:`run_probe` connects to a freshly booted boat over TCP with plain pymavlink (its codec on
a socket, no project code, so it can judge our mock and the real autopilot alike), takes the
same steps in the same order, and returns a flat record: field name -> a JSON-able value.
:mod:`tests.test_autopilot_parity` runs it on both and compares the records field by field.

Steps, all timed in the autopilot's own clock (``time_boot_ms``), so speed-up does not matter:

1. boot: the first HEARTBEAT after INITIALISING; an arm attempt far too early (the refusal's
   wording); GUIDED asked for at once (disarmed, before the boat has a position), and what the
   RC mode switch makes of it; in MANUAL, when SYS_STATUS says pre-arm passes; then GUIDED and
   an arm attempt every simulated second (as the planner's start-up does), recording each
   refusal's STATUSTEXT and when arming succeeds (an armed boat in GUIDED needs its position
   estimate);
2. home: HOME_POSITION sent on arming, and answered to MAV_CMD_REQUEST_MESSAGE;
3. the mission list (ArduPilot keeps home as item 0);
4. parameters: read by name, set (known and unknown name), the whole list;
5. fence: polygon-only FENCE_TYPE, a polygon upload (which request message the autopilot
   uses), DO_FENCE_ENABLE at once and until accepted; SYS_STATUS geofence bits;
6. DO_CHANGE_SPEED while stationary, a GUIDED target outside the fence (the boat drives and
   stops short of the fence), DO_CHANGE_SPEED while driving; POSITION_TARGET_GLOBAL_INT;
7. a breach: a circle fence smaller than the boat's distance from home, enabled -> FENCE_ACTION;
8. LOITER holding; a GUIDED arrival and holding there; HOLD entered at speed (Rover only cuts
   the throttle: how far the boat glides); disarm; which of the planner's streams came, and the
   HEARTBEAT base_mode and system_status seen in each mode.
"""

from __future__ import annotations

import itertools
import math
import socket
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import geo
from bridge.geo import moved, offset_m
from bridge.modes import ARDUPILOT_ROVER_MODES

GCS_SYSID, GCS_COMPID = 250, mavlink.MAV_COMP_ID_MISSIONPLANNER
MODES = ARDUPILOT_ROVER_MODES
MODE_NAMES = {v: k for k, v in MODES.items()}
PROBED_PARAMS = ("FENCE_TYPE", "FENCE_ACTION", "FENCE_RADIUS", "FENCE_ENABLE", "FENCE_MARGIN",
                 "WP_SPEED", "CRUISE_SPEED", "WP_RADIUS", "LOIT_RADIUS", "FS_ACTION",
                 "MAV_SYSID", "FRAME_CLASS")
# What our planner and bridge read: the streams whose presence the parity test compares.
PLANNER_STREAMS = ("HEARTBEAT", "SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE",
                   "VFR_HUD", "BATTERY_STATUS", "HOME_POSITION", "POSITION_TARGET_GLOBAL_INT")
GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
FENCE_HALF_M = 40.0  # the probe's polygon: a square this far each side of home
OUTSIDE_NORTH_M = 80.0  # a GUIDED target this far north: outside that square


def north_east_m(ref: tuple[float, float], point: tuple[float, float]) -> tuple[float, float]:
    """(north, east) metres from ``ref`` to ``point``, both (lat, lon)."""
    return offset_m(*ref, *point)


def distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Metres between two (lat, lon) points."""
    return geo.distance_m(*a, *b)


def offset(point: tuple[float, float], north_m: float, east_m: float) -> tuple[float, float]:
    """The point ``north_m``/``east_m`` metres from ``point``."""
    return moved(*point, north_m, east_m)


class ProbeError(RuntimeError):
    """The autopilot did not answer something the probe cannot go on without."""


class Link:
    """A ground station on one TCP connection: pymavlink's MAVLink 2 codec on a socket."""

    def __init__(self, host: str, port: int, connect_timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + connect_timeout_s
        while True:  # a booting SITL opens its port a moment after it starts
            try:
                self.sock = socket.create_connection((host, port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.sock.settimeout(0.02)
        self.codec = mavlink.MAVLink(self, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.codec.robust_parsing = True

    def write(self, data: bytes) -> None:
        """pymavlink's codec calls this to send."""
        self.sock.sendall(data)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Encode and send ``msg``."""
        self.codec.send(msg)

    def receive(self) -> list[mavlink.MAVLink_message]:
        """What arrived in the next ~20 ms (may be nothing)."""
        try:
            data = self.sock.recv(65536)
        except (TimeoutError, BlockingIOError):
            return []
        if not data:
            raise ProbeError("the autopilot closed the connection")
        return [m for m in self.codec.parse_buffer(data) or () if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        """Close the connection."""
        self.sock.close()


class Probe:
    """The ground side of one probe: bookkeeping of everything the autopilot sends."""

    def __init__(self, link: Link, wall_limit_s: float) -> None:
        self.link = link
        self.deadline = time.monotonic() + wall_limit_s
        self.clock_s = 0.0  # the autopilot's time_boot_ms, in seconds
        self.sysid: int | None = None
        self.mode = "?"
        self.armed = False
        self.position: tuple[float, float] | None = None  # (0, 0) is "no position": None
        self.speed_m_s = 0.0
        self.sys_status = None
        self.texts: list[tuple[float, int, str]] = []  # (time, severity, text)
        self.prearm_bit_s: float | None = None
        self.homes: list[tuple[float, float, float]] = []
        self.fence_status = None
        self.position_target = None
        self.seen: Counter[str] = Counter()
        self.hb_flags: dict[str, list[int]] = {}
        self._last_gcs_heartbeat = 0.0
        self._wall_per_sim = 1.0  # learnt as the clock runs: bounds every wait in wall time
        self._clock_wall = (time.monotonic(), 0.0)

    # -- receiving -----------------------------------------------------------------------

    def pump(self) -> list[mavlink.MAVLink_message]:
        """Receive what arrived, keep the books, send our heartbeat once a wall second."""
        now = time.monotonic()
        if now > self.deadline:
            raise ProbeError("the probe ran out of wall time")
        if now - self._last_gcs_heartbeat >= 1.0:
            self._last_gcs_heartbeat = now
            self.link.send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        msgs = [m for m in self.link.receive() if self._from_autopilot(m)]
        for msg in msgs:
            self._book(msg)
        return msgs

    def _from_autopilot(self, msg: mavlink.MAVLink_message) -> bool:
        if msg.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return False
        if self.sysid is None and msg.get_type() == "HEARTBEAT":
            self.sysid = msg.get_srcSystem()
        return msg.get_srcSystem() == self.sysid

    def _book(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        self.seen[kind] += 1
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None and boot_ms / 1000.0 > self.clock_s:
            self._tick(boot_ms / 1000.0)
        if kind == "HEARTBEAT":
            self.mode = MODE_NAMES.get(msg.custom_mode, str(msg.custom_mode))
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            state = f"{self.mode}/{'armed' if self.armed else 'disarmed'}"
            self.hb_flags.setdefault(state, [msg.base_mode, msg.system_status])
        elif kind == "GLOBAL_POSITION_INT":
            if msg.lat or msg.lon:
                self.position = (msg.lat * 1e-7, msg.lon * 1e-7)
            self.speed_m_s = math.hypot(msg.vx, msg.vy) / 100.0
        elif kind == "STATUSTEXT":
            self.texts.append((self.clock_s, msg.severity, msg.text))
        elif kind == "HOME_POSITION":
            self.homes.append((self.clock_s, msg.latitude * 1e-7, msg.longitude * 1e-7))
        elif kind == "SYS_STATUS":
            self.sys_status = msg
            if self.prearm_bit_s is None and msg.onboard_control_sensors_health & PREARM:
                self.prearm_bit_s = self.clock_s
        elif kind == "FENCE_STATUS":
            self.fence_status = msg
        elif kind == "POSITION_TARGET_GLOBAL_INT":
            self.position_target = (self.mode, msg.lat_int * 1e-7, msg.lon_int * 1e-7)

    def _tick(self, clock_s: float) -> None:
        wall, sim = self._clock_wall
        now = time.monotonic()
        if clock_s - sim >= 2.0:  # learn the speed-up over a couple of simulated seconds
            self._wall_per_sim = (now - wall) / (clock_s - sim)
            self._clock_wall = (now, clock_s)
        self.clock_s = clock_s

    def until(self, predicate: Callable[[mavlink.MAVLink_message], bool] | None,
              sim_s: float) -> mavlink.MAVLink_message | None:
        """The first message for which ``predicate`` holds, or None once ``sim_s`` simulated
        seconds have passed (or, should the clock stall, three times that in wall time)."""
        end = self.clock_s + sim_s
        wall_end = time.monotonic() + 1.0 + 3.0 * sim_s * max(self._wall_per_sim, 0.01)
        while self.clock_s < end and time.monotonic() < wall_end:
            for msg in self.pump():
                if predicate is not None and predicate(msg):
                    return msg
        return None

    def sleep(self, sim_s: float) -> None:
        """Let ``sim_s`` simulated seconds pass, keeping the books."""
        self.until(None, sim_s)

    def texts_since(self, t: float) -> list[str]:
        """STATUSTEXTs that arrived at or after simulated time ``t``."""
        return [text for at, _, text in self.texts if at >= t]

    # -- asking --------------------------------------------------------------------------

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Send ``msg`` to the autopilot."""
        self.link.send(msg)

    def command(self, command: int, *params: float, wait_s: float = 3.0) -> int | None:
        """COMMAND_LONG and its COMMAND_ACK result (None: no answer)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, command, 0, *p))
        ack = self.until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                         wait_s)
        return None if ack is None else ack.result

    def set_mode(self, name: str) -> int | None:
        """DO_SET_MODE to a Rover custom mode; the result."""
        return self.command(mavlink.MAV_CMD_DO_SET_MODE,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES[name])

    def arm(self, arm: bool = True) -> int | None:
        """Arm (or disarm); the result."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def goto(self, point: tuple[float, float]) -> None:
        """A GUIDED position target (position only)."""
        mask = 0xFF8  # use position, ignore velocity, acceleration, yaw and yaw rate
        self.send(mavlink.MAVLink_set_position_target_global_int_message(
            0, self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, round(point[0] * 1e7),
            round(point[1] * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0))

    def _param_answer(self, name: str, wait_s: float) -> list | None:
        msg = self.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, wait_s)
        if msg is None:
            return None
        return [round(msg.param_value, 3), msg.param_type, msg.param_index]

    def param_read(self, name: str, wait_s: float = 2.0) -> list | None:
        """PARAM_REQUEST_READ by name: [value, type, index] or None (no answer)."""
        self.send(mavlink.MAVLink_param_request_read_message(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, name.encode(), -1))
        return self._param_answer(name, wait_s)

    def param_set(self, name: str, value: float, param_type: int,
                  wait_s: float = 2.0) -> list | None:
        """PARAM_SET: the echoed [value, type, index], or None (no answer)."""
        self.send(mavlink.MAVLink_param_set_message(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, name.encode(), value, param_type))
        return self._param_answer(name, wait_s)

    def param_list(self, quiet_wall_s: float = 1.5) -> dict[str, Any]:
        """PARAM_REQUEST_LIST; done when every index has come or it goes quiet."""
        self.send(mavlink.MAVLink_param_request_list_message(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1))
        start = last = time.monotonic()
        indices: Counter[int] = Counter()
        counts: set[int] = set()
        names: dict[str, int] = {}
        while time.monotonic() - last < quiet_wall_s:
            for msg in self.pump():
                if msg.get_type() != "PARAM_VALUE" or msg.param_index == 65535:
                    continue  # 65535: an answer to someone's read or set, not the list
                last = time.monotonic()
                indices[msg.param_index] += 1
                counts.add(msg.param_count)
                names[msg.param_id] = msg.param_index
            if counts and len(indices) == max(counts):
                break
        count = max(counts) if counts else 0
        return {"count": count, "counts": sorted(counts),
                "complete": count > 0 and set(indices) == set(range(count)),
                "duplicates": sum(n - 1 for n in indices.values()),
                "names": names, "wall_s": round(time.monotonic() - start, 2)}

    def mission_count(self, mission_type: int) -> int | None:
        """MISSION_REQUEST_LIST: the count the autopilot reports."""
        self.send(mavlink.MAVLink_mission_request_list_message(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mission_type))
        msg = self.until(lambda m: m.get_type() == "MISSION_COUNT"
                         and m.mission_type == mission_type, 3.0)
        return None if msg is None else msg.count

    def mission_item(self, seq: int, mission_type: int) -> mavlink.MAVLink_message | None:
        """MISSION_REQUEST_INT for one item; the MISSION_ITEM_INT that answers it."""
        self.send(mavlink.MAVLink_mission_request_int_message(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, seq, mission_type))
        msg = self.until(lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq, 3.0)
        if msg is not None:  # close the download as a ground station does
            self.send(mavlink.MAVLink_mission_ack_message(
                self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_MISSION_ACCEPTED,
                mission_type))
        return msg

    def upload_fence(self, polygon: list[tuple[float, float]]) -> tuple[list[str], int | None]:
        """Upload one inclusion polygon; (request message types seen, MISSION_ACK result).
        Each request is answered in its own style: MISSION_ITEM for MISSION_REQUEST."""
        fence = mavlink.MAV_MISSION_TYPE_FENCE
        self.send(mavlink.MAVLink_mission_count_message(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, len(polygon), fence))
        styles: set[str] = set()
        while True:
            msg = self.until(lambda m: m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT",
                                                        "MISSION_ACK")
                             and m.mission_type == fence, 5.0)
            if msg is None:
                return sorted(styles), None
            if msg.get_type() == "MISSION_ACK":
                return sorted(styles), msg.type
            styles.add(msg.get_type())
            self.send(self._fence_item(msg, polygon))

    def _fence_item(self, request, polygon: list[tuple[float, float]]):
        lat, lon = polygon[request.seq]
        args = (self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, request.seq, mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1, len(polygon), 0, 0, 0)
        if request.get_type() == "MISSION_REQUEST":
            return mavlink.MAVLink_mission_item_message(*args, lat, lon, 0,
                                                        mavlink.MAV_MISSION_TYPE_FENCE)
        return mavlink.MAVLink_mission_item_int_message(*args, round(lat * 1e7), round(lon * 1e7),
                                                        0, mavlink.MAV_MISSION_TYPE_FENCE)

    def fence_bits(self) -> list[bool] | None:
        """SYS_STATUS geofence bits now: [present, enabled, healthy]."""
        s = self.sys_status
        if s is None:
            return None
        return [bool(s.onboard_control_sensors_present & GEOFENCE),
                bool(s.onboard_control_sensors_enabled & GEOFENCE),
                bool(s.onboard_control_sensors_health & GEOFENCE)]

    def track(self, sim_s: float, ref: tuple[float, float]) -> list[tuple[float, float, float]]:
        """Positions for ``sim_s`` simulated seconds: (t, north, east) metres from ``ref``."""
        return [(t, north, east) for t, north, east, _ in self.track_speed(sim_s, ref)]

    def track_speed(self, sim_s: float,
                    ref: tuple[float, float]) -> list[tuple[float, float, float, float]]:
        """As :meth:`track`, each point with the ground speed it was reported with (m/s)."""
        points = []
        end = self.clock_s + sim_s
        while self.clock_s < end:
            if self.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT",
                          end - self.clock_s) is None:
                break
            if self.position is not None:
                points.append((self.clock_s, *north_east_m(ref, self.position), self.speed_m_s))
        return points


def _spread_m(points: list[tuple[float, float, float]]) -> float:
    """The largest distance of any point from the first."""
    if not points:
        return math.nan
    _, n0, e0 = points[0]
    return max(math.hypot(n - n0, e - e0) for _, n, e in points)


def _r(x: float | None, digits: int = 1) -> float | None:
    return None if x is None or math.isnan(x) else round(x, digits)


# -- the steps -----------------------------------------------------------------------------


def _boot(p: Probe, rec: dict[str, Any]) -> None:
    hb = p.until(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode != MODES["INITIALISING"],
                 30.0)
    if hb is None:
        raise ProbeError("no HEARTBEAT out of INITIALISING")
    rec["hb_type"], rec["hb_autopilot"] = hb.type, hb.autopilot
    rec["boot_mode"] = MODE_NAMES.get(hb.custom_mode, hb.custom_mode)
    rec["boot_base_mode"], rec["boot_system_status"] = hb.base_mode, hb.system_status
    rec["position_interval_ack"] = p.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                             mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000)
    asked = p.clock_s
    rec["early_arm_result"] = p.arm()  # far too early: how does it say no?
    p.sleep(0.3)
    rec["early_arm_texts"] = sorted({t for at, _, t in p.texts if at >= asked
                                     and t.startswith(("Arm:", "PreArm:"))})
    rec["guided_disarmed_no_position"] = [p.set_mode("GUIDED"), p.position is not None]
    p.sleep(max(0.0, 5.0 - p.clock_s))  # ArduPilot reads its RC mode switch once RC is seen
    rec["mode_at_5s"] = p.mode
    # pre-arm in MANUAL (where the RC switch put it): SYS_STATUS says when the checks pass
    p.set_mode("MANUAL")
    p.until(lambda m: p.prearm_bit_s is not None, 60.0)
    rec["prearm_ok_manual_s"] = _r(p.prearm_bit_s, 0)
    rec["position_known_by_prearm"] = p.position is not None
    _arm_in_guided(p, rec)


def _arm_in_guided(p: Probe, rec: dict[str, Any]) -> None:
    """GUIDED, then arm, each retried once a simulated second while refused (as the planner's
    start-up does): when arming succeeds, and each refusal's text."""
    refusals: set[tuple[int, str]] = set()
    results: set[int | None] = set()
    result = None
    while p.clock_s < 90.0:
        if p.mode != "GUIDED":
            p.set_mode("GUIDED")
        sent = p.clock_s
        result = p.arm()
        if result == mavlink.MAV_RESULT_ACCEPTED:
            break
        results.add(result)
        p.sleep(0.3)  # the reason follows the ack closely on ArduPilot
        refusals |= {(sev, text) for at, sev, text in p.texts
                     if at >= sent and text.startswith("Arm:")}
        p.sleep(0.7)
    rec["armed_guided_s"] = _r(p.clock_s, 0)
    rec["arm_refusals"] = sorted(text for _, text in refusals)
    rec["arm_refusal_severities"] = sorted({sev for sev, _ in refusals})
    rec["arm_refusal_results"] = sorted(r for r in results if r is not None)
    if result != mavlink.MAV_RESULT_ACCEPTED:
        raise ProbeError(f"never armed; refusals {sorted(refusals)}")
    p.sleep(1.0)
    rec["armed_mode"] = p.mode
    rec["armed_texts"] = sorted({text for at, _, text in p.texts if at >= p.clock_s - 1.5
                                 and text.startswith("Throttle")})


def _home(p: Probe, rec: dict[str, Any]) -> tuple[float, float]:
    armed_at = p.clock_s - 1.0
    p.sleep(1.0)
    here = p.position
    rec["home_sent_on_arming"] = any(t >= armed_at - 0.5 for t, _, _ in p.homes)
    rec["home_sent_before_arming"] = any(t < armed_at - 0.5 for t, _, _ in p.homes)
    rec["home_request_ack"] = p.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                        mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    answered = p.until(lambda m: m.get_type() == "HOME_POSITION", 2.0)
    rec["home_answered"] = answered is not None or bool(p.homes and p.homes[-1][0] >= armed_at)
    home = (p.homes[-1][1], p.homes[-1][2]) if p.homes else here
    rec["home_at_arming_point_m"] = _r(distance_m(home, here)) if here else None
    return home


def _mission(p: Probe, rec: dict[str, Any], home: tuple[float, float]) -> None:
    count = p.mission_count(mavlink.MAV_MISSION_TYPE_MISSION)
    rec["mission_count"] = count
    item = p.mission_item(0, mavlink.MAV_MISSION_TYPE_MISSION) if count else None
    rec["mission_item0_from_home_m"] = (None if item is None else
                                        _r(distance_m(home, (item.x * 1e-7, item.y * 1e-7))))
    rec["fence_count_at_boot"] = p.mission_count(mavlink.MAV_MISSION_TYPE_FENCE)


def _params(p: Probe, rec: dict[str, Any]) -> None:
    for name in PROBED_PARAMS:
        rec[f"param_{name}"] = p.param_read(name)
    rec["param_read_unknown"] = p.param_read("NO_SUCH_PARAM", wait_s=1.5)
    rec["param_set_WP_SPEED"] = p.param_set("WP_SPEED", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    rec["param_set_unknown"] = p.param_set("NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32,
                                           wait_s=1.5)
    started = p.clock_s
    listing = p.param_list()
    rec["param_list_complete"] = listing["complete"]
    rec["param_list_count_consistent"] = len(listing["counts"]) == 1
    rec["param_list_duplicates"] = listing["duplicates"]
    rec["param_list_count"] = listing["count"]
    rec["param_list_has_probed"] = all(n in listing["names"] for n in PROBED_PARAMS)
    rec["param_list_wall_s"] = listing["wall_s"]
    p.sleep(0.5)
    rec["param_list_banner"] = any(t.startswith("ArduRover V") for t in p.texts_since(started))


def _fence(p: Probe, rec: dict[str, Any], home: tuple[float, float]) -> None:
    rec["fence_bits_before"] = p.fence_bits()
    rec["param_set_FENCE_TYPE"] = p.param_set("FENCE_TYPE", 4, mavlink.MAV_PARAM_TYPE_INT8)
    h = FENCE_HALF_M
    square = [offset(home, n, e) for n, e in ((-h, -h), (-h, h), (h, h), (h, -h))]
    started = p.clock_s
    styles, ack = p.upload_fence(square)
    rec["fence_request_styles"], rec["fence_upload_ack"] = styles, ack
    rec["fence_upload_texts"] = sorted(set(p.texts_since(started)))
    uploaded = p.clock_s
    first = p.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1)
    rec["fence_enable_first"] = first
    result = first
    while result != mavlink.MAV_RESULT_ACCEPTED and p.clock_s - uploaded < 10.0:
        p.sleep(0.25)
        result = p.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1)
    rec["fence_enable_after_s"] = _r(p.clock_s - uploaded) if first != 0 else 0.0
    p.sleep(2.0)
    rec["fence_bits_enabled"] = p.fence_bits()
    status = p.fence_status
    rec["fence_status_enabled"] = (None if status is None else
                                   [status.breach_status, status.breach_mitigation])
    rec["fence_count_read_back"] = p.mission_count(mavlink.MAV_MISSION_TYPE_FENCE)


def _drive_outside(p: Probe, rec: dict[str, Any], home: tuple[float, float]) -> None:
    rec["change_speed_stationary"] = p.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1)
    started = p.clock_s
    goal = offset(home, OUTSIDE_NORTH_M, 0.0)
    p.goto(goal)
    first = p.track_speed(6.0, home)
    # Both speed figures are read off the track, not at a moment of the clock: the speed falls
    # about 1 m/s per simulated second here, so a sample that lands one message late on a busy
    # machine would read as a different boat.
    rec["drive_peak_speed_m_s"] = _r(max(v for *_, v in first))  # WP_SPEED was set to 3
    target = p.position_target
    rec["position_target_in_guided"] = target is not None and target[0] == "GUIDED"
    rec["position_target_is_goal_m"] = (None if target is None else
                                       _r(distance_m((target[1], target[2]), goal)))
    rec["change_speed_driving"] = p.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0, -1)
    second = p.track_speed(4.0, home)
    rest = p.track_speed(20.0, home)
    # the fence's speed cap is a function of the distance to it: compare it where, not when
    rec["drive_speed_at_25m_north_after_change_m_s"] = _r(_speed_where_north(second + rest, 25.0))
    points = [(t, north, east) for t, north, east, _ in first + second + rest]
    rec["outside_target_max_north_m"] = _r(max(n for _, n, _ in points), 0)
    rec["outside_target_final_north_m"] = _r(points[-1][1], 0)
    rec["outside_target_final_speed_m_s"] = _r(p.speed_m_s)
    rec["outside_target_mode"] = p.mode
    rec["outside_target_texts"] = sorted(set(p.texts_since(started)))


def _speed_where_north(points: list[tuple[float, float, float, float]],
                       north_m: float) -> float | None:
    """The speed, interpolated, where the track first reaches ``north_m`` (None: it never does)."""
    for (_, n0, _, v0), (_, n1, _, v1) in itertools.pairwise(points):
        if n0 < north_m <= n1:
            return v0 + (v1 - v0) * (north_m - n0) / (n1 - n0)
    return None


def _breach(p: Probe, rec: dict[str, Any], home: tuple[float, float]) -> None:
    """A circle fence (only: a boat breaching a circle and touching a polygon's margin at
    once stalls on ArduPilot) smaller than the boat's distance from home, then enabled."""
    p.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 0)
    p.param_set("FENCE_TYPE", 2, mavlink.MAV_PARAM_TYPE_INT8)
    p.param_set("FENCE_RADIUS", 25.0, mavlink.MAV_PARAM_TYPE_REAL32)
    started = p.clock_s
    rec["breach_enable_result"] = p.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1)
    p.sleep(3.0)
    rec["breach_mode"] = p.mode
    rec["breach_texts"] = sorted(set(p.texts_since(started)))
    status = p.fence_status
    rec["breach_fence_status"] = (None if status is None else
                                  [status.breach_status, status.breach_type])
    rec["breach_fence_bits"] = p.fence_bits()
    p.until(lambda m: p.position is not None and distance_m(home, p.position) < 4.0
            and p.speed_m_s < 0.3, 40.0)
    rec["rtl_home_m"] = _r(distance_m(home, p.position), 0)
    rec["rtl_mode_after"] = p.mode
    # the text may have come while the wait above was pumping for the position: look back too
    reached = any("Reached destination" in t for t in p.texts_since(started)) or p.until(
        lambda m: "Reached destination" in getattr(m, "text", ""), 10.0) is not None
    rec["rtl_reached_text"] = reached
    rec["rtl_reached_from_home_m"] = _r(distance_m(home, p.position), 0)
    status = p.fence_status
    rec["after_breach_fence_status"] = None if status is None else status.breach_status
    rec["fence_disable_result"] = p.command(mavlink.MAV_CMD_DO_FENCE_ENABLE, 0)
    p.sleep(2.0)
    rec["fence_bits_disabled"] = p.fence_bits()


def _loiter(p: Probe, rec: dict[str, Any], home: tuple[float, float]) -> None:
    rec["loiter_result"] = p.set_mode("LOITER")
    p.sleep(3.0)
    rec["loiter_spread_m"] = _r(_spread_m(p.track(15.0, home)))


def _guided_arrival(p: Probe, rec: dict[str, Any]) -> None:
    rec["guided_result"] = p.set_mode("GUIDED")
    goal = offset(p.position, 0.0, 25.0)
    started = p.clock_s
    p.goto(goal)
    p.sleep(3.0)
    p.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and p.speed_m_s < 0.2, 20.0)
    rec["guided_arrival_s"] = _r(p.clock_s - started, 0)
    rec["guided_arrival_m"] = _r(distance_m(goal, p.position))
    rec["guided_mode_arrived"] = p.mode
    rec["guided_hold_spread_m"] = _r(_spread_m(p.track(10.0, goal)))
    rec["guided_texts"] = sorted(set(p.texts_since(started)))


def _hold_coast(p: Probe, rec: dict[str, Any]) -> None:
    """HOLD entered at speed: Rover only cuts the throttle, so the boat glides on."""
    p.goto(offset(p.position, 0.0, -150.0))
    p.sleep(10.0)
    rec["hold_entry_speed_m_s"] = _r(p.speed_m_s)
    rec["hold_result"] = p.set_mode("HOLD")
    points = p.track(40.0, p.position)
    t0 = points[0][0]

    def travelled(after_s: float) -> float | None:
        inside = [math.hypot(n, e) for t, n, e in points if t - t0 <= after_s]
        return _r(inside[-1]) if inside else None

    for after in (5, 10, 20, 40):
        rec[f"hold_coast_m_{after}s"] = travelled(after)
    (ta, na, ea), (tb, nb, eb) = points[max(0, len(points) - 21)], points[-1]  # last ~4 s
    rec["hold_speed_after_40s_m_s"] = _r(math.hypot(nb - na, eb - ea) / (tb - ta), 2)
    rec["disarm_result"] = p.arm(False)


def _streams(p: Probe, rec: dict[str, Any]) -> None:
    rec["streams"] = sorted(t for t in PLANNER_STREAMS if p.seen[t])
    rec["stream_kinds"] = len(p.seen)
    for state, flags in sorted(p.hb_flags.items()):
        rec[f"hb_{state}"] = flags


def run_probe(host: str, port: int, wall_limit_s: float = 120.0) -> dict[str, Any]:
    """Probe the autopilot at ``host:port`` (a TCP server: SITL's SERIAL0 or a mock boat);
    return the record. Raises :class:`ProbeError` where it cannot go on."""
    link = Link(host, port)
    p = Probe(link, wall_limit_s)
    rec: dict[str, Any] = {}
    try:
        _boot(p, rec)
        home = _home(p, rec)
        _mission(p, rec, home)
        _params(p, rec)
        _fence(p, rec, home)
        _drive_outside(p, rec, home)
        _breach(p, rec, home)
        _loiter(p, rec, home)
        _guided_arrival(p, rec)
        _hold_coast(p, rec)
        _streams(p, rec)
    finally:
        rec["_sim_s"] = round(p.clock_s)
        link.close()
    return rec


if __name__ == "__main__":  # python -m tests.autopilot_probe PORT: print one record
    import json
    import sys

    print(json.dumps(run_probe("127.0.0.1", int(sys.argv[1])), indent=1))
