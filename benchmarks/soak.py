"""Soak run: a long simulated mission under link drops, a hostile publisher and a spoofer.

20 simulated boats (10 scouts, 10 cleaners) on a 400 m x 300 m basin, 1,000 steps at a high
speed-up, everything real on loopback (MAVLink bytes to SITL-like boats, Zenoh with logins and
the ACL, MAVLink signing where the bridge supports it), while

* random boats lose their radio link for 2-20 s (wall), one drop every few seconds;
* a hostile Zenoh publisher with a stolen boat login floods its own key with junk (oversize,
  nested, seq jumps, future stamps, a flood of empty frames) and tries another boat's key and
  a fake model; a stranger without a login keeps trying to connect;
* a MAVLink spoofer on another UDP port sends each boat's system id disarmed heartbeats and
  positions far off (and out of range) to the planner's ports.

It prints: crashes (must be 0), lost or duplicated step records (must be 0), the share of
steps each boat was planned for while present (waypoint sent / present), how many steps boats
were out, what the links refused by reason, and peak memory (RSS).

    python benchmarks/soak.py [--steps 1000] [--boats 20] [--speedup 200] [--out DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import resource
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any

import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from planner.bus_client import BusConfig, open_session
from planner.mission_log import read_log
from planner.simulate import SimOptions, simulate
from planner.site import load_site

# A basin south of Plymouth Hoe: 400 m east-west, 300 m north-south, a pier from the north.
LON0, LAT0 = -4.1500, 50.3450
DLON, DLAT = 400 / 71_000, 300 / 111_200


def soak_site(folder: Path, boats: int, steps: int) -> Path:
    """Write the soak site's YAML (boats on free-port placeholders; sim picks free ports)."""
    ring = [[LON0, LAT0], [LON0 + DLON, LAT0], [LON0 + DLON, LAT0 + DLAT], [LON0, LAT0 + DLAT]]
    pier = [[LON0 + 0.45 * DLON, LAT0 + DLAT * 1.01], [LON0 + 0.5 * DLON, LAT0 + DLAT * 1.01],
            [LON0 + 0.5 * DLON, LAT0 + 0.6 * DLAT], [LON0 + 0.45 * DLON, LAT0 + 0.6 * DLAT]]
    deploy = [[LON0 + 0.02 * DLON, LAT0 + 0.02 * DLAT], [LON0 + 0.98 * DLON, LAT0 + 0.02 * DLAT],
              [LON0 + 0.98 * DLON, LAT0 + 0.12 * DLAT], [LON0 + 0.02 * DLON, LAT0 + 0.12 * DLAT]]
    fleet = []
    for i in range(boats):
        scout = i < boats // 2
        fleet.append({"id": f"{'scout' if scout else 'cleaner'}-{i}",
                      "team": "scout" if scout else "cleaner",
                      "mavlink": f"udpin:127.0.0.1:{15000 + i}", "sysid": i + 1,
                      "speed_mps": 1.5 if scout else 0.8,
                      "camera_radius_m": 40.0 if scout else 10.0})
    site = {"name": "soak-basin", "area": {"polygon": ring, "holes": [pier]},
            "cell_size_m": 10.0, "deploy": {"polygon": deploy}, "fleet": fleet,
            "mission": {"steps": steps, "step_seconds": 30.0, "step_timeout_s": 60.0},
            "zenoh": {"mode": "peer"}, "policy": {"scout": "greedy", "cleaner": "greedy"}}
    path = folder / "soak_site.yaml"
    path.write_text(json.dumps(site))  # JSON is YAML
    return path


