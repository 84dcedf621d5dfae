"""`trashfleet sim --autopilot ardupilot`: the simulated mission with real ArduPilot Rover SITL.

One ``ardurover`` process per boat (../shared/sitl/ardurover, loopback only) takes the place of
the mock boats; the planner's bridge talks to each on its SERIAL1 (signed), the trash world
and cameras follow the positions the autopilots report on SERIAL0. The SITL tests skip, saying
why, where the binary is absent (a user's machine); the error tests need no binary.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from bridge import distance_m
from planner import cli
from planner.mission_log import read_log
from planner.site import load_site
from sim.sitl.ardupilot import (
    ARDUROVER_ENV,
    ArduPilotError,
    claim_instance,
    instance_ports,
    release_instance,
    resolve_ardurover,
)

SITL = Path(__file__).resolve().parents[2] / "shared" / "sitl"
ARDUROVER = SITL / "ardurover"
POND = Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"
# Four SITL boats keep up with 30x on a 2-core machine while the planner runs (not with 50x:
# they reach ~25-40x there); 25x leaves room for other work on the machine.
SPEEDUP = 25.0

needs_sitl = pytest.mark.skipif(
    not ARDUROVER.is_file(),
    reason="needs ../shared/sitl/ardurover (ArduPilot Rover SITL; absent on a user's machine)")


def _sim(out: Path, *extra: str) -> list[str]:
    return ["sim", "--site", str(POND), "--autopilot", "ardupilot", "--ardurover", str(ARDUROVER),
            "--speedup", f"{SPEEDUP:g}", "--no-progress", *extra]


def _homes(out: Path) -> dict[str, tuple[float, float]]:
    """Each boat's --home on its last ardurover command line (its console log)."""
    homes = {}
    for console in sorted((out / "ardupilot").glob("boat-*/ardurover.log")):
        command = [line for line in console.read_text().splitlines() if line.startswith("$ ")][-1]
        lat, lon = re.search(r"--home (\S+)", command).group(1).split(",")[:2]
        homes[console.parent.name.removeprefix("boat-")] = (float(lat), float(lon))
    return homes


@needs_sitl
def test_sim_flies_real_ardupilot_boats_and_resumes_where_they_stopped(tmp_path, capsys):
    out = tmp_path / "mission"
    assert cli.main(_sim(out, "--steps", "10", "--out", str(out))) == 0
    assert "4 ArduPilot SITL boats" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert report["reason"] == "completed" and report["steps"] == 10
    assert all(math.isfinite(report[k]) for k in ("ptc", "mse_paper", "mse_plain"))
    # every frame the bridge heard was signed with the fleet key (it requires signing)
    assert "unsigned" not in report["edge"]["mavlink_rejected"]
    log = read_log(out / "mission.jsonl")
    assert len(log.steps) == 10 and all(all(s["sent"]) for s in log.steps)
    # the boats really sailed: each one's reported position got more than a cell from its start
    tracks = np.array([s["positions"] for s in log.steps])  # (step, boat, lat/lon)
    for b, vehicle in enumerate(log.header["vehicles"]):
        far = max(distance_m(*tracks[0, b], *tracks[k, b]) for k in range(len(tracks)))
        assert far > 10.0, f"{vehicle['id']} stayed within {far:.1f} m"
    # the autopilots ran sped up (a lost --speedup shows 1x); how close to the asked 25x they
    # get depends on the machine's load (14-15x with a training run beside them)
    paces = re.findall(r"ArduPilot boat \d+: \d+ simulated s at ([\d.]+)x",
                       (out / "planner.log").read_text())
    assert len(paces) == 4 and all(float(p) > 0.3 * SPEEDUP for p in paces), paces

    # a resume on the mock boats would mix two kinds of autopilot in one log: refused
    mock = ["sim", "--site", str(POND), "--speedup", f"{SPEEDUP:g}", "--no-progress",
            "--steps", "12", "--resume", str(out)]
    capsys.readouterr()
    assert cli.main(mock) == 2
    assert "resume it with --autopilot ardupilot" in capsys.readouterr().err

    # resumed: fresh autopilots boot where the stopped boats were, and fly two more steps
    saved = np.load(out / "state.npz")["extra.boat_positions"]
    assert cli.main(_sim(out, "--steps", "12", "--resume", str(out))) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["reason"] == "completed" and report["steps"] == 12
    homes = _homes(out)
    site = load_site(POND)
    for v, (lat, lon) in zip(log.header["vehicles"], saved, strict=True):
        if not site.fence.contains(lat, lon):  # a hold coasted past the edge: nearest water
            lat, lon = site.geo.cell_to_latlon(*site.geo.nearest_water_cell(lat, lon))
        assert distance_m(*homes[v["id"]], lat, lon) < 0.5


