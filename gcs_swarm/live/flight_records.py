"""What a live flight leaves in its log directory: the flight log and the takeover record.

:meth:`FlightRecords._open_recorder` starts the flight log of each mission flown (the first in
``log_dir``, the next ones in ``log_dir/K-name``); :meth:`~FlightRecords._close_recorder` writes
its ``summary.json`` with the live figures (the loop's stats, the link's anomalies, each
vehicle's condition, the landing, the takeover) and draws the plots;
:meth:`~FlightRecords._write_takeover` keeps ``takeover.json`` up to date: what another ground
station needs to take the airborne fleet over (:mod:`gcs_swarm.live.takeover`). The setpoint
loop, one floor up, writes the rows.
"""

from __future__ import annotations

import os
from typing import Any

from ..flightlog import FlightRecorder
from .runner_base import RunnerBase
from .takeover import (
    SAFETY_SETTINGS,
    TAKEOVER_JSON,
    TakeoverRecord,
    TakeoverVehicle,
    mission_digest,
    write_takeover,
)

__all__ = ["FlightRecords"]

class FlightRecords(RunnerBase):
    """The flight log and the takeover record of a live flight (see the module)."""

    def _open_recorder(self) -> None:
        self._close_recorder()
        if self.log_dir is None:
            return
        d = self.log_dir if self._missions_flown == 0 else self.log_dir / f"{self._missions_flown + 1}-{self.mission.name}"
        self._recorder = FlightRecorder(d, self.mission.layout, sysid=[v.sysid for v in self.vehicles],
                                        plan=self.ctrl.plan())
        self._plan_written = False
        self._missions_flown += 1

    def _close_recorder(self) -> None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return
        policy = self._live_policy()
        follow = policy.follow
        hub = self.fleet.pump.outputs if self.fleet is not None else None
        outputs: list[dict[str, Any]] = hub.as_dicts() if hub is not None else []
        live = self.stats.as_dict() | {
            "lost_events": int(policy.health.lost_count.sum()),
            # link anomalies: positions dropped as older than the newest, flagged as jumps
            "stale_dropped": sum(v.session.stale_dropped for v in self.vehicles),
            "position_jumps": sum(v.session.position_jumps for v in self.vehicles),
            # frames with a fleet vehicle's system id refused by MAVLink signing (forged,
            # replayed, unsigned where its key requires a signature)
            "signing": self.options.signing,
            "signature_failures": self._signature_failures(),
            # and everything else the link refused (bad frames, duplicates, intruders, strays)
            "link_anomalies": (self.fleet.protocol.link_anomalies().as_dict()
                               if self.fleet is not None else None),
            # the MAVLink outputs (--out, --forward): what each sent, answered, refused
            "outputs": outputs,
            "vehicles": [{"uav": i, "name": v.name, "sysid": v.sysid, "autopilot": self._kinds[i].value,
                          "condition": policy.health.condition[i].value,
                          "stale_dropped": v.session.stale_dropped, "position_jumps": v.session.position_jumps,
                          "signature_failures": self._signature_failures(i),
                          "max_saturated_s": round(float(follow.worst_saturated_s[i]), 2),
                          "max_reference_lead_mps": round(float(follow.worst_lead_mps[i]), 2)}
                         for i, v in enumerate(self.vehicles)],
            "landing": self.landing.as_dict() if self.landing is not None else None,
            "resumed_from": ({"log": str(self.options.resume_from), "then": self.options.then,
                              "t_mission_s": self.resume_state.t_mission_s if self.resume_state else None,
                              "stage": self.resume_state.stage_name if self.resume_state else None}
                             if self.takeover is not None else None),
            "cannot_follow": [{"t": e.t_s, "uav": e.fields.get("uav"), "vehicle": e.fields.get("vehicle"),
                               "detail": e.fields.get("detail")} for e in self._logged_events.events
                              if e.kind == "cannot_follow"],
        }
        summary = rec.close(summarize_flight=rec.ticks > 0, extra={"live": live})  # writes summary.json
        for out in outputs:  # who watched, and what they were refused
            refused = ", ".join(f"{k} x{n}" for k, n in out["refused"].items())
            self.printer.message(f"gcs-swarm: --out {out['out']}{' (rw)' if out['rw'] else ''}: {out['frames']} "
                                 f"datagram(s) sent, {out['answered']} read(s) answered, "
                                 + (f"refused {refused}" if refused else "nothing refused")
                                 + (f", {out['routed']} routed to the fleet" if out["routed"] else ""))
        if summary is not None:
            self.summary = summary
        if self.options.plots and rec.ticks > 1:
            from ..plotting import plot_flight
            try:
                plot_flight(rec.log_dir)
            except Exception as exc:  # a plot must not hide the flight's outcome
                self.printer.message(f"gcs-swarm: plotting failed: {exc}")

    def _write_takeover(self) -> None:
        """Write (or update) the log's takeover record (:mod:`gcs_swarm.live.takeover`)."""
        fleet, policy = self.fleet, self.policy
        if self.log_dir is None or fleet is None or policy is None or fleet.frame.origin is None:
            return
        rec_dir = self._recorder.log_dir if self._recorder is not None else self.log_dir
        perm = self.ctrl.assignment
        vehicles = tuple(TakeoverVehicle(
            uav=i, sysid=v.sysid, compid=v.key[2], link=v.key[0], autopilot=self._kinds[i].value,
            hardware_id=v.session.version.hardware_id if v.session.version is not None else "",
            origin=(o.lat_deg, o.lon_deg, o.alt_m) if (o := v.session.origin) is not None else None,
            failsafe_before=dict(self.failsafe.saved.get(v.name, {})), ground_z_m=float(self._ground_m[i, 2]))
            for i, v in enumerate(self.vehicles))
        lat, lon, alt = fleet.frame.origin
        record = TakeoverRecord(
            mission_name=self.mission.name, mission_sha256=mission_digest(self.mission),
            loop_latency_s=float(self.mission.loop_latency_s), common_origin=(float(lat), float(lon), float(alt)),
            offset_ned_m=(float(policy.offset_ned_m[0]), float(policy.offset_ned_m[1]), float(policy.offset_ned_m[2])),
            vehicles=vehicles, perm=tuple(int(p) for p in perm) if perm is not None else None,
            flight_log=os.path.relpath(rec_dir, self.log_dir), signing=self.options.signing,
            safety={name: getattr(self.options, name) for name in SAFETY_SETTINGS})
        try:
            write_takeover(self.log_dir, record)
        except OSError as exc:  # the flight goes on; only a takeover would miss it
            self.printer.message(f"gcs-swarm: could not write {self.log_dir / TAKEOVER_JSON}: {exc}")
