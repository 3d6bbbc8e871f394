"""The setpoint loop: a step of the flight kernel when telemetry arrives, one setpoint per sample.

:meth:`SetpointLoop._setpoint_loop` is the asyncio task that runs while anything flies, started
and stopped by the phases above (:meth:`~SetpointLoop._start_loop`,
:meth:`~SetpointLoop._stop_loop`; a phase waiting on commands fails as soon as the loop fails,
:meth:`~SetpointLoop._guarded`). :meth:`~SetpointLoop._step` has the kernel decide, sends the
setpoints and counts them (:class:`~gcs_swarm.live.loop_stats.LoopStats`); once per control
period it also writes the flight log's row and publishes the snapshot and the status line.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FlightError
from ..flight import LoopCommand
from ..link import FleetLink
from .flight_records import FlightRecords
from .loop_stats import LiveSnapshot
from .status import format_status, group_errors, min_separation

__all__ = ["SetpointLoop"]

# Two controller steps are at least this far apart in wall time (bounds the CPU of a loop at
# speed-up, where the fleet-time spacing is short in wall time).
_MIN_STEP_WALL_S = 0.002
# A step waits for the rest of a burst of telemetry until the burst's first sample has
# waited this long [s, wall]: a simulator sends a physics step's telemetry at once, and a
# 1,000-vehicle burst takes ~3 ms to read.
_BURST_WAIT_S = 0.003


async def _take_burst(fleet: FleetLink) -> None:
    """Let the receive callbacks parse the rest of a burst of telemetry before a step.

    Yields event-loop passes while each pass brings new samples, until the first sample not
    yet taken has waited :data:`_BURST_WAIT_S` (at once if it already has: the samples that
    arrived during the previous step are served now, not one more pass later). Measured at
    1,000 UAVs (``benchmarks/closed_loop.py``, 64 sockets per poller wake-up): p99 latency
    9.0 ms with this rule, 11.3 ms with one pass always.
    """
    limit = fleet.oldest_new_sample_s() + _BURST_WAIT_S
    n = fleet.new_sample_count
    while fleet.now() < limit:
        await asyncio.sleep(0)
        m = fleet.new_sample_count
        if m == n:
            return
        n = m


class SetpointLoop(FlightRecords):
    """The setpoint loop of the live runner (see the module)."""

    def _start_loop(self) -> None:
        if self._loop_task is None or self._loop_task.done():
            # Everything built so far (mission, controller, sessions) lives for the flight: move
            # it out of the cyclic collector's reach, so that a full collection in flight scans
            # only what the loop allocates (57 ms pauses at 1,000 UAVs before, which the
            # telemetry waited behind). Reference counting still frees everything as before;
            # _stop_loop unfreezes, so that a process flying many missions leaks no cycles.
            gc.collect()
            gc.freeze()
            self._froze_gc = True
            self._loop_task = asyncio.create_task(self._setpoint_loop(), name="gcs-swarm setpoint loop")

    async def _stop_loop(self) -> None:
        if self._froze_gc:
            self._froze_gc = False
            gc.unfreeze()
        task, self._loop_task = self._loop_task, None
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def _check_loop(self) -> None:
        task = self._loop_task
        if task is not None and task.done() and not task.cancelled() and task.exception() is not None:
            raise task.exception()  # type: ignore[misc]

    async def _guarded(self, aw: Any) -> Any:
        """Await ``aw`` but fail as soon as the setpoint loop fails."""
        fut = asyncio.ensure_future(aw)
        while True:
            done, _ = await asyncio.wait({fut}, timeout=0.1)
            if done:
                return fut.result()
            try:
                self._check_loop()
            except BaseException:
                fut.cancel()
                with contextlib.suppress(BaseException):
                    await fut
                raise

    async def _setpoint_loop(self) -> None:
        """Step the policy when telemetry arrives; send each vehicle one setpoint per sample.

        Phase-locked to the telemetry rather than to a free-running tick (whose latency is
        spread over a whole telemetry interval, p99 ~ T): the loop sleeps until a
        LOCAL_POSITION_NED arrives (:meth:`FleetLink.wait_samples`), yields one event-loop pass
        so the rest of the datagrams already in the sockets are parsed, then runs the
        controller for the whole fleet and sends setpoints only to the vehicles that reported
        since their last setpoint. So each vehicle gets one setpoint per sample, right after
        it, and the latency is the loop's own processing, not the phase between two clocks.

        Limits: two controller steps are at least ``1 / (rate_hz * substeps)`` seconds of fleet
        time (and :data:`_MIN_STEP_WALL_S` of wall time) apart, which bounds the CPU when
        samples trickle in at random phases (real fleets) at the cost of up to that much
        latency; a vehicle whose telemetry pauses still gets a setpoint every
        :data:`~gcs_swarm.flight.kernel.KEEPALIVE_PERIODS` control periods (from the extrapolated
        state) until it is marked lost. The *control frame* work (health, flight log row,
        status, the ``on_tick`` hook) runs once per control period on the fleet-time grid.
        """
        o = self.options
        period = 1.0 / o.rate_hz
        spacing = period / o.substeps
        fleet = self.fleet
        policy = self._live_policy()
        assert fleet is not None
        wall = self.clock.now
        self._overload.reset()
        t_frame = self._fleet_now()
        wall0 = wall()
        fleet0 = t_frame
        last_step = -math.inf
        last_wall = -math.inf
        while True:
            t = self._fleet_now()
            rate = self._clock_rate()
            due = policy.next_keepalive_s()
            wake_at = min(t_frame, due)  # fleet time when a step is due without new samples
            if t < wake_at and not fleet.has_new_samples():
                await fleet.wait_samples((wake_at - t) / rate)
                continue
            # a step is due: respect the minimum spacing, then take the burst in one pass
            wait = max((last_step + spacing - t) / rate, last_wall + _MIN_STEP_WALL_S - wall())
            if wait > 0:
                await asyncio.sleep(wait)
            await _take_burst(fleet)
            t = self._fleet_now()
            frame = t >= t_frame
            self._step(t, frame)
            last_step, last_wall = t, wall()
            if frame:
                late = t - t_frame
                steps = 1 + (math.floor(late / period) if late > period else 0)
                self.stats.skipped_ticks += steps - 1
                t_frame += steps * period
                if self.phase in ("formup", "mission") and self._sent_mask is not None:
                    flying = self._sent_mask
                    got = float(np.median(self.stats.setpoints[flying])) if flying.any() else math.nan
                    lags = self.stats.telemetry_lag_s
                    lag = lags[-1] if lags else math.nan
                    overload = self._overload.update(wall(), t, got, lag) if math.isfinite(got) else None
                    if overload is not None:
                        w = self._overload
                        self._emit("overloaded", setpoint_rate_fraction=round(w.rate_fraction, 3),
                                   telemetry_lag_s=round(w.lag_s, 3) if math.isfinite(w.lag_s) else None)
                        # no command can fly the swarm from here: the autopilots' own modes
                        # land (or hold) it (_emergency)
                        raise FlightError(overload)
                self.stats.fleet_s = t - fleet0
                self.stats.wall_s = wall() - wall0
                if self.on_tick is not None:
                    self.on_tick(self)
            await asyncio.sleep(0)

    def _step(self, fleet_s: float, frame: bool) -> None:
        """One step at fleet time ``fleet_s``: the policy decides, the runner sends and reports;
        ``frame``: also the once-per-period work (health, flight log, snapshot)."""
        fleet = self.fleet
        policy = self.policy
        assert fleet is not None and policy is not None
        c0 = self.clock.now()
        st = fleet.state()  # raises LinkError if the receiver died: never fly blind
        phase = self.phase
        cmd = policy.step(phase, fleet_s, st, frame=frame)
        self._sent_mask = cmd.mask
        send = cmd.send
        if send.any():
            if cmd.vel_ned_mps is not None:
                fleet.send_accel_setpoints(cmd.accel_ned_mps2, mask=send, vel_ned_mps=cmd.vel_ned_mps)
            else:
                fleet.send_accel_setpoints(cmd.accel_ned_mps2, mask=send)
        c1 = self.clock.now()
        for ev in cmd.events:
            self._record(ev)
        self._count(cmd, st, c1 - c0, fleet)
        if not frame:
            return
        self.stats.ticks += 1
        mask, age = cmd.mask, cmd.age_s
        lag = st.age_s[mask] - age[mask]
        if lag.size and np.isfinite(lag).any():
            self.stats.telemetry_lag_s.append(float(np.nanmedian(lag)))
        out = cmd.output
        if out is not None and self._recorder is not None:
            flying = cmd.flying
            rec_pos = np.where(flying[:, None], cmd.pos_ned_m, st.pos_ned_m - policy.offset_ned_m)
            self._recorder.record(cmd.t_mission_s, rec_pos, cmd.vel_meas_ned_mps, out,
                                  self.ctrl.stage_name(out.stage) or None, alive=flying)
            if not self._plan_written:  # slots are assigned on the first step of a live start
                self._recorder.set_plan(self.ctrl.plan())
                self._plan_written = True
                self._write_takeover()  # with them: what a ground station taking over needs
        self._update_snapshot(phase, cmd, st)

    def _count(self, cmd: LoopCommand, st: Any, step_s: float, fleet: FleetLink) -> None:
        """The loop's figures of one step (:class:`LoopStats`)."""
        s = self.stats
        send, fresh = cmd.send, cmd.fresh
        s.steps += 1
        s.setpoints += send
        s.keepalives += int(np.count_nonzero(send & ~fresh))
        if math.isfinite(cmd.max_gap_s):
            s.max_gap_fleet_s = max(s.max_gap_fleet_s, cmd.max_gap_s)
        s.tick_ms.append(step_s * 1e3)
        sent_fresh = send & fresh
        if sent_fresh.any():
            # from the arrival of its sample to the moment its own setpoint left
            rx_ms = (fleet.setpoint_sent_s[sent_fresh] - st.time_s + st.rx_age_s[sent_fresh]) * 1e3
            s.rx_to_send_ms.append(rx_ms.astype(np.float32))

    def _update_snapshot(self, phase: str, cmd: LoopCommand, st: Any) -> None:
        m = self.mission
        control = self.control
        policy = self._live_policy()
        t_m, pos, vel, flying, age = cmd.t_mission_s, cmd.pos_ned_m, cmd.vel_meas_ned_mps, cmd.flying, cmd.age_s
        out = cmd.output if cmd.output is not None else control.last_output
        stage = control.stage if phase == "mission" else -1
        progress = math.nan
        name = ""
        if stage >= 0 and math.isfinite(t_m):
            s = m.stages[stage]
            progress = (t_m - s.t_start_s) / s.duration_s if s.duration_s > 0 else 1.0
            name = s.name
        status_due = self.printer.due(phase)
        anomalies = None
        if status_due or self.on_tick is not None:
            gerr = group_errors(out.err_m, m.layout.group, flying) if (out is not None and stage >= 0) else []
            # computed once per frame by the kernel (form-up, mission); other phases here
            sep = cmd.min_separation_m if math.isfinite(cmd.min_separation_m) else min_separation(pos, flying)
            if self.fleet is not None:
                anomalies = self.fleet.protocol.link_anomalies()
        else:
            gerr, sep = [], math.nan
        fin = age[np.isfinite(age) & flying]
        max_age = float(fin.max()) if fin.size else math.nan
        counts = policy.health.counts() if policy.stream_mask is None else {"flying": int(flying.sum())}
        paused = control.clock.paused
        self._snapshot = LiveSnapshot(
            phase=phase, t_s=t_m, stage=stage, stage_name=name, stage_progress=progress,
            stage_count=len(m.stages), paused=paused, pos_ned_m=pos, vel_ned_mps=vel,
            flying=flying, conditions=counts, group_err_m=gerr, min_separation_m=sep,
            max_age_s=max_age, fleet_state=st,
            target_ned_m=out.target_ned_m if out is not None and stage >= 0 else None,
            link_anomalies=anomalies, closest_pair=cmd.closest_pair)
        if status_due:
            n = len(flying)
            lost = counts.get("lost", 0)
            self.printer.show(format_status(
                mission=m.name, phase=phase, t_s=t_m, duration_s=m.duration_s, stage=name,
                stage_index=stage, stages=len(m.stages), stage_progress=progress, group_err_m=gerr,
                flying=int(flying.sum()), total=n, lost=lost, excluded=n - int(flying.sum()) - lost,
                max_age_s=max_age, min_sep_m=sep, safety_radius_m=m.safety_radius_m,
                paused=paused, note=policy.follow.laggards(),
                stale_dropped=_total(getattr(st, "stale_dropped", None)),
                position_jumps=_total(getattr(st, "position_jumps", None)), anomalies=anomalies,
                signature_failures=self._signature_failures()), key=phase)

    def snapshot(self) -> LiveSnapshot | None:
        """The state at the last tick (None before the setpoint loop ran)."""
        return self._snapshot


def _total(counts: NDArray[np.int64] | None) -> int:
    """A per-vehicle counter of the fleet's snapshot, summed (0 when it has none)."""
    return 0 if counts is None else int(counts.sum())
