"""MAVLink figures: codec cost per message, and how many boats one bridge process keeps up with.

Part 1 times pymavlink's codec (build + pack, and parse) for each message the bridge and the
simulated boats exchange. Part 2 ramps the number of SITL-like boats (in a separate process
unless ``--same-process``), each on its own UDP port and asked for GLOBAL_POSITION_INT at 5 Hz,
and reports the largest count for which the bridge receives at least 95% of the expected
position messages over the measurement window.

    .venv/bin/python benchmarks/mavlink_bench.py [--counts 10,25,50,...] [--window 3]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import multiprocessing as mp
import sys
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge import Bridge, StreamRates
from bridge.link import encode, make_codec
from sim.sitl.boat import SitlBoat

HOME = (43.4628, -3.8049)
POSITION_HZ = 5.0
PASS_RATIO = 0.95
MAX_BOATS = 254  # MAVLink system ids are 1..255 and the bridge itself is 255


def sample_messages() -> dict[str, Callable[[], mavlink.MAVLink_message]]:
    """A builder per message type we use, with realistic field values."""
    lat, lon = round(HOME[0] * 1e7), round(HOME[1] * 1e7)
    return {
        "HEARTBEAT": lambda: mavlink.MAVLink_heartbeat_message(11, 3, 217, 15, 4, 3),
        "GLOBAL_POSITION_INT": lambda: mavlink.MAVLink_global_position_int_message(
            123456, lat, lon, 0, 0, 150, -80, 0, 27012),
        "SYS_STATUS": lambda: mavlink.MAVLink_sys_status_message(
            0x1020002F, 0x1020002F, 0x1020002F, 250, 12400, 950, 87, 0, 0, 0, 0, 0, 0),
        "GPS_RAW_INT": lambda: mavlink.MAVLink_gps_raw_int_message(
            123456000, 3, lat, lon, 0, 80, 65535, 170, 27012, 12),
        "COMMAND_LONG": lambda: mavlink.MAVLink_command_long_message(
            1, 1, 511, 0, 33, 200000, 0, 0, 0, 0, 0),
        "COMMAND_ACK": lambda: mavlink.MAVLink_command_ack_message(511, 0, 0, 0, 255, 190),
        "SET_POSITION_TARGET_GLOBAL_INT":
            lambda: mavlink.MAVLink_set_position_target_global_int_message(
                1000, 1, 1, 6, 0xDF8, lat, lon, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        "MISSION_ITEM_INT": lambda: mavlink.MAVLink_mission_item_int_message(
            1, 1, 3, 0, 5001, 0, 1, 4, 0, 0, 0, lat, lon, 0, 1),
        "STATUSTEXT": lambda: mavlink.MAVLink_statustext_message(2, b"PreArm: GPS 1: Bad fix"),
    }


def codec_costs(repeat: int = 3000) -> list[tuple[str, int, float, float]]:
    """(name, bytes, encode us, decode us) per message type."""
    encoder, decoder = make_codec(1, 1), make_codec(0, 0)
    rows = []
    for name, build in sample_messages().items():
        frame = encode(encoder, build())
        t0 = time.perf_counter()
        for _ in range(repeat):
            encode(encoder, build())
        t1 = time.perf_counter()
        for _ in range(repeat):
            decoder.parse_buffer(frame)
        t2 = time.perf_counter()
        rows.append((name, len(frame), (t1 - t0) / repeat * 1e6, (t2 - t1) / repeat * 1e6))
    return rows


# -- the boat process ------------------------------------------------------------------------

def make_fleet(count: int, position_hz: float) -> list[SitlBoat]:
    """Real-time boats ticking fast enough for the asked position rate."""
    tick = max(10.0, 2 * position_hz)
    return [SitlBoat(i + 1, HOME, speedup=1.0, gps_fix_delay_s=0, tick_hz=tick)
            for i in range(count)]


def run_boats(count: int, position_hz: float, seconds: float, conn) -> None:
    """Child process: start ``count`` boats, send their ports, run, send stats back."""
    async def main() -> None:
        fleet = make_fleet(count, position_hz)
        for boat in fleet:
            await boat.start()
        conn.send([b.port for b in fleet])
        cpu0, wall0 = time.process_time(), time.monotonic()
        await asyncio.sleep(seconds)
        conn.send({"sent": sum(b.stats["sent"] for b in fleet),
                   "cpu": (time.process_time() - cpu0) / (time.monotonic() - wall0)})
        for boat in fleet:
            await boat.stop()

    asyncio.run(main())


async def start_local_boats(count: int, position_hz: float) -> list[SitlBoat]:
    fleet = make_fleet(count, position_hz)
    for boat in fleet:
        await boat.start()
    return fleet


async def measure(count: int, window: float, same_process: bool, position_hz: float) -> dict:
    """Drive ``count`` boats; return received/expected position messages and CPU use."""
    loop = asyncio.get_running_loop()
    child = parent_conn = local = None
    if same_process:
        local = await start_local_boats(count, position_hz)
        ports = [b.port for b in local]
    else:
        parent_conn, child_conn = mp.Pipe()
        child = mp.get_context("spawn").Process(
            target=run_boats, args=(count, position_hz, window + 8.0 + count * 0.02, child_conn))
        child.start()
        ports = await loop.run_in_executor(None, parent_conn.recv)
    rates = StreamRates(position_hz=position_hz, sys_status_hz=1, heartbeat_hz=1, gps_raw_hz=1)
    try:
        async with Bridge(stream_rates=rates) as bridge:
            for port in ports:
                await bridge.add_link(f"udpout:127.0.0.1:{port}")
            vehicles = await bridge.wait_vehicles(range(1, count + 1), timeout=10 + count * 0.05)
            await asyncio.sleep(1.0)  # let the new rates settle
            with contextlib.ExitStack() as stack:
                queues = [stack.enter_context(v.listen("GLOBAL_POSITION_INT")) for v in vehicles]
                cpu0, t0 = time.process_time(), loop.time()
                await asyncio.sleep(window)
                received = sum(q.qsize() for q in queues)
                elapsed, cpu = loop.time() - t0, time.process_time() - cpu0
            lost = sum(v.lost for v in vehicles)
    finally:
        boat_stats = None
        if local is not None:
            for boat in local:
                await boat.stop()
        if child is not None:
            boat_stats = await loop.run_in_executor(None, parent_conn.recv)
            await loop.run_in_executor(None, child.join)
    expected = count * position_hz * elapsed
    return {"count": count, "received": received, "expected": expected,
            "ratio": received / expected, "bridge_cpu": cpu / elapsed, "lost": lost,
            "boat_stats": boat_stats}


async def ramp(counts: list[int], window: float, same_process: bool,
               position_hz: float) -> int:
    best = 0
    print(f"\nboats  position msgs/s (got/expected)  ratio  bridge CPU  lost  "
          f"({'same process' if same_process else 'boats in a 2nd process'}, "
          f"{position_hz:g} Hz each)")
    for count in counts:
        if count > MAX_BOATS:
            print(f"{count:5d}  skipped: more than {MAX_BOATS} system ids")
            break
        r = await measure(count, window, same_process, position_hz)
        boat_note = ""
        if r["boat_stats"]:
            boat_note = f"  boat process CPU {r['boat_stats']['cpu']:.0%}"
        print(f"{count:5d}  {r['received'] / window:8.0f} / {r['expected'] / window:8.0f}"
              f"              {r['ratio']:5.3f}  {r['bridge_cpu']:9.0%}  {r['lost']:4d}"
              f"{boat_note}", flush=True)
        if r["ratio"] < PASS_RATIO:
            break
        best = count
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", default="10,25,50,100,150,200,254")
    parser.add_argument("--position-hz", type=float, default=POSITION_HZ,
                        help="GLOBAL_POSITION_INT rate per boat (raise it to find headroom)")
    parser.add_argument("--window", type=float, default=3.0, help="measurement seconds")
    parser.add_argument("--same-process", action="store_true",
                        help="run the boats in the bridge's own event loop")
    parser.add_argument("--skip-ramp", action="store_true")
    args = parser.parse_args()

    print("MAVLink 2 codec cost (pymavlink, per message)")
    print(f"{'message':32s} {'bytes':>5s} {'encode us':>10s} {'decode us':>10s} {'sum':>7s}")
    for name, size, enc, dec in codec_costs():
        print(f"{name:32s} {size:5d} {enc:10.1f} {dec:10.1f} {enc + dec:7.1f}")
    if args.skip_ramp:
        return
    counts = [int(c) for c in args.counts.split(",")]
    best = asyncio.run(ramp(counts, args.window, args.same_process, args.position_hz))
    print(f"\nlargest boat count with >= {PASS_RATIO:.0%} of expected {args.position_hz:g} Hz "
          f"telemetry: {best}" + (" (every count tried passed)" if best == counts[-1] else ""))


if __name__ == "__main__":
    main()
