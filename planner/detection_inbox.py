"""Which detection frames the planner fuses: per-boat acceptance rules, no networking.

The bus decodes each ``trashfleet.detections/2`` frame (:class:`~planner.messages.DetectionMsg`)
and offers it here on the asyncio loop; each mission step takes, per boat, the one frame to
fuse (:meth:`DetectionInbox.take_step_frames`). Everything runs on the caller's thread with an
injectable clock, so every rule is unit-testable without zenoh. The rules, in the order they
are checked (the reason a frame is counted under in ``rejected`` in quotes):

1. The vehicle must be one of the fleet's (``"unknown vehicle"``) once :meth:`expect` was
   told the fleet; before that at most ``max_vehicles`` ids are tracked
   (``"too many vehicles"``), so junk ids cannot grow the state without bound.
2. The stamp must lie in ``[now - max_age_s, now + max_ahead_s]`` on the receiver's clock
   (``"stale stamp"``, ``"future stamp"``): a frame from the far future can never become the
   mark every honest frame is compared with. Boats' and planner's clocks must agree to within
   ``max_ahead_s`` (GPS or NTP time).
3. Within one detector run, ``seq`` must grow (``"out of order"``, which includes duplicates),
   and by no more than an honest detector could have sent since the run's last accepted frame:
   ``seq_slack + max_rate_hz * seconds since that frame`` (``"seq jump"``). A forged
   ``seq: 2**62`` is refused instead of blinding the boat; the next honest frame is accepted.
4. A frame of another run (a restarted detector: new run id, ``seq`` from 0) replaces the
   current run at once if its stamp is newer than the last accepted frame's stamp
   (``"older run"`` otherwise: stragglers of the previous run). So a restart is heard again
   within one step, and neither a forged run nor a stale one locks the other out for good.
5. At most ``max_rate_hz`` frames per second per boat are accepted, in bursts of up to
   ``burst`` (a token bucket; ``"rate limited"``). Frames refused by 1-4 use no tokens, so
   junk cannot starve the honest frames of the same key of their share.

Only accepted frames ever move a boat's marks (run, seq, stamp). What a step fuses is each
boat's newest accepted frame since the previous step, the rule the mission has always used (a
camera frame says what is in view now; an older frame of the same step is only older news);
the frames it replaced are counted in ``dropped``. State is one small record per boat, so a
flood on one boat's key cannot push out another boat's frame.

Without authentication a forger can still win within these bounds (e.g. a run stamped up to
``max_ahead_s`` ahead holds the boat's honest run off for that long); the router's ACL, which
lets only boat X publish X's key, is what stops forgers altogether.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Final

from planner.messages import MAX_CLOCK_SKEW_S, DetectionMsg

MAX_FRAME_AGE_S: Final = 60.0  # older frames describe where the trash was, not where it is
# The most frames per second an honest detector sends. Real cameras give up to 30; simulated
# missions publish a frame per 2 s of sim time, i.e. 50 per wall second at a speedup of 100.
MAX_FRAME_RATE_HZ: Final = 100.0
RATE_BURST: Final = 100  # frames: one second at the top rate, for delivery in bunches
# Frames an honest detector may be ahead of what the rate allows: zenoh delivers in bunches
# and the loop stamps arrival late when it was busy.
SEQ_SLACK: Final = 100
MAX_VEHICLES: Final = 64  # ids tracked before the fleet is known

Clock = Callable[[], float]


class StepFrames(dict[str, DetectionMsg]):
    """Vehicle id -> the frame to fuse this step, plus what the inbox turned away since the
    previous step: ``rejected`` (by reason) and ``dropped`` (accepted, then superseded)."""

    def __init__(self, frames: dict[str, DetectionMsg], rejected: Counter[str], dropped: int):
        super().__init__(frames)
        self.rejected = rejected
        self.dropped = dropped


@dataclass
class _Track:
    """One boat: the marks of its last accepted frame, its token bucket, its pending frame."""

    run: str
    seq: int
    stamp: float
    accepted_at: float  # receiver clock
    tokens: float
    refilled_at: float
    pending: DetectionMsg | None = None


class DetectionInbox:
    """Per-boat acceptance and the frames of each step; see the module doc for the rules.

    ``vehicles`` is the fleet's ids (or None until :meth:`expect` is called). ``clock`` gives
    the receiver's unix time; the limits default to the module's constants.
    """

    def __init__(self, vehicles: Iterable[str] | None = None, *, clock: Clock = time.time,
                 max_ahead_s: float = MAX_CLOCK_SKEW_S, max_age_s: float = MAX_FRAME_AGE_S,
                 max_rate_hz: float = MAX_FRAME_RATE_HZ, burst: int = RATE_BURST,
                 seq_slack: int = SEQ_SLACK, max_vehicles: int = MAX_VEHICLES):
        if max_rate_hz <= 0 or burst < 1 or seq_slack < 0 or max_vehicles < 1:
            raise ValueError("expected max_rate_hz > 0, burst >= 1, seq_slack >= 0 and "
                             f"max_vehicles >= 1, got {max_rate_hz}, {burst}, {seq_slack} "
                             f"and {max_vehicles}")
        self.clock = clock
        self.max_ahead_s, self.max_age_s = max_ahead_s, max_age_s
        self.max_rate_hz, self.burst, self.seq_slack = max_rate_hz, burst, seq_slack
        self.max_vehicles = max_vehicles
        self.rejected: Counter[str] = Counter()
        self.dropped = 0  # accepted frames superseded before a step took them
        self.accepted = 0
        self._fleet: frozenset[str] | None = None
        self._tracks: dict[str, _Track] = {}
        self._step_rejected: Counter[str] = Counter()
        self._step_dropped = 0
        if vehicles is not None:
            self.expect(vehicles)

    @property
    def fleet(self) -> frozenset[str] | None:
        """The vehicle ids accepted, or None while any (up to ``max_vehicles``) are."""
        return self._fleet

    def current_run(self, vehicle: str) -> str | None:
        """The detector run whose frames are accepted for ``vehicle`` now (None: none yet)."""
        track = self._tracks.get(vehicle)
        return None if track is None else track.run

    def expect(self, vehicles: Iterable[str]) -> None:
        """Accept frames of these vehicle ids only, from now on; idempotent. Pending frames of
        other ids are counted as ``"unknown vehicle"`` and forgotten."""
        fleet = frozenset(vehicles)
        if fleet == self._fleet:
            return
        self._fleet = fleet
        for vehicle in [v for v in self._tracks if v not in fleet]:
            if self._tracks.pop(vehicle).pending is not None:
                self._reject("unknown vehicle")

    def offer(self, msg: DetectionMsg) -> str | None:
        """Take a decoded frame in: None if accepted, else the reason it was refused (also
        counted in :attr:`rejected`)."""
        now = self.clock()
        reason = self._refusal(msg, now)
        if reason is not None:
            return self._reject(reason)
        track = self._tracks.get(msg.vehicle)
        if track is None:
            self._tracks[msg.vehicle] = _Track(msg.run, msg.seq, msg.stamp, now,
                                               tokens=self.burst - 1, refilled_at=now,
                                               pending=msg)
        else:
            if not self._take_token(track, now):
                return self._reject("rate limited")
            if track.pending is not None:
                self.dropped += 1
                self._step_dropped += 1
            track.run, track.seq, track.stamp, track.accepted_at = (
                msg.run, msg.seq, msg.stamp, now)
            track.pending = msg
        self.accepted += 1
        return None

    def take_step_frames(self) -> StepFrames:
        """Each boat's frame to fuse this step (its newest accepted since the previous call),
        and what was refused or superseded since then; starts the next step empty."""
        frames = {}
        for vehicle, track in self._tracks.items():
            if track.pending is not None:
                frames[vehicle], track.pending = track.pending, None
        out = StepFrames(frames, self._step_rejected, self._step_dropped)
        self._step_rejected, self._step_dropped = Counter(), 0
        return out

    # -- the rules ---------------------------------------------------------------------------------
    def _refusal(self, msg: DetectionMsg, now: float) -> str | None:
        """Rules 1-4 (the module doc); None when the frame may be accepted."""
        known = self._fleet
        if known is not None and msg.vehicle not in known:
            return "unknown vehicle"
        track = self._tracks.get(msg.vehicle)
        if known is None and track is None and len(self._tracks) >= self.max_vehicles:
            return "too many vehicles"
        if msg.stamp > now + self.max_ahead_s:
            return "future stamp"
        if msg.stamp < now - self.max_age_s:
            return "stale stamp"
        if track is None:
            return None
        if msg.run != track.run:
            return None if msg.stamp > track.stamp else "older run"
        if msg.seq <= track.seq:
            return "out of order"
        if msg.seq - track.seq > self._seq_allowance(track, now):
            return "seq jump"
        return None

    def _seq_allowance(self, track: _Track, now: float) -> float:
        """How far an honest detector's seq can have grown since the track's last frame."""
        return self.seq_slack + self.max_rate_hz * max(0.0, now - track.accepted_at)

    def _take_token(self, track: _Track, now: float) -> bool:
        # max(0, ...): a wall clock stepped back (NTP) must not drain the bucket.
        elapsed = max(0.0, now - track.refilled_at)
        track.tokens = min(float(self.burst), track.tokens + elapsed * self.max_rate_hz)
        track.refilled_at = now
        if track.tokens < 1.0:
            return False
        track.tokens -= 1.0
        return True

    def _reject(self, reason: str) -> str:
        self.rejected[reason] += 1
        self._step_rejected[reason] += 1
        return reason