def test_sim_ardupilot_without_a_binary_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(ARDUROVER_ENV, raising=False)
    base = ["sim", "--site", str(POND), "--autopilot", "ardupilot", "--no-progress",
            "--out", str(tmp_path / "run")]
    not_executable = tmp_path / "ardurover"
    not_executable.write_text("#!/bin/sh\n")
    cases = [
        ([], ["--ardurover PATH", ARDUROVER_ENV]),
        (["--ardurover", str(tmp_path / "missing")], ["--ardurover", "missing: no such file"]),
        (["--ardurover", str(not_executable)], ["not an executable file"]),
    ]
    for extra, words in cases:
        assert cli.main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("trashfleet sim: error: "), err
        assert all(w in err[0] for w in words), err
    monkeypatch.setenv(ARDUROVER_ENV, str(tmp_path / "gone"))
    assert cli.main(base) == 2
    assert f"{ARDUROVER_ENV} {tmp_path / 'gone'}: no such file" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # refused before anything was started or written
    assert cli.main(["sim", "--site", str(POND), "--ardurover", str(not_executable)]) == 2
    assert "--ardurover is for --autopilot ardupilot" in capsys.readouterr().err


def test_an_autopilot_that_will_not_boot_is_one_line_and_leaves_no_log(tmp_path, capsys):
    fake = tmp_path / "bin" / "ardurover"
    (fake.parent / "params").mkdir(parents=True)
    for name in ("rover.parm", "motorboat.parm"):
        (fake.parent / "params" / name).write_text("")
    fake.write_text("#!/bin/sh\necho 'not really ArduPilot'\nexit 3\n")
    fake.chmod(0o755)
    out = tmp_path / "run"
    argv = ["sim", "--site", str(POND), "--autopilot", "ardupilot", "--ardurover", str(fake),
            "--steps", "2", "--no-progress", "--out", str(out)]
    for _ in range(2):  # the same --out again: no half-written mission log refuses it
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "exited with status 3 at start" in err[0], err
        assert "ardurover.log" in err[0] and not (out / "mission.jsonl").exists()
    assert "not really ArduPilot" in (out / "ardupilot" / "boat-scout-1" / "ardurover.log").read_text()


def test_the_binary_comes_from_the_flag_then_the_environment(tmp_path):
    flag, env = tmp_path / "flag-rover", tmp_path / "env-rover"
    for f in (flag, env):
        f.write_text("#!/bin/sh\n")
        f.chmod(0o755)
    environ = {ARDUROVER_ENV: str(env)}
    assert resolve_ardurover(flag, environ) == flag
    assert resolve_ardurover(None, environ) == env
    with pytest.raises(ArduPilotError, match="--ardurover PATH"):
        resolve_ardurover(None, {})


def test_an_instance_is_not_handed_out_twice_nor_where_a_port_is_taken():
    import socket

    first = claim_instance()
    try:
        with socket.socket() as taken:  # another program listens on the next one's SERIAL2
            taken.bind(("127.0.0.1", instance_ports(first + 1)[2]))
            taken.listen()
            second = claim_instance()
            release_instance(second)
        assert second not in (first, first + 1)
    finally:
        release_instance(first)
