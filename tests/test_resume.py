"""A killed planner resumes: whole simulated missions in a child process, killed for real.

The child is ``trashfleet sim`` on the test pond (SITL-like boats over real MAVLink bytes,
real Zenoh, all on loopback). It is SIGKILLed at a random step (or sent SIGTERM), then
``trashfleet sim --resume`` continues it in the same folder; the log must hold every step
exactly once, the versions must run on, and the model restored must be the one of the last
step logged before the kill.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from planner.mission_log import MissionLog, read_log
from planner.mission_state import MissionState

POND = Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"
STEPS = 24
CLI = "import sys; from planner.cli import main; sys.exit(main())"


def sim_command(*args: str) -> list[str]:
    return [sys.executable, "-c", CLI, "sim", "--site", str(POND), "--speedup", "100",
            "--steps", str(STEPS), "--no-progress", *args]


def logged_steps(log: Path) -> int:
    """Complete step records in a log being written (0 while it does not exist)."""
    try:
        lines = log.read_bytes().split(b"\n")[:-1]  # the part after the last newline may be cut
    except FileNotFoundError:
        return 0
    return sum(1 for line in lines if b'"type": "step"' in line)


def start_and_signal(out: Path, at_step: int, sig: int) -> subprocess.CompletedProcess:
    """Run a simulated mission into ``out`` and send ``sig`` once ``at_step`` steps are logged."""
    child = subprocess.Popen(sim_command("--out", str(out)), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while logged_steps(out / "mission.jsonl") < at_step:
        if child.poll() is not None or time.monotonic() > deadline:
            child.kill()
            out_, err = child.communicate()
            pytest.fail(f"the mission ended before step {at_step}: {out_}\n{err}")
        time.sleep(0.01)
    child.send_signal(sig)
    stdout, stderr = child.communicate(timeout=60)
    return subprocess.CompletedProcess(child.args, child.returncode, stdout, stderr)


def resume(out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(sim_command("--resume", str(out)), check=False, capture_output=True,
                          text=True,
                          timeout=180)


def test_a_sigkilled_mission_resumes_with_every_step_once_and_the_same_model(tmp_path):
    out = tmp_path / "run"
    kill_at = random.Random(os.getpid()).randint(3, STEPS - 6)
    killed = start_and_signal(out, kill_at, signal.SIGKILL)
    assert killed.returncode == -signal.SIGKILL
    before = read_log(out / "mission.jsonl")
    assert before.end is None  # SIGKILL: nobody wrote an end record
    saved = MissionState.load(out)
    # the kill may land between a step's record and its state: that step is planned again
    assert saved.steps_done in (len(before.steps), len(before.steps) - 1)
    assert saved.steps_done >= kill_at - 1
    digest_at_kill = {s["step"]: s["model_digest"] for s in before.steps}

    done = resume(out)
    assert done.returncode == 0, done.stderr
    log = read_log(out / "mission.jsonl")
    assert [s["step"] for s in log.steps] == list(range(STEPS))  # none lost, none twice
    assert [s["version"] for s in log.steps] == list(range(1, STEPS + 1))
    assert log.end["reason"] == "completed" and log.end["steps"] == STEPS
    (resumed,) = log.resumes
    assert resumed["from_step"] == saved.steps_done
    # the model the resumed planner starts from is the one after the last saved step
    assert resumed["model_digest"] == digest_at_kill[saved.steps_done - 1]
    assert log.steps[saved.steps_done - 1]["model_digest"] == resumed["model_digest"]
    runs = {s["run"] for s in log.steps}
    assert len(runs) == 2 and resumed["run"] in runs and len(resumed["runs"]) == 2
    report = json.loads((out / "report.json").read_text())
    assert report["steps"] == STEPS and report["reason"] == "completed"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_a_signal_holds_writes_the_end_record_and_the_mission_can_go_on(tmp_path, sig):
    out = tmp_path / "run"
    stopped = start_and_signal(out, 4, sig)
    assert stopped.returncode == 128 + sig, stopped.stderr
    assert f"stopped by {sig.name}" in stopped.stdout
    log = read_log(out / "mission.jsonl")
    assert log.end["reason"] == f"cancelled ({sig.name})"
    assert log.end["steps"] == len(log.steps) >= 4
    assert "edge" in log.end and "zenoh_rejected" in log.end["edge"]
    events = (out / "planner.log").read_text()  # the run folder's log gets INFO and up
    assert "system 1 found" in events and "system 4 found" in events

    done = resume(out)
    assert done.returncode == 0, done.stderr
    log = read_log(out / "mission.jsonl")
    assert [s["step"] for s in log.steps] == list(range(STEPS))
    assert [e["reason"] for e in log.stops] == [f"cancelled ({sig.name})"]  # kept on record
    assert log.end["reason"] == "completed"


def test_resume_cuts_a_step_logged_after_the_last_saved_state_and_a_cut_line(tmp_path):
    path = tmp_path / "mission.jsonl"
    with MissionLog(path) as log:
        log.header(format_check=True, site="s", mask=["1"])
        log.step(step=0)
        keep = log.bytes_written
        log.step(step=1)  # logged, but the state was not saved before the kill
        log.end(reason="cancelled (SIGINT)", steps=2)
    with open(path, "ab") as f:
        f.write(b'{"type": "step", "step": 2, "pos')  # the kill cut this line
    with MissionLog.resume(path, keep) as log:
        log.resumed(run="r2", from_step=1)
        log.step(step=1)
    mission = read_log(path)
    assert [s["step"] for s in mission.steps] == [0, 1]
    assert [e["reason"] for e in mission.stops] == ["cancelled (SIGINT)"]
    assert mission.skipped == []


def test_a_cut_last_line_is_skipped_and_named(tmp_path):
    path = tmp_path / "mission.jsonl"
    with MissionLog(path) as log:
        log.header(site="s", mask=["1"])
        log.step(step=0)
    with open(path, "ab") as f:
        f.write(b'{"type": "step", "st')
    mission = read_log(path)
    assert len(mission.steps) == 1
    assert mission.skipped == [(3, "cut short or not JSON")]
    assert "skipped 1 unreadable line (3: cut short" in mission.skipped_summary()


def test_a_damaged_or_foreign_state_is_refused_saying_why(tmp_path):
    from planner.mission_state import MissionStateError

    (tmp_path / "state.npz").write_bytes(b"PK\x03\x04 cut by the power loss")
    with pytest.raises(MissionStateError, match="expected a trashfleet-mission-state/1 file"):
        MissionState.load(tmp_path)
    state = MissionState(steps_done=3, runs=[], log_bytes=10, belief={}, belief_head=0,
                         meta={"site": "test-pond", "vehicles": ["scout-1", "scout-2"]})
    state.check_site("test-pond", ["scout-1", "scout-2"])
    with pytest.raises(MissionStateError, match="resume with that site file"):
        state.check_site("plymouth-sound", ["scout-1", "scout-2"])


@pytest.mark.parametrize("saved", [
    "junk", {"scout-1": "junk"}, {"scout-1": {"A" * 40: 1.0}}, {"scout-1": {"WP_SPEED": "x"}},
    {"scout-1": {"WP_SPEED": float("nan")}}, {"scout-1": {"WP_SPEED": True}},
])
def test_saved_autopilot_originals_that_are_not_a_parameter_table_are_refused(saved):
    """The names and values go to the autopilots at the end of a resumed mission: a damaged
    or forged state must stop at the resume, in one line, not crash the shutdown."""
    from planner.mission_state import MissionStateError

    state = MissionState(steps_done=1, runs=[], log_bytes=0, belief={}, belief_head=0,
                         meta={"autopilot_originals": saved})
    with pytest.raises(MissionStateError, match="autopilot_originals"):
        state.autopilot_originals()
    good = MissionState(steps_done=1, runs=[], log_bytes=0, belief={}, belief_head=0,
                        meta={"autopilot_originals": {"scout-1": {"WP_SPEED": 5}}})
    assert good.autopilot_originals() == {"scout-1": {"WP_SPEED": 5.0}}


def test_a_boat_that_stopped_beyond_the_water_restarts_at_the_nearest_water_cell() -> None:
    """An autopilot refuses to arm while it breaches its fence: a resumed boat whose saved
    position is off the water starts at the nearest water cell; one on the water where it was."""
    import numpy as np

    from bridge import distance_m
    from planner.simulate import SimOptions, SimulatedFleet
    from planner.site import load_site

    site = load_site(POND)
    fleet = SimulatedFleet(site, SimOptions(out=Path("unused")), endpoints=[])
    water = [fleet._start_position(i) for i in range(len(site.vehicles))]
    north = float(site.geo.cell_to_latlon(0, 0)[0]) + 0.001  # ~110 m north of the grid
    outside = (north, water[1][1])
    assert not site.fence.contains(*outside)
    fleet._restore({**fleet.snapshot(),
                    "boat_positions": np.array([water[0], outside, *water[2:]], float)})
    assert fleet._start_position(0) == water[0]
    moved = fleet._start_position(1)
    assert site.fence.contains(*moved)
    row, col = site.geo.nearest_water_cell(*outside)
    assert distance_m(*moved, *site.geo.cell_to_latlon(row, col)) < 0.01