class Chaos:
    """The link drops, the hostile publisher and the spoofer, started by the mission hook."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.tasks: list[asyncio.Task] = []
        self.counts: Counter[str] = Counter()
        self.sessions: list[Any] = []

    def start(self, mission: Any, fleet: Any) -> None:
        """Mission hook: everything starts once the mission flies (after its first step). A
        boat that drops out while being prepared fails the start, as it should; and with the
        20 boats in this one process, the attack load alone slows the boats' replies past
        the fence upload's patience (seen: 'upload: the vehicle stopped answering')."""
        self._fleet = fleet
        mission.on_step = self._first_step

    def _first_step(self, _plan: Any) -> None:
        if self.tasks:
            return
        fleet = self._fleet
        self.tasks.append(asyncio.get_running_loop().create_task(self._drop_links(fleet)))
        self._thread(self._hostile_publisher, fleet)
        self._thread(self._stranger, fleet)
        ports = [int(v.mavlink.rsplit(":", 1)[1]) for v in fleet.site.vehicles]
        self._thread(self._spoofer, ports, [v.sysid for v in fleet.site.vehicles])

    def _thread(self, target: Any, *args: Any) -> None:
        thread = threading.Thread(target=self._guarded, args=(target, *args), daemon=True)
        thread.start()
        self.threads.append(thread)

    def _guarded(self, target: Any, *args: Any) -> None:
        try:
            target(*args)
        except Exception:
            self.counts["attacker crashed"] += 1
            traceback.print_exc()

    async def _drop_links(self, fleet: Any) -> None:
        while True:
            await asyncio.sleep(self.rng.uniform(2.0, 6.0))
            boat = self.rng.choice(fleet.boats)
            boat.drop_link(self.rng.uniform(2.0, 20.0))
            self.counts["link drops"] += 1

    def _hostile_publisher(self, fleet: Any) -> None:
        session = fleet.open_client("boat", fleet.site.vehicles[0].id)
        self.sessions.append(session)
        prefix, me = fleet.site.key_prefix, fleet.site.vehicles[0].id
        own = session.declare_publisher(f"{prefix}/vehicles/{me}/detections")
        other = session.declare_publisher(f"{prefix}/vehicles/{fleet.site.vehicles[1].id}/detections")
        fake_model = session.declare_publisher(f"{prefix}/model")
        seq = 0
        while not self.stop.is_set():
            for payload in (b"x" * 200_000, b"[" * 50_000, _frame(me, 2**62, "jump"),
                            _frame(me, 0, "future", stamp=time.time() + 3600)):
                own.put(payload)
            for _ in range(200):
                seq += 1
                own.put(_frame(me, seq, "flood"))
            other.put(_frame(fleet.site.vehicles[1].id, 0, "fake"))
            fake_model.put(b'{"schema": "trashfleet.model/1", "version": 999999}')
            self.counts["hostile frames"] += 206
            time.sleep(0.5)

    def _stranger(self, fleet: Any) -> None:
        config = BusConfig(mode="client", connect=fleet.endpoints, site=fleet.site.name,
                           key_prefix=fleet.site.key_prefix)
        while not self.stop.is_set():
            try:
                self.sessions.append(open_session(config))
                self.counts["stranger admitted"] += 1
            except zenoh.ZError:
                self.counts["stranger refused"] += 1
            time.sleep(2.0)

    def _spoofer(self, ports: list[int], sysids: list[int]) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        codecs = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in sysids}
        while not self.stop.is_set():
            for port, sysid in zip(ports, sysids, strict=True):
                codec = codecs[sysid]
                for msg in (
                    mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT,
                                                      mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                      0, mavlink.MAV_STATE_STANDBY, 3),
                    mavlink.MAVLink_global_position_int_message(0, 2_000_000_000, 0, 0, 0, 0, 0,
                                                                0, 0),
                    mavlink.MAVLink_global_position_int_message(0, int(LAT0 * 1e7) - 50_000,
                                                                int(LON0 * 1e7), 0, 0, 0, 0, 0, 0),
                ):
                    sock.sendto(msg.pack(codec), ("127.0.0.1", port))
                    self.counts["spoofed packets"] += 1
            time.sleep(0.1)
        sock.close()

    async def close(self) -> None:
        self.stop.set()
        for task in self.tasks:
            task.cancel()
        for thread in self.threads:
            await asyncio.to_thread(thread.join, 5.0)
        for session in self.sessions:
            session.close()


def _frame(vehicle: str, seq: int, run: str, stamp: float | None = None) -> bytes:
    return json.dumps({"schema": "trashfleet.detections/2", "vehicle": vehicle, "run": run,
                       "seq": seq, "stamp": time.time() if stamp is None else stamp,
                       "detections": []}).encode()


async def soak(args: argparse.Namespace, out: Path) -> tuple[Any, Chaos, str | None]:
    site = load_site(soak_site(out, args.boats, args.steps))
    chaos = Chaos(args.seed)
    options = SimOptions(out=out / "run", speedup=args.speedup, steps=args.steps,
                         free_ports=True, seed=args.seed)
    crash = None
    report = None
    try:
        report = await simulate(site, options, mission_hook=chaos.start)
    except Exception as exc:
        crash = f"{type(exc).__name__}: {exc}"
        traceback.print_exc()
    finally:
        await chaos.close()
    return report, chaos, crash


def summarise(out: Path, report: Any, chaos: Chaos, crash: str | None, wall_s: float,
              args: argparse.Namespace) -> int:
    steps = args.steps
    log = read_log(out / "run" / "mission.jsonl")
    indices = [s["step"] for s in log.steps]
    duplicated = len(indices) - len(set(indices))
    lost = len(set(range(steps)) - set(indices))
    ids = [v["id"] for v in log.header["vehicles"]]
    present = [sum(s["present"][i] for s in log.steps) for i in range(len(ids))]
    planned = [sum(s["present"][i] and s["sent"][i] for s in log.steps) for i in range(len(ids))]
    crashes = int(crash is not None or (log.end or {}).get("reason") != "completed")
    print(f"soak: {len(ids)} boats, {len(log.steps)}/{steps} steps in {wall_s:.0f} s wall "
          f"(speed-up {args.speedup:g})")
    print(f"crashes: {crashes}" + (f" ({crash})" if crash else
                                   f" (end: {(log.end or {}).get('reason')})"))
    print(f"lost step records: {lost}, duplicated: {duplicated}")
    share = [p / q if q else 1.0 for p, q in zip(planned, present, strict=True)]
    print(f"planned while present, per boat: min {min(share):.3f}, mean "
          f"{sum(share) / len(share):.3f} ({sum(planned)} of {sum(present)} boat-steps)")
    print(f"boat-steps out of the plan (link down): {len(ids) * len(log.steps) - sum(present)}")
    print(f"chaos: {dict(chaos.counts)}")
    edge = (log.end or {}).get("edge", {})
    print(f"MAVLink refused: {edge.get('mavlink_rejected')}")
    print(f"Zenoh refused: {edge.get('zenoh_rejected')}")
    if report is not None:
        print(f"PTC {report.ptc:.1f}%")
    print(f"peak memory (RSS): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    return 1 if crashes or lost or duplicated else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--boats", type=int, default=20)
    parser.add_argument("--speedup", type=float, default=200.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="keep the run here (default: a temp folder)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="trashfleet-soak-"))
    out.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    report, chaos, crash = asyncio.run(soak(args, out))
    return summarise(out, report, chaos, crash, time.monotonic() - start, args)


if __name__ == "__main__":
    sys.exit(main())
