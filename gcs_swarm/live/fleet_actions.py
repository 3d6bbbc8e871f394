"""Fleet-wide actions: hold, return, land and kill, each confirmed on every vehicle or named.

:meth:`FleetActions.fleet_action` is what the keyboard (:mod:`gcs_swarm.live.keys`), the web
view and MQTT (:mod:`gcs_swarm.mqtt.commands`) call. In any phase before the end it stops the
flight (no more setpoints) and sends the action to every vehicle through the one landing route,
:func:`gcs_swarm.live.landing.bring_down`: each command retried with a backoff, confirmed by its
COMMAND_ACK and by the vehicle's HEARTBEAT (the commanded mode, or disarmed), and the vehicles
that did not confirm named in the event ``fleet_action_result`` (the status line prints it,
MQTT publishes it, the web view shows it).

* ``hold``: every vehicle into its autopilot's hold mode (ArduCopter BRAKE, PX4 HOLD); the
  ground station then waits for the next action (return, land or kill), the fleet hovering
  under its autopilots' own control. (``pause`` is another thing: the mission clock stops
  and the ground station holds the formation with its setpoints.)
* ``rtl``: every vehicle's return altitude is layered first (ArduCopter RTL_ALT [cm], PX4
  RTL_RETURN_ALT [m], from the profile: the mission's altitude plus ``k`` layers for the
  ``k``-th vehicle, a layer ``FlyOptions.rtl_layer_m``, by default the safety diameter), so
  the vehicles fly home at different heights instead of converging; then RTL, until disarmed.
  The altitudes they had are written back once they are down.
* ``land``: land where they are, until disarmed.
* ``kill``: MAV_CMD_COMPONENT_ARM_DISARM with param2 21196 (force disarm): the motors stop
  and an airborne vehicle falls. Refused unless ``confirm=True`` (every console asks first).

An action given while another is being carried out replaces it (the running one is
cancelled, its confirmations so far are kept in its report).
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any, Literal

from ..autopilots import ARDUCOPTER, PROFILES
from ..errors import FlightError, GcsSwarmError
from .flight_phases import FlightPhases
from .landing import LandingReport

__all__ = ["FLEET_ACTIONS", "FleetAction", "FleetActions"]

FleetAction = Literal["hold", "rtl", "land", "kill"]
#: The fleet-wide actions, as the consoles name them (``return`` is ``rtl``).
FLEET_ACTIONS: tuple[str, ...] = ("hold", "rtl", "land", "kill")
_PARAM_WAIT_S = 10.0  # for each vehicle's RTL altitude to be written [s, ground-station time]


class FleetActions(FlightPhases):
    """The fleet-wide actions (see the module)."""

    _actions: asyncio.Queue[str] | None = None
    _stay_on_hold = False
    #: per uav, the RTL altitude parameter and the value it had before a fleet-wide return
    _rtl_saved: dict[int, tuple[str, float]]
    #: the last fleet-wide action's report (None before one)
    fleet_report: LandingReport | None = None

    def fleet_action(self, action: str, *, confirm: bool = False) -> None:
        """Hold, return (``rtl``; ``return`` is taken too), land or kill every vehicle (see the
        module). Raises FlightError for an unknown action, a kill not confirmed, or a flight
        that has ended."""
        action = "rtl" if action == "return" else action
        if action not in FLEET_ACTIONS:
            raise FlightError(f"fleet action must be one of hold, return, land, kill; got {action!r}")
        if action == "kill" and not confirm:
            raise FlightError("kill stops every vehicle's motors at once (an airborne vehicle falls): "
                              "it must be confirmed")
        if self.phase in ("done", "failed"):
            raise FlightError(f"{action}: the flight has ended (phase {self.phase})")
        self._emit("fleet_action", action=action, phase=self.phase)
        if action == "hold":
            self._stay_on_hold = True
        if self.phase == "landing":
            self._queue().put_nowait(action)  # replaces what is being carried out
            return
        self._abort = action
        self._abort_event.set()

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._rtl_saved = {}

    def _queue(self) -> asyncio.Queue[str]:
        if self._actions is None:
            self._actions = asyncio.Queue()
        return self._actions

    async def _carry_out(self, action: str, timeout_s: float) -> LandingReport:
        """Bring every vehicle down (or hold, or kill) as ``action`` says, then each fleet-wide
        action given meanwhile; a fleet-wide hold waits for the next one. Returns the last report."""
        queue = self._queue()
        while True:
            if action == "rtl":
                await self._layer_rtl()
            job = asyncio.ensure_future(self._bring_down(action, timeout_s))
            nxt = asyncio.ensure_future(queue.get())
            done, _ = await asyncio.wait({job, nxt}, return_when=asyncio.FIRST_COMPLETED)
            if nxt in done and job not in done:
                job.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await job
                action = nxt.result()
                continue
            if nxt not in done:
                nxt.cancel()
            report = job.result()
            await self._restore_rtl(report)
            if self._abort in FLEET_ACTIONS or self.fleet_report is not None or nxt in done:
                self.fleet_report = report
                self._emit("fleet_action_result", action=action, ok=report.ok, confirmed=len(report.confirmed),
                           not_confirmed=dict(list(report.not_confirmed.items())[:50]),
                           acks={k: report.acks.get(k, "none") for k in list(report.not_confirmed)[:50]})
                if not report.ok:
                    self.printer.message(f"gcs-swarm: {report.line}")
            if nxt in done:  # given just as this one ended
                action = nxt.result()
                continue
            airborne = any(v.heartbeat is not None and v.heartbeat.armed for v in self.vehicles)
            if action == "hold" and self._stay_on_hold and airborne:  # (a fleet on the ground just ends)
                self.printer.message("gcs-swarm: every vehicle holds; waiting for return, land or kill")
                action = await queue.get()
                continue
            return report

    async def _layer_rtl(self) -> None:
        """Each vehicle's RTL altitude, layered (see the module); one not written is named and
        returns at the altitude it has."""
        layer = self.options.rtl_layer_m or 2.0 * self.mission.safety_radius_m
        base = self.mission.altitude_m
        saved = self._rtl_saved

        async def one(k: int) -> None:
            v = self.vehicles[k]
            facts = PROFILES.get(v.session.autopilot, ARDUCOPTER).readiness  # type: ignore[arg-type]
            alt_m = min(facts.rtl_alt_max_m, max(facts.rtl_alt_min_m, base + layer * (k + 1)))
            try:
                if k not in saved:
                    old = await asyncio.wait_for(v.read_param(facts.rtl_alt_param), _PARAM_WAIT_S)
                    saved[k] = (facts.rtl_alt_param, old)
                await asyncio.wait_for(v.set_param(facts.rtl_alt_param, alt_m * facts.rtl_alt_units_per_m),
                                       _PARAM_WAIT_S)
            except (TimeoutError, GcsSwarmError, OSError, ValueError) as exc:
                self.printer.message(f"gcs-swarm: {v.name}: {facts.rtl_alt_param} not set to {alt_m:g} m "
                                     f"({exc or 'no answer'}); it returns at the altitude it has")

        await asyncio.gather(*(one(k) for k in range(len(self.vehicles))))
        self._emit("rtl_layered", base_m=round(base + layer, 2), layer_m=round(layer, 2),
                   top_m=round(base + layer * len(self.vehicles), 2))

    async def _restore_rtl(self, report: LandingReport) -> None:
        """The RTL altitudes they had, written back to the vehicles that are down."""
        saved = self._rtl_saved
        down = set(report.confirmed) if report.action in ("land", "rtl", "kill") else set()
        for k, (name, value) in list(saved.items()):
            v = self.vehicles[k]
            if v.name in down:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(v.set_param(name, value), _PARAM_WAIT_S)
                del saved[k]
