"""The fleet's setpoint stream: one acceleration (or velocity + acceleration) setpoint per
vehicle per tick, encoded in one NumPy batch, signed, sent oldest telemetry first.

:class:`SetpointStream` is what :meth:`~gcs_swarm.link.FleetLink.send_accel_setpoints` runs:
the commands are checked (shape, finite), rotated into each vehicle's own NED, stamped with
its estimated ``time_boot_ms``, framed by :class:`~gcs_swarm.wire.AccelSetpointBatch` (signed
all at once when every vehicle has a key), and each vehicle's frame goes out on its link with
the link's HEARTBEAT riding along when one is due (:mod:`.heartbeats`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..clock import wall_s
from ..errors import ControllerError
from ..wire import FRAME_LEN, AccelSetpointBatch
from ..wire.hot import SET_POSITION_TARGET_LOCAL_NED
from ..wire.signing import sign_rows, sign_unsigned
from .heartbeats import GcsHeartbeats
from .protocol import FleetProtocol
from .signing import LinkSigning
from .tlog import TlogWriter
from .vehicle import FleetVehicle

__all__ = ["SetpointStream"]


class SetpointStream:
    """The setpoints of a fleet's vehicles (see the module).

    Parameters
    ----------
    protocol : FleetProtocol
        The common frame, each vehicle's clock and when its telemetry arrived.
    heartbeats : GcsHeartbeats
        Our HEARTBEATs, which ride along when due.
    signing : LinkSigning, optional
    clock : callable
        Ground-station time [s] (monotonic).
    gcs_system, gcs_component : int
        Our ids.
    """

    def __init__(self, protocol: FleetProtocol, heartbeats: GcsHeartbeats, signing: LinkSigning | None,
                 clock: Callable[[], float], *, gcs_system: int, gcs_component: int) -> None:
        self.protocol = protocol
        self.heartbeats = heartbeats
        self.signing = signing
        self.now = clock
        self._gcs = (gcs_system, gcs_component)
        self.vehicles: list[FleetVehicle] = []
        self._shared: list[bool] = []  # per vehicle: behind a shared (udpin) port
        self._batch: AccelSetpointBatch | None = None
        #: Where what is sent is logged (set while the fleet runs).
        self.tlog: TlogWriter | None = None
        #: When each vehicle's latest setpoint left [s, ground-station time; NaN: none yet].
        self.sent_s = np.zeros(0)

    def set_vehicles(self, vehicles: Sequence[FleetVehicle], shared: Sequence[bool]) -> None:
        """The fleet's vehicles in order, and which are behind a shared ``udpin`` port (reached
        at the peer they send from)."""
        self.vehicles = list(vehicles)
        self._shared = list(shared)
        self.sent_s = np.full(len(self.vehicles), np.nan)
        self._batch = AccelSetpointBatch([v.key[1] for v in vehicles], [v.key[2] for v in vehicles],
                                         gcs_system=self._gcs[0], gcs_component=self._gcs[1])

    def send(self, accel_ned_mps2: ArrayLike, mask: ArrayLike | None = None, *,
             vel_ned_mps: ArrayLike | None = None) -> None:
        """:meth:`gcs_swarm.link.FleetLink.send_accel_setpoints`: the arguments and what is
        sent are documented there."""
        assert self._batch is not None
        vehicles = self.vehicles
        a = np.asarray(accel_ned_mps2, dtype=np.float64)
        n = len(vehicles)
        if a.shape != (n, 3):
            raise ControllerError(f"send_accel_setpoints: expected shape ({n}, 3), got {a.shape}")
        send = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if send.shape != (n,):
            raise ControllerError(f"send_accel_setpoints: mask must have shape ({n},), got {send.shape}")
        bad = ~np.isfinite(a).all(axis=1) & send
        if bad.any():
            names = [vehicles[i].name for i in np.flatnonzero(bad)[:5]]
            raise ControllerError(f"send_accel_setpoints: non-finite acceleration for {names}")
        vel = None
        if vel_ned_mps is not None:
            vel = np.asarray(vel_ned_mps, dtype=np.float64)
            if vel.shape != (n, 3):
                raise ControllerError(f"send_accel_setpoints: vel_ned_mps must have shape ({n}, 3), got {vel.shape}")
            bad = ~np.isfinite(vel).all(axis=1) & send
            if bad.any():
                names = [vehicles[i].name for i in np.flatnonzero(bad)[:5]]
                raise ControllerError(f"send_accel_setpoints: non-finite velocity for {names}")
        now = self.now()
        if not send.all():
            a = np.where(send[:, None], a, 0.0)
            if vel is not None:
                vel = np.where(send[:, None], vel, 0.0)
        protocol = self.protocol
        frame = protocol.frame
        local = frame.vectors_to_local(a)
        vel_local = None if vel is None else frame.vectors_to_local(vel)
        rows = np.flatnonzero(send)
        if not rows.size:
            return
        # the vehicles whose telemetry is oldest first: theirs has waited longest
        rows = rows[np.argsort(protocol.rx_time_s[rows], kind="stable")]
        t = protocol.vehicle_times_s(now)[rows]
        tms = np.where(np.isfinite(t), np.nan_to_num(t) * 1000.0, 0.0).astype(np.int64)
        chosen = [vehicles[i] for i in rows.tolist()]
        seqs = [v.session.codec.take_seq() for v in chosen]
        signing = self.signing
        keys = [] if signing is None else [signing.key_for(v.sysid) for v in chosen]
        all_signed = bool(keys) and all(k is not None for k in keys)
        buf = self._batch.encode_buffer(local[rows], tms, seqs, rows=rows,
                                        vel_ned_mps=None if vel_local is None else vel_local[rows],
                                        signed=all_signed)
        peer_of = protocol.demux.peer_of
        shared = self._shared
        clock = self.now
        frames = [buf[j * FRAME_LEN : (j + 1) * FRAME_LEN] for j in range(len(chosen))]
        if signing is not None and any(k is not None for k in keys):
            frames = _sign(signing, chosen, frames, keys, all_signed)
        sent = []
        heartbeats = self.heartbeats
        hb_due = heartbeats.due
        riders: list[bytes] = []
        for v, f in zip(chosen, frames, strict=True):
            if hb_due and not shared[v.index] and v.link.name in hb_due:
                hb = heartbeats.rider(v.link, v.sysid)  # the link's HEARTBEAT rides in this datagram
                riders.append(hb)
                f = f + hb
            # a shared (udpin) port sends to the vehicle's peer, any other link to its own remote
            v.link.send(f, peer_of.get(v.key) if shared[v.index] else None)
            sent.append(clock())
        self.sent_s[rows] = sent
        heartbeats.last_batch_s = sent[-1]
        tlog = self.tlog
        if tlog is not None:
            tlog.write_many(frames, wall_s() - (self.now() - np.asarray(sent)))
            if riders:
                tlog.write_many(riders, [wall_s()] * len(riders))


def _sign(signing: LinkSigning, chosen: list[FleetVehicle], frames: list[bytes],
          keys: list[bytes | None], flagged: bool) -> list[bytes]:
    """The batch's frames signed with each vehicle's key: all at once when every vehicle has
    one (the batch set the flag and its CRC), else one by one (a vehicle without a key under
    ``prefer`` gets its frame unsigned)."""
    link_ids = [signing.link_id(v.link.name) for v in chosen]
    if flagged:
        return sign_rows(frames, keys, link_ids, signing.clock)  # type: ignore[arg-type]
    extra = SET_POSITION_TARGET_LOCAL_NED.crc_extra
    return [f if k is None else sign_unsigned(f, extra, k, lid, signing.clock.take())
            for f, k, lid in zip(frames, keys, link_ids, strict=True)]
