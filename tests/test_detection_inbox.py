"""The detection inbox's acceptance rules, on a fake clock (no zenoh, no waiting)."""

from __future__ import annotations

from collections import Counter

import pytest

from planner.detection_inbox import (
    MAX_FRAME_AGE_S,
    MAX_FRAME_RATE_HZ,
    RATE_BURST,
    SEQ_SLACK,
    DetectionInbox,
)
from planner.messages import MAX_CLOCK_SKEW_S, DetectionMsg, DetectionPoint

T0 = 1_800_000_000.0
FLEET = ("scout-1", "scout-2")


class FakeClock:
    """Unix time that moves only when told to."""

    def __init__(self, now: float = T0):
        self.now = now

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def frame(seq: int, *, run: str = "run-a", vehicle: str = "scout-1", stamp: float = T0,
          points: int = 1) -> DetectionMsg:
    return DetectionMsg(vehicle=vehicle, run=run, seq=seq, stamp=stamp,
                        detections=[DetectionPoint(lat=50.3, lon=-4.1, confidence=0.5)] * points)


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def inbox(clock: FakeClock) -> DetectionInbox:
    return DetectionInbox(FLEET, clock=clock)


def test_a_huge_seq_is_refused_and_the_honest_frames_go_on(inbox: DetectionInbox,
                                                            clock: FakeClock) -> None:
    assert inbox.offer(frame(10)) is None
    clock.advance(0.1)
    assert inbox.offer(frame(2**62, stamp=clock.now)) == "seq jump"
    for seq in (11, 12, 13):
        clock.advance(0.1)
        assert inbox.offer(frame(seq, stamp=clock.now)) is None
    assert inbox.take_step_frames()["scout-1"].seq == 13
    assert inbox.rejected == Counter({"seq jump": 1})


def test_the_seq_allowance_grows_with_the_time_since_the_last_frame(
        inbox: DetectionInbox, clock: FakeClock) -> None:
    inbox.offer(frame(0))
    assert inbox.offer(frame(SEQ_SLACK + 1)) == "seq jump"  # no time has passed
    assert inbox.offer(frame(SEQ_SLACK)) is None  # within the slack
    clock.advance(10.0)  # e.g. out of radio range while the detector went on
    ahead = SEQ_SLACK + int(MAX_FRAME_RATE_HZ * 10.0)
    assert inbox.offer(frame(SEQ_SLACK + ahead + 1, stamp=clock.now)) == "seq jump"
    assert inbox.offer(frame(SEQ_SLACK + ahead, stamp=clock.now)) is None


def test_a_restarted_detector_is_heard_in_the_next_step(inbox: DetectionInbox,
                                                        clock: FakeClock) -> None:
    for seq in range(500):
        clock.advance(0.05)
        inbox.offer(frame(seq, stamp=clock.now))
    inbox.take_step_frames()
    clock.advance(2.0)
    assert inbox.offer(frame(0, run="run-b", stamp=clock.now)) is None  # seq from 0 again
    got = inbox.take_step_frames()["scout-1"]
    assert (got.run, got.seq) == ("run-b", 0)
    # a straggler of the old run, taken before the restart, does not take the boat back
    assert inbox.offer(frame(500, stamp=clock.now - 1.0)) == "older run"
    clock.advance(0.05)
    assert inbox.offer(frame(1, run="run-b", stamp=clock.now)) is None


def test_a_forged_run_cannot_lock_the_boat_out_for_good(inbox: DetectionInbox,
                                                        clock: FakeClock) -> None:
    inbox.offer(frame(0))
    # the furthest ahead a forger can stamp and still be accepted
    assert inbox.offer(frame(2**62, run="forged", stamp=T0 + MAX_CLOCK_SKEW_S)) is None
    clock.advance(1.0)
    assert inbox.offer(frame(20, stamp=clock.now)) == "older run"
    clock.advance(MAX_CLOCK_SKEW_S)  # once honest time has passed the forged stamp...
    assert inbox.offer(frame(21, stamp=clock.now)) is None  # ...the honest run is back
    assert inbox.take_step_frames()["scout-1"].run == "run-a"


@pytest.mark.parametrize(("offset", "reason"), [
    (MAX_CLOCK_SKEW_S + 0.1, "future stamp"),
    (1e9, "future stamp"),
    (-MAX_FRAME_AGE_S - 0.1, "stale stamp"),
    (-T0, "stale stamp"),
])
def test_stamps_out_of_the_window_are_refused_and_never_become_the_mark(
        inbox: DetectionInbox, offset: float, reason: str) -> None:
    inbox.offer(frame(5))
    inbox.take_step_frames()
    assert inbox.offer(frame(6, stamp=T0 + offset)) == reason
    assert inbox.offer(frame(6, run="other", stamp=T0 + offset)) == reason
    assert inbox.take_step_frames() == {}
    assert inbox.offer(frame(6, stamp=T0 + 0.01)) is None  # the mark is still seq 5 of run-a
    assert inbox.rejected == Counter({reason: 2})


