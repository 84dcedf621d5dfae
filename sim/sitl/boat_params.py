"""The vehicle side of the MAVLink parameter protocol for :class:`~sim.sitl.boat.SitlBoat`.

PARAM_REQUEST_READ by name (answered with index 65535) or by index; PARAM_SET (echoed; an
unknown name gets no answer, as on ArduPilot); PARAM_REQUEST_LIST (the firmware banner, then
every index once, paced over ticks). The table itself is :mod:`sim.sitl.autopilot_params`.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot_params import ParamTable
from .boat_model import BoatModel
from .boat_telemetry import FIRMWARE

_PARAMS_PER_TICK = 40  # a parameter list goes out paced, not in one burst


class _ParamProtocol:
    """The boat's parameter server: reads, sets and the paced full list.

    It answers from and sets the boat's ``parameters`` table, and keeps the list's queue
    (``_param_queue``, drained by the boat's tick through ``_send_params``); a new value that
    matters at once reaches the motion model (WP_RADIUS) or the fence (FENCE_ENABLE sets
    ``_fence_enabled`` from :class:`~sim.sitl.boat_fence._FenceBehaviour`'s
    ``_fence_mask_from_param``).
    """

    parameters: ParamTable
    model: BoatModel
    _param_queue: list[int]
    _fence_enable_param: float
    _fence_enabled: int
    _send: Callable[[mavlink.MAVLink_message], None]
    _send_text: Callable[[int, str], None]
    _fence_mask_from_param: Callable[[], int]

    def _param_value(self, name: str, index: int) -> mavlink.MAVLink_message:
        table = self.parameters
        return mavlink.MAVLink_param_value_message(
            name.encode(), table[name], table.type_of(name), len(table), index)

    def _on_param_read(self, msg) -> None:
        if msg.param_index >= 0:
            name = self.parameters.name_at(msg.param_index)
            if name is not None:
                self._send(self._param_value(name, msg.param_index))
            return
        name = _param_name(msg.param_id)
        if name in self.parameters:  # an unknown name gets no answer, as on ArduPilot
            self._send(self._param_value(name, 65535))

    def _on_param_set(self, msg) -> None:
        name = _param_name(msg.param_id)
        if name not in self.parameters:
            return  # ArduPilot stays silent
        self.parameters.set(name, msg.param_value)
        self._param_changed(name)
        self._send(self._param_value(name, 65535))

    def _param_changed(self, name: str) -> None:
        """What a new value changes at once (WP_SPEED waits for the next mode entry)."""
        if name == "WP_RADIUS":
            self.model.acceptance_radius_m = self.parameters["WP_RADIUS"]
        elif name == "FENCE_ENABLE" and self.parameters[name] != self._fence_enable_param:
            self._fence_enable_param = self.parameters[name]
            self._fence_enabled = self._fence_mask_from_param()

    def _on_param_list(self, msg) -> None:
        self._send_text(mavlink.MAV_SEVERITY_INFO, FIRMWARE)  # ArduPilot's banner comes first
        self._param_queue = list(range(len(self.parameters)))

    def _send_params(self) -> None:
        batch, self._param_queue = (self._param_queue[:_PARAMS_PER_TICK],
                                    self._param_queue[_PARAMS_PER_TICK:])
        for index in batch:
            name = self.parameters.name_at(index)
            assert name is not None  # the queue holds indices of the table (_on_param_list)
            self._send(self._param_value(name, index))


def _param_name(raw: str | bytes) -> str:
    """A PARAM_* name field as text (pymavlink gives str, NUL padding stripped)."""
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\0", 1)[0]
