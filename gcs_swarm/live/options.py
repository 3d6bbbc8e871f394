"""How to fly: :class:`FlyOptions`, the options of ``gcs-swarm fly`` / ``demo``, checked when made.

Every option is validated in :meth:`FlyOptions.__post_init__` (a bad value names the field and
what it must be), so a :class:`~gcs_swarm.live.runner.MissionRunner` never starts with options
it cannot fly.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..autopilots import PX4
from ..link.output_spec import parse_output
from .failsafe import check_gcs_loss

__all__ = ["FlyOptions"]


@dataclass(frozen=True)
class FlyOptions:
    """How to fly (``gcs-swarm fly`` / ``demo`` options).

    Attributes
    ----------
    rate_hz : float
        Control rate [Hz, fleet time]; telemetry is requested at the same rate, and each
        vehicle gets one setpoint per sample, right after it arrives.
    substeps : int
        The controller runs at most this many times per control period (each time for the
        vehicles whose telemetry arrived since), so a setpoint leaves at most
        ``1 / (rate_hz * substeps)`` after its sample plus the processing time. 1 gives one
        step per period (least CPU, latency up to a period).
    log_dir : str or Path, optional
        Flight log directory: flight.csv, plan.json, summary.json, flight.tlog, plots.
    sysids : sequence of int, optional
        Explicit mapping: uav ``i`` is the vehicle with system id ``sysids[i]``.
    forward : str, optional
        ``HOST:PORT`` to mirror the vehicles' traffic to (QGroundControl, MAVProxy): a read-only
        output, the same as ``outputs=("udp:HOST:PORT",)``.
    outputs : sequence of str
        MAVLink outputs (``--out``) other ground stations watch the fleet through, read-only
        unless ``,rw`` (:mod:`gcs_swarm.link.outputs`; syntax: :mod:`gcs_swarm.link.output_spec`).
    stale_s : float
        Telemetry older than this [s, fleet time] marks a vehicle lost.
    discover_timeout_s, ready_timeout_s : float
        Wall-clock limits of discovery and of waiting for origins and positions [s].
    arm_timeout_s : float
        How long arming is retried while the autopilots refuse (no position estimate) [s, wall].
    formup_tol_m, formup_timeout_s : float
        The form-up ends when every vehicle is within ``formup_tol_m`` of its start point at
        altitude (and slower than 0.3 m/s); it fails after ``formup_timeout_s`` [s, fleet time].
    on_exit : {"land", "hold"}
        What the vehicles are told at the end, on Ctrl-C and on errors.
    land_timeout_s : float
        The landing's deadline [s, fleet time]: land / RTL / hold are retried until each
        vehicle's HEARTBEAT confirms the mode or the disarm, and landing then waits for the
        disarm, until then (:mod:`gcs_swarm.live.landing`); the vehicles not confirmed are in
        :attr:`MissionRunner.landing` (``fly`` exits with status 4 naming them).
    time_scaling : bool
        The controller's prescribed-time scaling (see :class:`SwarmController`).
    plots : bool
        Draw the plots into ``log_dir`` at the end.
    status : bool
        Print the live status line to stderr.
    setpoints : {"velaccel", "accel"}
        What each setpoint carries: ``"velaccel"`` (default), the velocity of the controller's
        reference plus the acceleration as feed-forward (``TYPE_MASK_VEL_ACCEL``: the
        autopilot's velocity loop holds the vehicle on the reference, see
        :mod:`gcs_swarm.control.feedforward`); ``"accel"``, the acceleration alone
        (``TYPE_MASK_ACCEL_ONLY``, the paper's input; real ArduCopter and PX4 do not fly it as a
        double integrator).
    px4_drag_per_s : float
        Drag feed-forward for PX4 vehicles [1/s]: ``drag * v_ref`` is added to the acceleration
        sent, the airframe drag PX4's slow velocity integrator would otherwise carry (default:
        PX4 SIH's; 0 turns it off). ArduPilot vehicles get none.
    gcs_loss : {"land", "rtl", "off", "keep"}
        What each vehicle does by itself when this ground station falls silent in flight
        (:mod:`gcs_swarm.live.failsafe`: set before take-off, checked, restored after landing);
        ``keep`` leaves the vehicles' own setting alone.
    gcs_loss_timeout_s : float
        After how long without our HEARTBEAT [s, vehicle time]: 2-120 s on ArduCopter, whole
        seconds 5-300 on PX4 (default 5).
    signing : {"off", "prefer", "require"}
        MAVLink 2 signing (:mod:`gcs_swarm.link.signing`): ``require``, only frames signed with
        each vehicle's key count, and a vehicle that does not sign is refused at discovery,
        by name; ``prefer``, everything sent is signed, vehicles with a key must sign, those
        without one are taken unsigned; ``off`` (default), none.
    keys_file : str or Path, optional
        The key file (:mod:`gcs_swarm.wire.keyfile`; default
        :func:`~gcs_swarm.wire.keyfile.default_key_path`), read when signing is on.
    resume_from : str or Path, optional
        Take over the airborne fleet of the flight logged there, whose ground station died
        (:mod:`gcs_swarm.live.takeover`): its vehicles are recognised by hardware id, nothing
        takes off, and ``then`` says what follows. ``log_dir`` defaults to ``resume_from/resume-K``
        and may not be ``resume_from`` itself (its log is kept as it is).
    then : {"continue", "home"}
        With ``resume_from``: ``continue`` the mission from the log's last tick (every vehicle
        must be armed and airborne), or bring the fleet ``home`` (form up on the launch grid at
        the mission altitude, inside the collision guard, and land).
    resume_overrides : frozenset of str
        With ``resume_from``: the safety settings given on purpose for the takeover (the
        command line's flags that were given). Every other one of
        :data:`~gcs_swarm.live.takeover.SAFETY_SETTINGS` (``gcs_loss``, ``gcs_loss_timeout_s``,
        ``land_timeout_s``, ``on_exit``) is the flight taken over's, from its takeover record.
    require_ready : bool
        Take-off waits for the readiness board (:mod:`gcs_swarm.live.readiness`: pre-arm,
        estimator, GPS, home) and refuses, naming every vehicle not ready and why.
    readiness_timeout_s : float
        How long take-off waits for it [s].
    rtl_layer_m : float or None
        A fleet-wide return layers each vehicle's RTL altitude this far [m] above the one
        before (None: the mission's safety diameter), so the fleet does not converge.
    battery_low_cell_v : float
        In flight, a vehicle whose pack reads under this [V per cell] for a second leaves the
        formation and lands (:mod:`gcs_swarm.live.field_safety`); its autopilot's own battery
        failsafe is set 0.1 V a cell under it as a backstop. 0: off.
    hover_current_a : float
        The current [A] a vehicle draws to hover, for the energy prediction before take-off.
    battery_reserve : float
        The share of each pack's capacity that must be left after the landing (0..0.9).
    fence : {"require", "try", "off"}
        The mission's geofence before take-off (:mod:`gcs_swarm.live.geofence`): uploaded and
        verified on every vehicle or nothing flies (``require``); uploaded where it can be, the
        vehicles that did not take it named and flown without it (``try``: the ground station
        still reports a vehicle outside its own copy); or not uploaded (``off``).
    predict : bool
        Before take-off, predict the mission on the models of the autopilots found (the closed
        loop of ``gcs-swarm check``, :func:`gcs_swarm.flight.predict.predict_flight`, from where
        the form-up will put the fleet) and refuse, naming every problem, what would not fly.
    """

    rate_hz: float = 20.0
    substeps: int = 8
    log_dir: str | os.PathLike[str] | None = None
    sysids: Sequence[int] | None = None
    forward: str | None = None
    outputs: Sequence[str] = ()
    stale_s: float = 1.0
    discover_timeout_s: float = 30.0
    ready_timeout_s: float = 120.0
    arm_timeout_s: float = 120.0
    formup_tol_m: float = 0.5
    formup_timeout_s: float = 120.0
    on_exit: Literal["land", "hold"] = "land"
    land_timeout_s: float = 180.0
    time_scaling: bool = True
    plots: bool = True
    status: bool = True
    setpoints: Literal["velaccel", "accel"] = "velaccel"
    px4_drag_per_s: float = PX4.drag_feedforward_per_s
    gcs_loss: Literal["land", "rtl", "off", "keep"] = "land"
    gcs_loss_timeout_s: float = 5.0
    signing: Literal["off", "prefer", "require"] = "off"
    keys_file: str | os.PathLike[str] | None = None
    resume_from: str | os.PathLike[str] | None = None
    then: Literal["continue", "home"] = "continue"
    resume_overrides: frozenset[str] = frozenset()
    predict: bool = True
    require_ready: bool = True
    readiness_timeout_s: float = 60.0
    rtl_layer_m: float | None = None
    battery_low_cell_v: float = 3.4
    hover_current_a: float = 12.0
    battery_reserve: float = 0.2
    fence: Literal["require", "try", "off"] = "require"

    def __post_init__(self) -> None:
        for name in ("rate_hz", "stale_s", "discover_timeout_s", "ready_timeout_s", "arm_timeout_s",
                     "formup_tol_m", "formup_timeout_s", "land_timeout_s", "readiness_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"FlyOptions.{name} must be a positive number, got {v!r}")
        if self.fence not in ("require", "try", "off"):
            raise ValueError(f"FlyOptions.fence must be 'require', 'try' or 'off', got {self.fence!r}")
        if not (isinstance(self.battery_low_cell_v, int | float) and (self.battery_low_cell_v == 0
                                                                       or 3.0 <= self.battery_low_cell_v <= 4.0)):
            raise ValueError(f"FlyOptions.battery_low_cell_v must be 0 (off) or within 3.0..4.0 V, "
                             f"got {self.battery_low_cell_v!r}")
        if not (isinstance(self.hover_current_a, int | float) and 0 < self.hover_current_a <= 500):
            raise ValueError(f"FlyOptions.hover_current_a must be within (0, 500] A, got {self.hover_current_a!r}")
        if not (isinstance(self.battery_reserve, int | float) and 0 <= self.battery_reserve <= 0.9):
            raise ValueError(f"FlyOptions.battery_reserve must be within 0..0.9, got {self.battery_reserve!r}")
        if not (isinstance(self.substeps, int) and not isinstance(self.substeps, bool) and 1 <= self.substeps <= 100):
            raise ValueError(f"FlyOptions.substeps must be an integer within 1..100, got {self.substeps!r}")
        if not (isinstance(self.px4_drag_per_s, int | float) and math.isfinite(self.px4_drag_per_s)
                and 0 <= self.px4_drag_per_s <= 5):
            raise ValueError(f"FlyOptions.px4_drag_per_s must be within 0..5 1/s, got {self.px4_drag_per_s!r}")
        if self.rtl_layer_m is not None and not (isinstance(self.rtl_layer_m, int | float)
                                                 and math.isfinite(self.rtl_layer_m) and 0 < self.rtl_layer_m <= 100):
            raise ValueError(f"FlyOptions.rtl_layer_m must be within 0..100 m, got {self.rtl_layer_m!r}")
        if self.setpoints not in ("velaccel", "accel"):
            raise ValueError(f"FlyOptions.setpoints must be 'velaccel' or 'accel', got {self.setpoints!r}")
        if self.on_exit not in ("land", "hold"):
            raise ValueError(f"FlyOptions.on_exit must be 'land' or 'hold', got {self.on_exit!r}")
        if self.then not in ("continue", "home"):
            raise ValueError(f"FlyOptions.then must be 'continue' or 'home', got {self.then!r}")
        if self.resume_from is not None:
            if self.sysids is not None:
                raise ValueError("FlyOptions.sysids cannot be given with FlyOptions.resume_from: the takeover "
                                 "record says which vehicle is which uav")
            if self.log_dir is not None and Path(self.log_dir).resolve() == Path(self.resume_from).resolve():
                raise ValueError(f"FlyOptions.log_dir is FlyOptions.resume_from ({self.resume_from}): the resumed "
                                 "flight would overwrite the log it resumes from; give another directory, or none "
                                 f"({Path(self.resume_from) / 'resume-K'})")
        for name, texts in (("forward", [] if self.forward is None else [self.forward]),
                            ("outputs", list(self.outputs))):
            for text in texts:
                try:
                    parse_output(text)
                except ValueError as exc:
                    raise ValueError(f"FlyOptions.{name}: {exc}") from None
        if self.signing not in ("off", "prefer", "require"):
            raise ValueError(f"FlyOptions.signing must be 'off', 'prefer' or 'require', got {self.signing!r}")
        try:
            check_gcs_loss(self.gcs_loss, self.gcs_loss_timeout_s)
        except ValueError as exc:
            raise ValueError(f"FlyOptions.gcs_loss / gcs_loss_timeout_s: {exc}") from None
        if self.stale_s * self.rate_hz < 2:
            raise ValueError(f"FlyOptions.stale_s = {self.stale_s:g} s is under two control periods "
                             f"at {self.rate_hz:g} Hz (FlyOptions.rate_hz): raise one or the other, "
                             f"e.g. FlyOptions.stale_s {2.0 / self.rate_hz:g}")
