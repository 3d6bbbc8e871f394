"""Flying in a field: the fence and the batteries, before take-off and in flight.

Before take-off (:meth:`FieldSafety._field_preflight`, after the GCS-loss failsafe):

- **energy**: each pack's charge left (SYS_STATUS ``battery_remaining`` of the capacity
  parameter of its profile) against the mission's predicted draw plus the landing reserve
  (:mod:`gcs_swarm.flight.energy`); short vehicles are named and nothing flies;
- **battery backstop**: each autopilot's own low-battery failsafe (ArduCopter BATT_LOW_VOLT /
  BATT_FS_LOW_ACT, PX4 BAT_LOW_THR / COM_LOW_BAT_ACT) set to land, 0.1 V a cell under the
  ground station's threshold;
- **fence**: the mission's fence uploaded and verified on every vehicle (:mod:`.geofence`).

In flight (:meth:`FieldSafety._field_tick`, from the mission loop): a vehicle whose pack reads
under ``battery_low_cell_v`` for a second is sent to its land mode: it leaves the formation's
layer straight down and lands (``battery_low`` event); the flight kernel then no longer flies
it and the rest fly around its last position, as around a lost vehicle. A vehicle outside the
fence, or taken out of its flying mode outside it (its autopilot's breach action), is reported
once (``fence_breach`` event). After landing everything set is put back.
"""

from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np

from ..autopilots import profile_for
from ..errors import FlightError, ParamError
from ..fence import Fence, check_fence, mission_fence
from ..flight.energy import energy_shortfalls, mission_energy
from ..link import FleetVehicle
from ..link.codec import mavlink2
from .failsafe import _patient
from .geofence import GeofenceUpload
from .preflight import Preflight

__all__ = ["FieldSafety"]

_SYS_STATUS = mavlink2.MAVLINK_MSG_ID_SYS_STATUS
_LOW_FOR_S = 1.0  # a pack under the threshold this long [s, ground-station time] is low (not a sag)


def cells_of(voltage_v: float) -> int:
    """The cells in series of a LiPo pack reading ``voltage_v`` [V] (4.25 V a cell at most)."""
    return max(1, math.ceil(voltage_v / 4.25)) if math.isfinite(voltage_v) and voltage_v > 0 else 0


