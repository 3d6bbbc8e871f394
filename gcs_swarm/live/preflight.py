"""Before anything flies: discovery, the telemetry check, the uav order, the plan for the fleet found.

:meth:`Preflight._prepare` discovers the fleet, requests its telemetry and checks it
(:meth:`~Preflight._check_telemetry`: the rate, silences, the link's round trip), lays the launch
grid over the fleet (or matches the vehicles of a flight taken over), re-plans the mission for
the slowest autopilot and the link (:meth:`~Preflight._plan_for_autopilots`), predicts it on the
autopilots' models (:meth:`~Preflight._predict`) and builds the flight kernel; a takeover
re-times what is left of the mission instead (:meth:`~Preflight._retime_resume`).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence

import numpy as np

from ..autopilots import PROFILES, PX4, profile_for
from ..control.timescale import loop_latency_for
from ..errors import FlightError, InfeasibleStageError
from ..flight import FleetTime, FlightKernel
from ..flight.goto import launch_assignment
from ..mission import with_loop_latency
from ..mission.feasibility import omega_max_of
from ..mission.geo import fixed_origin
from .anchoring import anchored_assignment, ground_note
from .readiness import ReadinessBoard
from .readying import await_ready, read_board, request_readiness
from .startup import delivered_fraction, link_round_trip_s, request_telemetry
from .taking_over import TakingOver

__all__ = ["Preflight"]

class Preflight(TakingOver):
    """The start-up of a live flight (see the module)."""

    #: the readiness board as take-off last read it (:mod:`gcs_swarm.live.readiness`)
    readiness: ReadinessBoard | None = None
    #: where the closed-loop prediction flew [m; mission NED] (the geofence's envelope)
    _predicted_path: np.ndarray | None = None

    async def _prepare(self) -> None:
        o = self.options
        fleet = self.fleet
        assert fleet is not None
        n = self.mission.layout.size
        self.printer.message(f"gcs-swarm: discovering {n} vehicles on {self._describe_links()}")
        vehicles = await fleet.discover(timeout_s=o.discover_timeout_s)
        if len(vehicles) != n:
            raise FlightError(f"mission {self.mission.name} needs {n} vehicles, discovery found "
                              f"{len(vehicles)}: {', '.join(v.name for v in vehicles[:20])}")
        generic = [v.name for v in vehicles if v.session.autopilot not in PROFILES]
        if generic:
            raise FlightError(f"not an ArduPilot or PX4 autopilot (HEARTBEAT.autopilot): {generic}")
        self.vehicles = vehicles
        self._phases.go("preparing")
        await request_telemetry(fleet, o.rate_hz, message=self.printer.message)  # lost ACKs survived
        await request_readiness(vehicles, message=self.printer.message)
        if self.takeover is None and o.require_ready:
            await self._await_readiness()
        await fleet.wait_ready(timeout_s=o.ready_timeout_s)
        # the fleet's clock: a few vehicles' clocks (their sessions'; a reorder keeps them)
        self._refs = vehicles[: min(5, n)]
        now = fleet.now()
        self._fleet_time = FleetTime([v.session.clock.vehicle_time_s(now) for v in self._refs])
        await self._check_telemetry()
        # Start from where the vehicles are: the launch grid is laid over the fleet and, unless
        # --sysids fixed the roles, each vehicle takes the uav whose launch point is nearest
        # (minimum sum of squares: paths that do not cross). The mission frame's origin is the
        # leader's start point on the ground.
        st = fleet.state()
        rec = self.takeover
        if rec is not None:  # which vehicle each uav of the flight taken over was
            order = np.asarray(await self._match_takeover(rec), dtype=np.int64)
            origin_ne = np.zeros(2)
        elif fixed_origin(self.mission) is not None:  # the common frame is the origin: slots fixed there
            order = anchored_assignment(st.pos_ned_m[:, :2], self.mission.start_ned_m[:, :2],
                                        [v.name for v in vehicles], keep_order=o.sysids is not None)
            origin_ne = np.zeros(2)
            note = ground_note(-float(st.pos_ned_m[order[0], 2]), vehicles[order[0]].name)
            if note:
                self.printer.message(note)
        else:
            order, origin_ne = launch_assignment(st.pos_ned_m[:, :2], self.mission.start_ned_m[:, :2],
                                                 keep_order=o.sysids is not None)
        reordered = not np.array_equal(order, np.arange(n))
        if reordered:
            self.vehicles = vehicles = fleet.reorder(order.tolist())
            st = fleet.state()
        # every kind is ArduPilot or PX4 from here on (checked just above)
        self._kinds = [k for v in vehicles if (k := v.session.autopilot) is not None]
        self._flying_modes = [profile_for(k).flying_mode for k in self._kinds]
        if rec is not None and rec.loop_latency_s > self.mission.loop_latency_s:
            # the stage clocks the flight was flown on (re-planned for its autopilots and link)
            self.mission = await asyncio.to_thread(with_loop_latency, self.mission, rec.loop_latency_s)
            self.control.set_mission(self.mission)
        await self._plan_for_autopilots()
        if rec is None and o.predict:
            await self._predict()
        if rec is not None:
            offset_m = np.array(rec.offset_ned_m)
            ground_z = np.array([v.ground_z_m for v in rec.vehicles])
            self._ground_m = np.column_stack([st.pos_ned_m[:, :2] - offset_m[:2], ground_z])
            self._check_airborne(st.pos_ned_m - offset_m)
            self._emit("assigned", vehicles=n, reordered=reordered, by="takeover record",
                       order=[v.name for v in vehicles][:50])
        else:
            offset_m = np.array([origin_ne[0], origin_ne[1], st.pos_ned_m[0, 2]])
            self._ground_m = st.pos_ned_m - offset_m
            travel = np.linalg.norm(self._ground_m[:, :2] - self.mission.start_ned_m[:, :2], axis=1)
            if self.readiness is not None:  # the board, now with each one's distance to its launch slot
                self.readiness = read_board(fleet, vehicles, to_slot_m=travel)
            self._emit("assigned", vehicles=n, reordered=reordered,
                       max_to_launch_m=round(float(travel.max()), 2),
                       order=[v.name for v in vehicles][:50])
        self.stats.setpoints = np.zeros(n, dtype=np.int64)
        self.policy = FlightKernel(self.control, names=[v.name for v in vehicles], flying_modes=self._flying_modes,
                                 px4=np.array([profile_for(k) is PX4 for k in self._kinds]),
                                 offset_ned_m=offset_m, rate_hz=o.rate_hz, stale_s=o.stale_s,
                                 setpoints=o.setpoints, px4_drag_per_s=o.px4_drag_per_s)
        kinds = sorted({k.value for k in self._kinds})
        self._emit("fleet_ready", vehicles=n, autopilots="/".join(kinds),
                   sysids=_id_ranges([v.sysid for v in vehicles]))

    async def _await_readiness(self) -> None:
        """Take-off waits for the readiness board (``FlyOptions.readiness_timeout_s`` at most)
        and refuses naming every vehicle not ready and why (event ``readiness`` at each change
        of the board's line)."""
        fleet = self.fleet
        assert fleet is not None
        def changed(board: ReadinessBoard) -> None:  # MQTT and the web view hear each change
            self.readiness = board
            self._emit("readiness", ready=board.ready, vehicles=len(board.vehicles),
                       not_ready={v.name: list(v.reasons) for v in board.not_ready[:50]})

        board = await await_ready(fleet, self.vehicles, timeout_s=self.options.readiness_timeout_s,
                                  message=self.printer.message, on_change=changed)
        self.readiness = board
        if not board.ready:
            raise FlightError(f"{len(board.not_ready)} of {len(board.vehicles)} vehicle(s) not ready to take off "
                              f"after {self.options.readiness_timeout_s:g} s: {board.why_not()}")

    async def _check_telemetry(self) -> None:
        """Watch the telemetry for two seconds of fleet time: every vehicle must report at
        (at least half) the requested rate, and none may fall silent for as long as would mark
        it lost.

        The rate is judged by the samples that arrived (flown on or not: a reordering link
        makes the ordering gate drop many as overtaken), not by the largest gap seen: a gap
        can be the ground station's own scheduling (the samples wait in the socket buffer and
        all arrive), while a missing interval request shows as too few samples. It is the rate
        the vehicle *sends*: the samples that arrived over the fraction of its frames that
        arrived (by MAVLink sequence numbers). A vehicle at its default rate is refused; one
        that sends at the rate over a lossy link flies, and the operator is told of the loss."""
        fleet = self.fleet
        assert fleet is not None
        rate = self.options.rate_hz
        window_s = 2.0
        limit = max(5.0 / rate, self.options.stale_s)
        first = fleet.state()
        # the counters of the parser that receives each vehicle (the session's codec only sends)
        rx = [fleet.demux.rx_stats(v.key) for v in self.vehicles]
        stats0 = [(s.messages, s.lost) for s in rx]
        t0 = self._fleet_now()
        worst = np.zeros(len(self.vehicles))
        next_sync = t0
        while self._fleet_now() - t0 < window_s:
            if self._fleet_now() >= next_sync:  # round trips for the cap (_plan_for_autopilots)
                fleet.sync_clocks()
                next_sync += window_s / 8
            await self._sleep_fleet(1.0 / rate)
            st = fleet.state()
            age = st.rx_age_s * (st.clock_rate if st.clock_rate is not None else 1.0)
            worst = np.fmax(worst, np.where(np.isfinite(age), age, np.inf))
        last = fleet.state()
        self.stats.link_round_trip_s = link_round_trip_s(
            [v.session.round_trips_s for v in self.vehicles], last.clock_rate if last.clock_rate is not None else 1.0)
        # every sample that arrived is one the vehicle sent, also those the ordering gate did
        # not fly on (overtaken by a newer one over a reordering link, or out of reach)
        arrived = last.samples - first.samples
        for name in ("stale_dropped", "position_jumps"):
            a, b = getattr(first, name), getattr(last, name)
            if a is not None and b is not None:
                arrived = arrived + (b - a)
        got = arrived / (self._fleet_now() - t0)
        delivered = np.array([delivered_fraction(fleet.demux.rx_stats(v.key), m0, l0)
                              for v, (m0, l0) in zip(self.vehicles, stats0, strict=True)])
        sent = got / np.maximum(delivered, 0.05)
        slow = np.flatnonzero(sent < 0.5 * rate)
        if slow.size:
            names = ", ".join(f"{self.vehicles[i].name} ({got[i]:.1f} Hz, {100 * (1 - delivered[i]):.0f} % of "
                              f"its frames lost)" for i in slow[:10])
            raise FlightError(f"LOCAL_POSITION_NED was requested at {rate:g} Hz but arrives slower "
                              f"on {slow.size} vehicle(s): {names}")
        lossy = np.flatnonzero(got < 0.5 * rate)
        if lossy.size:
            names = ", ".join(f"{self.vehicles[i].name} ({got[i]:.1f} Hz, {100 * (1 - delivered[i]):.0f} % lost)"
                              for i in lossy[:10])
            self.printer.message(f"gcs-swarm: LOCAL_POSITION_NED is sent at {rate:g} Hz but the link loses "
                                 f"much of it on {lossy.size} vehicle(s): {names}")
        bad = np.flatnonzero(worst > limit)
        if bad.size:
            names = ", ".join(f"{self.vehicles[i].name} ({worst[i]:.2f} s)" for i in bad[:10])
            raise FlightError(f"LOCAL_POSITION_NED was requested at {rate:g} Hz but was older than "
                              f"{limit:.2f} s (vehicle time) on {bad.size} vehicle(s): {names}")

    async def _plan_for_autopilots(self) -> None:
        """Re-plan the mission for the slowest autopilot of the fleet: the time-scaling cap
        allows for its loop delay (:attr:`gcs_swarm.autopilots.AutopilotProfile.loop_latency_s`;
        PX4 answers later than ArduCopter). A stage that cannot meet its deadline with the lower
        cap refuses the flight here, before take-off (InfeasibleStageError names it)."""
        autopilot_s = max(profile_for(k).loop_latency_s for k in self._kinds)
        rtt = self.stats.link_round_trip_s  # measured in the telemetry check
        latency = loop_latency_for(autopilot_s, rtt)
        mission = self.mission
        if abs(latency - mission.loop_latency_s) < 1e-9 or mission.spec.control.omega_max_rad_s is not None:
            return
        before = omega_max_of(mission)
        slow_link = latency > autopilot_s
        reason = "autopilot loop delay" + (" and link round trip" if slow_link else "")
        if slow_link:
            self.printer.message(f"gcs-swarm: the link's round trip is {rtt:.2f} s (vehicle time): the mission "
                                 f"is re-planned for {latency:.2f} s of loop delay (slower convergence)")
        # the closed-loop check takes a second or two, before take-off (no setpoint stream yet):
        # in a thread, so that the links' timers at least get the GIL between its NumPy calls
        try:
            self.mission = await asyncio.to_thread(with_loop_latency, mission, latency)
        except InfeasibleStageError as exc:
            if not slow_link:
                raise
            raise FlightError(f"the link's round trip ({rtt:.2f} s, vehicle time) needs the mission re-planned "
                              f"for {latency:.2f} s of loop delay, and then it cannot be flown: {exc}") from exc
        self.control.set_mission(self.mission)
        self._emit("replanned", reason=reason, loop_latency_s=round(latency, 3),
                   round_trip_s=round(rtt, 3) if math.isfinite(rtt) else None,
                   omega_max_rad_s=round(omega_max_of(self.mission), 3), was_rad_s=round(before, 3))

    async def _retime_resume(self) -> None:
        """A takeover re-checks what is left of the mission before it flies it: in memory, from
        where the log ended (the form-up flies the fleet there, at rest), on every found
        autopilot's model over the link as measured, at the mission's pace and, where that
        misses, at half and a quarter of it; the slowest pace needed is flown (event
        ``rechecked``), and a mission no pace can finish is refused naming why."""
        from ..flight.fly import LinkDelay
        from ..flight.predict import predict_flight

        state, rec = self.resume_state, self.takeover
        assert state is not None and rec is not None
        rtt = self.stats.link_round_trip_s
        half = min(1.0, 0.5 * rtt) if math.isfinite(rtt) else 0.0
        plants = sorted({profile_for(k).plant for k in self._kinds})
        why = ""
        for pace in (1.0, 0.5, 0.25):
            ok = True
            for plant in plants:
                _, result = await asyncio.to_thread(
                    predict_flight, self.mission, plant, replan=False, link=LinkDelay(half, half),
                    start_ned_m=state.pos_ned_m, resume_at_s=state.t_mission_s, pace=pace, perm=rec.perm)
                if not result.ok:
                    ok, why = False, f"{plant}: " + "; ".join(r.message for r in result.refusals[:3])
                    break
            if ok:
                self._resume_pace = pace
                self._emit("rechecked", t_mission_s=round(state.t_mission_s, 3), pace=pace,
                           autopilots="/".join(plants))
                if pace < 1.0:
                    self.printer.message(f"gcs-swarm: what is left of the mission misses its deadlines at its own "
                                         f"pace from where the log ended; flown at {pace:g} of it")
                return
        raise FlightError(f"what is left of the mission from t = {state.t_mission_s:.1f} s cannot be flown from where "
                          f"the log ended, even at a quarter of its pace ({why}); --then home lands the fleet")

    async def _predict(self) -> None:
        """Fly the mission in memory on the model of every autopilot the fleet has, from where
        the form-up puts it, over the link as measured (the closed-loop prediction ``gcs-swarm
        check`` prints), before anything takes off; refuse, naming every problem, what would
        not fly."""
        from ..flight.fly import LinkDelay
        from ..flight.predict import predict_flight

        # the link as measured (half the round trip each way, in vehicle time)
        rtt = self.stats.link_round_trip_s
        half = min(1.0, 0.5 * rtt) if math.isfinite(rtt) else 0.0
        link = LinkDelay(telemetry_s=half, setpoint_s=half)
        plants = sorted({profile_for(k).plant for k in self._kinds})
        for plant in plants:
            _, result = await asyncio.to_thread(predict_flight, self.mission, plant, replan=False, link=link)
            if result.path_ned_m is not None:
                self._predicted_path = result.path_ned_m if self._predicted_path is None else np.concatenate(
                    [self._predicted_path, result.path_ned_m])
            worst = max(result.stages, key=lambda p: p.residual_m)
            self._emit("predicted", autopilot=plant, worst_deadline_err_m=round(worst.residual_m, 3),
                       stage=worst.name, min_separation_m=round(min(p.min_separation_m for p in result.stages), 2),
                       admitted=result.ok)
            if not result.ok:
                lines = "; ".join(r.message for r in result.refusals[:5])
                more = f" (+{len(result.refusals) - 5} more)" if len(result.refusals) > 5 else ""
                raise FlightError(f"the mission would not fly on {plant} (its closed-loop prediction over this link, "
                                  f"round trip {2 * half:.2f} s, as gcs-swarm check --autopilot {plant} predicts it): "
                                  f"{lines}{more}")


def _id_ranges(ids: Sequence[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3,7"``."""
    out: list[str] = []
    start = prev = None
    for x in ids:
        if start is not None and x == prev + 1:  # type: ignore[operator]
            prev = x
            continue
        if start is not None:
            out.append(f"{start}-{prev}" if prev != start else f"{start}")
        start = prev = x
    if start is not None:
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
    return ",".join(out)
