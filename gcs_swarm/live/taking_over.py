"""Taking over the airborne fleet of a flight whose ground station died (``FlyOptions.resume_from``).

Which discovered vehicle is which uav of the flight taken over (by hardware id,
:meth:`TakingOver._match_takeover`), who of them is flying (:meth:`~TakingOver._check_airborne`),
the failsafe values a landing restores (:meth:`~TakingOver._adopt_failsafe`), and the takeover
itself: a hold streamed where each vehicle is, then GUIDED / OFFBOARD, and the form-up's target
(:meth:`~TakingOver._take_over`). The record, the log's last tick and the matching rules are
:mod:`gcs_swarm.live.takeover`'s; the record is read by the ground floor (before any link opens)
and written by the flight log's (:mod:`gcs_swarm.live.flight_records`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..autopilots import profile_for
from ..link.together import all_or_cancel
from .setpoint_loop import SetpointLoop
from .takeover import Found, TakeoverError, TakeoverRecord, flying_mask, match_vehicles

__all__ = ["TakingOver"]

FloatArray = NDArray[np.float64]

_AIRBORNE_M = 1.0  # a vehicle taken over is flying when armed and this high above its ground [m]


class TakingOver(SetpointLoop):
    """Taking a fleet over (see the module)."""

    async def _match_takeover(self, rec: TakeoverRecord) -> list[int]:
        """``order[i]``: the discovered vehicle that is uav ``i`` of the flight taken over
        (:func:`gcs_swarm.live.takeover.match_vehicles`; same autopilot required)."""
        # the hardware ids: AUTOPILOT_VERSION was asked for with the telemetry
        deadline = self._fleet_now() + 5.0
        while any(v.session.version is None for v in self.vehicles) and self._fleet_now() < deadline:
            await self._sleep_fleet(0.2)
        found = [Found(name=v.name, sysid=v.sysid, compid=v.key[2], link=v.key[0],
                       hardware_id=v.session.version.hardware_id if v.session.version is not None else "",
                       origin=(o.lat_deg, o.lon_deg, o.alt_m) if (o := v.session.origin) is not None else None)
                  for v in self.vehicles]
        order, notes = match_vehicles(rec, found)
        for note in notes:
            self.printer.message(f"gcs-swarm: {note}")
        kinds = [self.vehicles[k].session.autopilot for k in order]
        bad = [f"uav {i} ({self.vehicles[k].name}) is {kind.value if kind else 'unknown'}, the flight flew "
               f"{rec.vehicles[i].autopilot}" for i, (k, kind) in enumerate(zip(order, kinds, strict=True))
               if kind is None or kind.value != rec.vehicles[i].autopilot]
        if bad:
            raise TakeoverError("cannot take the fleet over: " + "; ".join(bad[:10]))
        return order

    def _check_airborne(self, pos_ned_m: FloatArray) -> None:
        """Who of a fleet taken over is flying (``pos_ned_m`` [m; mission NED]; see
        :func:`~gcs_swarm.live.takeover.flying_mask`)."""
        armed = np.array([bool(v.heartbeat is not None and v.heartbeat.armed) for v in self.vehicles])
        flying, note = flying_mask(self._ground_m[:, 2], pos_ned_m[:, 2], armed, [v.name for v in self.vehicles],
                                   then=self.options.then, airborne_m=_AIRBORNE_M)
        self._grounded = ~flying
        if note:
            self.printer.message(f"gcs-swarm: {note}")

    def _adopt_failsafe(self, rec: TakeoverRecord) -> None:
        """The values a landing restores are those the vehicles had before the first flight set
        its failsafe (they now hold that flight's, which :meth:`GcsLossFailsafe.apply` just read)."""
        for v, rv in zip(self.vehicles, rec.vehicles, strict=True):
            if rv.failsafe_before:
                self.failsafe.saved[v.name] = dict(rv.failsafe_before)

    async def _take_over(self) -> None:
        """Take the flying vehicles back from their own failsafes: a hold where each is, inside
        the collision guard, then GUIDED / OFFBOARD (confirmed in HEARTBEAT); the form-up target
        is the log's last tick (``continue``) or the launch grid at altitude (``home``)."""
        fleet = self.fleet
        assert fleet is not None and self._grounded is not None
        self._phases.go("takeover")
        control, policy = self.control, self._live_policy()
        up = ~self._grounded
        here = fleet.state().pos_ned_m - policy.offset_ned_m
        here = np.where(np.isfinite(here), here, self._ground_m)
        # what their own failsafes made of them, for the operator (before anything is sent)
        found = sorted({v.heartbeat.mode for v in self.vehicles if v.heartbeat is not None and up[v.index]})
        control.hold_ned_m = here.copy()
        policy.stream_mask = up.copy()
        self._start_loop()
        # PX4 enters OFFBOARD only after a second of setpoints; ArduPilot takes them once in GUIDED
        stream_s = max((profile_for(k).mode_entry_stream_s for k, u in zip(self._kinds, up, strict=True) if u),
                       default=0.0)
        await self._sleep_fleet(stream_s if stream_s > 0 else 2.0 / self.options.rate_hz)
        self._check_loop()
        todo = [v for v in self.vehicles if up[v.index]]
        await self._guarded(all_or_cancel(*(v.set_mode(self._flying_modes[v.index]) for v in todo)))
        target = self.resume_state.pos_ned_m.copy() if self.resume_state is not None else self._launch_at_altitude()
        control.target_ned_m = np.where(up[:, None], target, here)
        control.hold_ned_m = None
        policy.stream_mask = None  # from now on the health tracker decides
        state = self.resume_state
        self._emit("taken_over", vehicles=len(todo), not_flying=int((~up).sum()), modes_found="/".join(found),
                   then=self.options.then, t_mission_s=round(state.t_mission_s, 3) if state is not None else None,
                   stage=state.stage_name if state is not None else None)