def test_stamps_within_the_window_are_fine(inbox: DetectionInbox) -> None:
    assert inbox.offer(frame(0, stamp=T0 + MAX_CLOCK_SKEW_S)) is None
    assert inbox.offer(frame(1, vehicle="scout-2", stamp=T0 - MAX_FRAME_AGE_S)) is None


def test_seq_must_grow_within_a_run(inbox: DetectionInbox) -> None:
    inbox.offer(frame(7))
    assert inbox.offer(frame(7)) == "out of order"  # a duplicate
    assert inbox.offer(frame(3)) == "out of order"
    assert inbox.rejected == Counter({"out of order": 2})


def test_the_rate_cap_drops_the_excess_and_refills(inbox: DetectionInbox,
                                                   clock: FakeClock) -> None:
    results = [inbox.offer(frame(seq)) for seq in range(RATE_BURST + 10)]
    assert results.count(None) == RATE_BURST
    assert inbox.rejected == Counter({"rate limited": 10})
    clock.advance(1.5 / MAX_FRAME_RATE_HZ)  # one token back (and a half: float stamps)
    assert inbox.offer(frame(RATE_BURST + 20, stamp=clock.now)) is None
    assert inbox.offer(frame(RATE_BURST + 21, stamp=clock.now)) == "rate limited"


def test_refused_frames_use_no_tokens(inbox: DetectionInbox) -> None:
    inbox.offer(frame(10))
    for _ in range(5 * RATE_BURST):
        assert inbox.offer(frame(1)) == "out of order"
    assert inbox.offer(frame(11)) is None


def test_a_flood_on_one_key_leaves_the_other_boats_frames_alone(inbox: DetectionInbox) -> None:
    assert inbox.offer(frame(0, vehicle="scout-2", points=3)) is None
    for seq in range(10_000):
        inbox.offer(frame(seq, points=0))
    frames = inbox.take_step_frames()
    assert len(frames["scout-2"].detections) == 3
    assert frames["scout-1"].seq == RATE_BURST - 1
    # beyond the slack, the seq rule refuses them before the rate cap does
    assert inbox.rejected == Counter({"rate limited": SEQ_SLACK,
                                      "seq jump": 10_000 - RATE_BURST - SEQ_SLACK})


def test_a_step_fuses_each_boats_newest_frame_once(inbox: DetectionInbox,
                                                   clock: FakeClock) -> None:
    for seq in range(3):
        clock.advance(0.1)
        inbox.offer(frame(seq, stamp=clock.now))
    inbox.offer(frame(0, vehicle="scout-2", stamp=clock.now))
    inbox.offer(frame(0))  # refused: out of order
    frames = inbox.take_step_frames()
    assert {v: m.seq for v, m in frames.items()} == {"scout-1": 2, "scout-2": 0}
    assert (frames.rejected, frames.dropped) == (Counter({"out of order": 1}), 2)
    again = inbox.take_step_frames()
    assert (dict(again), again.rejected, again.dropped) == ({}, Counter(), 0)
    assert (inbox.accepted, inbox.dropped) == (4, 2)


def test_unknown_vehicles_are_counted(inbox: DetectionInbox) -> None:
    assert inbox.offer(frame(0, vehicle="intruder")) == "unknown vehicle"
    assert inbox.take_step_frames() == {}
    assert inbox.rejected == Counter({"unknown vehicle": 1})


def test_before_the_fleet_is_known_the_ids_tracked_are_bounded(clock: FakeClock) -> None:
    inbox = DetectionInbox(clock=clock, max_vehicles=3)
    assert [inbox.offer(frame(0, vehicle=f"boat-{i}")) for i in range(5)] == [
        None, None, None, "too many vehicles", "too many vehicles"]
    assert inbox.offer(frame(1, vehicle="boat-0")) is None  # a tracked one goes on
    inbox.expect(["boat-0", "boat-9"])  # the fleet: pending frames of the others go
    assert inbox.rejected["unknown vehicle"] == 2
    assert list(inbox.take_step_frames()) == ["boat-0"]
    assert inbox.offer(frame(0, vehicle="boat-9")) is None
    assert inbox.fleet == frozenset({"boat-0", "boat-9"})


def test_limits_are_checked() -> None:
    with pytest.raises(ValueError, match="max_rate_hz > 0"):
        DetectionInbox(max_rate_hz=0)
