"""The fence on every vehicle: uploaded before take-off, verified, restored after landing.

:class:`GeofenceUpload` does for the mission's fence (:func:`gcs_swarm.fence.mission_fence`)
what :class:`~.failsafe.GcsLossFailsafe` does for the GCS-loss failsafe, per vehicle and all
vehicles at once:

1. read the fence list the vehicle has (mission protocol, MAV_MISSION_TYPE_FENCE) and the
   fence parameters of its profile (ArduCopter FENCE_*, PX4 GF_*), to put back later;
2. upload the zones as lat/lon from the vehicle's own origin (:func:`gcs_swarm.fence.items.fence_items`),
   read them back and compare;
3. write the parameters (the enable last), read them back;
4. after landing (disarmed): the old parameters and the old list back.

A vehicle that does not take the fence stops the flight, naming it and why (the vehicles
already changed are restored first).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence

import numpy as np

from ..autopilots import AutopilotKind, profile_for
from ..errors import CommandError, FlightError, ParamError
from ..fence import Fence
from ..fence.items import fence_items, fence_params, same_items
from ..link import FleetVehicle
from ..link.codec import mavlink2
from ..link.mission_transfer import MissionItem
from ..link.together import all_or_cancel
from .failsafe import _patient

__all__ = ["GeofenceUpload"]

_FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
_ROUNDS = 3  # transfers that time out are started over this many times (each item resent 10 times)


async def _upload(v: FleetVehicle, items: list[MissionItem]) -> None:
    """The upload, started over after a timeout: on a link losing 30 % each way an item's ten
    sends all fail once in ~800, and the vehicle's last MISSION_ACK may be lost after it took
    the list (a resent last item is not answered again); an upload is idempotent."""
    for k in range(_ROUNDS):
        try:
            await v.upload_mission(items, _FENCE)
            return
        except CommandError as exc:
            if exc.result != "TIMEOUT" or k == _ROUNDS - 1:
                raise


async def _download(v: FleetVehicle) -> list[MissionItem]:
    for k in range(_ROUNDS):
        try:
            return await v.download_mission(_FENCE)
        except CommandError as exc:
            if exc.result != "TIMEOUT" or k == _ROUNDS - 1:
                raise
    raise AssertionError("unreachable")


class GeofenceUpload:
    """Put ``fence`` on every vehicle and take it off again (see the module)."""

    def __init__(self, fence: Fence, *, message: Callable[[str], None] = print) -> None:
        self.fence = fence
        self._message = message
        self.saved: dict[str, tuple[dict[str, float], list[MissionItem]]] = {}
        #: per vehicle name: the parameters written and the item count (what was verified)
        self.verified: dict[str, dict[str, float]] = {}

    async def apply(self, vehicles: Sequence[FleetVehicle], kinds: Sequence[AutopilotKind], *,
                    mission_to_local_ne_m: np.ndarray, ground_down_m: np.ndarray, keep_taken: bool = False) -> None:
        """Upload, write and verify on every vehicle; ``mission_to_local_ne_m`` (N, 2) [m] what a
        mission-frame point gains in each vehicle's local NED, ``ground_down_m`` (N,) [m] each
        vehicle's home in the mission frame (down positive). Raises FlightError naming every
        vehicle that did not take it, after putting back what it changed on every vehicle (or,
        ``keep_taken``, only on those: the others keep their verified fence)."""

        async def one(k: int, v: FleetVehicle) -> None:
            origin = v.session.origin
            if origin is None:
                raise FlightError(f"{v.name}: no GPS_GLOBAL_ORIGIN, the fence cannot be placed")
            items = fence_items(self.fence, mission_to_local_ne_m=mission_to_local_ne_m[k],
                                origin=(origin.lat_deg, origin.lon_deg, origin.alt_m))
            try:
                params = fence_params(profile_for(kinds[k]), self.fence, ground_down_m=float(ground_down_m[k]))
            except ValueError as exc:
                raise FlightError(f"{v.name}: {exc}") from None
            old_items = await _download(v)
            old = await all_or_cancel(*(_patient(v.read_param, name) for name in params))
            self.saved[v.name] = (dict(zip(params, old, strict=True)), old_items)
            await _upload(v, items)
            why = same_items(items, await _download(v))
            if why:
                raise FlightError(f"{v.name}: the fence read back is not the one sent: {why}")
            for name, value in params.items():
                await _patient(v.set_param, name, value)
            got = await all_or_cancel(*(_patient(v.read_param, name) for name in params))
            for (name, value), have in zip(params.items(), got, strict=True):
                if abs(have - value) > 1e-3 * max(1.0, abs(value)):
                    raise ParamError(v.name, name, value, "NOT_KEPT", have)
            self.verified[v.name] = {**params, "items": float(len(items))}

        results = await asyncio.gather(*(one(k, v) for k, v in enumerate(vehicles)), return_exceptions=True)
        bad = [(v, r) for v, r in zip(vehicles, results, strict=True) if isinstance(r, BaseException)]
        if not bad:
            first = next(iter(self.verified.values()), {})
            names = ", ".join(f"{k}={x:g}" for k, x in first.items())
            self._message(f"gcs-swarm: geofence uploaded and verified on {len(vehicles)} vehicle(s) "
                          f"({self.fence.inclusion.describe()}; {names})")
            return
        for _, r in bad:
            if not isinstance(r, FlightError | ParamError | CommandError | asyncio.TimeoutError | OSError):
                raise r
        await self.restore([v for v, _ in bad] if keep_taken else vehicles, quiet=True)
        raise FlightError(f"geofence not taken by {len(bad)} vehicle(s)"
                          + (" (they fly without it): " if keep_taken else ", not flying: ")
                          + "; ".join(str(r) for _, r in bad[:10]))

    async def restore(self, vehicles: Sequence[FleetVehicle], *, quiet: bool = False) -> dict[str, str]:
        """The old parameters (the enable first) and fence list back on every disarmed vehicle;
        the armed keep the fence. Returns the failures by vehicle name."""
        todo = [v for v in vehicles if v.name in self.saved]
        armed = [v for v in todo if v.heartbeat is None or v.heartbeat.armed]
        down = [v for v in todo if v not in armed]

        async def one(v: FleetVehicle) -> None:
            params, items = self.saved[v.name]
            for name, value in reversed(params.items()):  # the enable (written last) first
                await _patient(v.set_param, name, value)
            await _upload(v, items)
            del self.saved[v.name]

        results = await asyncio.gather(*(one(v) for v in down), return_exceptions=True)
        failures = {v.name: str(r) for v, r in zip(down, results, strict=True) if isinstance(r, BaseException)}
        if not quiet:
            if down and not failures:
                self._message(f"gcs-swarm: geofence parameters restored on {len(down)} vehicle(s)")
            if failures:
                self._message("gcs-swarm: could not restore the geofence: " + "; ".join(failures.values()))
            if armed:
                self._message(f"gcs-swarm: {len(armed)} vehicle(s) still armed keep the geofence: "
                              + ", ".join(v.name for v in armed[:10]))
        return failures