class FieldSafety(Preflight):
    """The fence and the batteries of a live flight (see the module)."""

    geofence: GeofenceUpload | None = None
    fence: Fence | None = None

    async def _field_preflight(self) -> None:
        vs = self.vehicles
        self._cells = np.zeros(len(vs), dtype=np.int64)
        self._low_since = np.full(len(vs), np.inf)
        self._left = np.zeros(len(vs), dtype=bool)
        self._fenced_out = np.zeros(len(vs), dtype=bool)
        self._backstop: dict[str, dict[str, float]] = {}
        self._leaving: list[asyncio.Future[None]] = []
        await self._battery_preflight()
        if self.mission.spec.geofence.enabled and self.options.fence != "off":
            # the paths predicted and where each vehicle stands (it takes off and lands there)
            self.fence = mission_fence(self.mission, self._predicted_path, also_ne_m=self._ground_m[:, :2])
            if self._predicted_path is not None:
                verdict = check_fence(self.fence, self._predicted_path)
                if not verdict.ok:
                    raise FlightError(f"the mission leaves its geofence (as predicted on the autopilots found), "
                                      f"not flying: {'; '.join(verdict.breaches[:3])}")
            self.geofence = GeofenceUpload(self.fence, message=self.printer.message)
            fleet = self.fleet
            assert fleet is not None
            offset = self._live_policy().offset_ned_m
            shift = offset[None, :2] - fleet.frame.offset_ned_m[:, :2]
            try:
                await self.geofence.apply(vs, self._kinds, mission_to_local_ne_m=shift,
                                          ground_down_m=self._ground_m[:, 2], keep_taken=self.options.fence == "try")
            except FlightError as exc:
                if self.options.fence == "require":
                    raise
                # --fence try: the vehicles that took it keep it; the others fly without theirs
                self.printer.message(f"gcs-swarm: {exc} (--fence try)")
            self._emit("geofence_set", vehicles=len(self.geofence.verified), source=self.fence.source, ceiling_m=self.fence.ceiling_m,
                       action=self.fence.action, corners=len(self.fence.inclusion.vertices_ne_m))

    async def _battery_preflight(self) -> None:
        o = self.options
        vs = self.vehicles

        async def status(v: FleetVehicle) -> None:
            with contextlib.suppress(Exception):  # SITL may stream it already; judged below
                await v.command(lambda t: v.session.set_message_interval(_SYS_STATUS, 2.0, t), check=False)
            fleet = v.fleet
            deadline = fleet.now() + 5.0
            while v.session.battery is None and fleet.now() < deadline:
                await fleet.sleep(0.1)

        await asyncio.gather(*(status(v) for v in vs))
        silent = [v.name for v in vs if v.session.battery is None]
        if silent:
            self.printer.message(f"gcs-swarm: no SYS_STATUS battery from {len(silent)} vehicle(s), their energy is "
                                 f"not checked: {', '.join(silent[:10])}")
        known = [k for k, v in enumerate(vs) if v.session.battery is not None]
        if not known:
            return
        caps = await asyncio.gather(*(_patient(vs[k].read_param, profile_for(self._kinds[k]).battery.capacity_param)
                                      for k in known), return_exceptions=True)
        st = self.fleet.state() if self.fleet is not None else None
        to_start = None
        if st is not None:
            to_start = np.linalg.norm(self._ground_m[:, :2] - self.mission.start_ned_m[:, :2], axis=1)
        need = mission_energy(self.mission, hover_current_a=o.hover_current_a, to_start_m=to_start)
        names, cap, rem, idx = [], [], [], []
        for k, c in zip(known, caps, strict=True):
            b = vs[k].session.battery
            assert b is not None
            self._cells[k] = cells_of(b.voltage_v)
            if isinstance(c, BaseException) or not c > 0 or b.remaining_pct < 0:
                continue
            names.append(vs[k].name)
            cap.append(float(c))
            rem.append(b.remaining_pct)
            idx.append(k)
        if idx:
            sub = type(need)(need.flight_mah[idx], need.landing_mah, need.duration_s)
            short = energy_shortfalls(sub, names, cap, rem, reserve=o.battery_reserve)
            self._emit("energy_checked", vehicles=len(idx), need_mah=round(float(need.flight_mah.max()), 1),
                       least_left_mah=round(min(c * r / 100 for c, r in zip(cap, rem, strict=True)), 1),
                       short=len(short))
            if short:
                raise FlightError(f"not enough battery for mission {self.mission.name} on {len(short)} vehicle(s), "
                                  "not flying: " + "; ".join(short[:10]))
        if o.battery_low_cell_v > 0:
            await self._set_backstop([k for k in known if self._cells[k] > 0])

    async def _set_backstop(self, which: list[int]) -> None:
        """Each autopilot's own battery failsafe: land under the ground station's threshold less 0.1 V a cell."""
        o = self.options

        async def one(k: int) -> None:
            v = self.vehicles[k]
            b = profile_for(self._kinds[k]).battery
            low = (o.battery_low_cell_v - 0.1) * self._cells[k] if not b.low_is_fraction else 0.15
            params = {b.low_param: round(low, 2), **dict(b.also_set), b.action_param: float(b.land)}
            old = [await _patient(v.read_param, name) for name in params]
            self._backstop[v.name] = dict(zip(params, old, strict=True))
            for name, value in params.items():
                await _patient(v.set_param, name, value)

        results = await asyncio.gather(*(one(k) for k in which), return_exceptions=True)
        bad = [f"{self.vehicles[k].name}: {r}" for k, r in zip(which, results, strict=True) if isinstance(r, BaseException)]
        if bad:
            for r in results:
                if isinstance(r, BaseException) and not isinstance(r, ParamError | OSError | asyncio.TimeoutError):
                    raise r
            self.printer.message("gcs-swarm: the autopilots' battery failsafe was not set on "
                                 f"{len(bad)} vehicle(s) (the ground station still watches): " + "; ".join(bad[:5]))
        elif which:
            self.printer.message(f"gcs-swarm: battery failsafe (land) set on {len(which)} vehicle(s) as a backstop, "
                                 f"{o.battery_low_cell_v - 0.1:.2f} V a cell")

    def _field_tick(self) -> None:
        """One look at every pack and position (the mission loop calls it every ~50 ms)."""
        if not hasattr(self, "_left") or self.fleet is None:
            return
        o = self.options
        now = self.fleet.now()
        snap = self._snapshot
        for k, v in enumerate(self.vehicles):
            b = v.session.battery
            if o.battery_low_cell_v <= 0 or b is None or self._left[k] or self._cells[k] == 0:
                continue
            per_cell = b.voltage_v / self._cells[k]
            if not per_cell < o.battery_low_cell_v:
                self._low_since[k] = np.inf
                continue
            self._low_since[k] = min(self._low_since[k], now)
            if now - self._low_since[k] >= _LOW_FOR_S:
                self._left[k] = True
                self._emit("battery_low", uav=k, vehicle=v.name, voltage_v=round(b.voltage_v, 2),
                           per_cell_v=round(per_cell, 2), remaining_pct=b.remaining_pct, action="land")
                self.printer.message(f"gcs-swarm: uav {k} ({v.name}) battery low, {b.voltage_v:.2f} V "
                                     f"({per_cell:.2f} V a cell): it leaves the formation and lands")
                self._leaving.append(asyncio.ensure_future(self._leave(k, v)))
        fence = self.fence
        if fence is None or snap is None or snap.pos_ned_m is None:
            return
        why = fence.breaches(snap.pos_ned_m, floor_armed=True)
        for k, w in enumerate(why):
            if self._fenced_out[k] or not np.isfinite(snap.pos_ned_m[k]).all():
                continue
            if w is None and not snap.flying[k]:
                # out of its flying mode: its autopilot's breach, if its last warning says so (its
                # own fence may see what ours does not: its altitude above its own home)
                st = self.vehicles[k].session.last_statustext
                if st is not None and "fence" in st.text.lower() and now - st.rx_time_s < 5.0:
                    w = st.text
            if w is not None:
                self._fenced_out[k] = True
                v = self.vehicles[k]
                self._emit("fence_breach", uav=k, vehicle=v.name, why=w, action=fence.action)
                self.printer.message(f"gcs-swarm: uav {k} ({v.name}) breached the geofence ({w}); its autopilot "
                                     f"takes its action ({fence.action}), the rest fly on")

    async def _leave(self, k: int, v: FleetVehicle) -> None:
        """Take vehicle ``k`` out of the formation: its land mode, straight down from the layer."""
        try:
            await v.set_mode(profile_for(self._kinds[k]).land_mode)
        except Exception as exc:  # its own failsafe is the backstop
            self.printer.message(f"gcs-swarm: uav {k} ({v.name}) did not take its land mode ({exc}); "
                                 "its battery failsafe is the backstop")
        while v.heartbeat is None or v.heartbeat.armed:  # the mission loop ends this task with the flight
            await v.wait_change(1.0)
        self._emit("battery_landed", uav=k, vehicle=v.name)
        self.printer.message(f"gcs-swarm: uav {k} ({v.name}) landed and disarmed")

    async def _field_restore(self) -> None:
        """Put back the fence and the battery failsafe on every vehicle that has landed."""
        for task in getattr(self, "_leaving", []):
            task.cancel()
        if self.geofence is not None:
            await self.geofence.restore(self.vehicles)
        todo = [v for v in self.vehicles if v.name in self._backstop_saved()
                and v.heartbeat is not None and not v.heartbeat.armed]

        async def one(v: FleetVehicle) -> None:
            for name, value in self._backstop.pop(v.name).items():
                await _patient(v.set_param, name, value)

        await asyncio.gather(*(one(v) for v in todo), return_exceptions=True)

    def _backstop_saved(self) -> dict[str, dict[str, float]]:
        return getattr(self, "_backstop", {})
