"""What a vehicle reports about being ready to fly, as its session receives it (sans-IO).

:class:`ReadinessReports` keeps the latest SYS_STATUS (sensors, the pre-arm bit, battery),
the estimator's health (ArduPilot EKF_STATUS_REPORT, PX4 ESTIMATOR_STATUS), GPS_RAW_INT, and
the STATUSTEXT lines that report failed pre-arm checks, reassembled from MAVLink 2 chunks
(STATUSTEXT ``id`` and ``chunk_seq``: a text longer than 50 characters comes in several
messages of one ``id``; the last one is shorter than 50, or empty). HOME_POSITION is the
session's own (:attr:`VehicleSession.home`). The judgement, what "ready" means, is the
readiness board's (:mod:`gcs_swarm.live.readiness`): this module only records.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["EstimatorReport", "GpsReport", "ReadinessReports", "StatusTextAssembler", "SysStatusReport"]

_CHUNK = 50  # STATUSTEXT.text characters
_CHUNK_TTL_S = 5.0  # a chunked text not finished within this long is given as it stands [s]
_PREARM_TTL_S = 40.0  # a pre-arm line is current for this long [s] (ArduCopter repeats every 30 s)


@dataclass(frozen=True, slots=True)
class SysStatusReport:
    """SYS_STATUS: sensor bit masks (MAV_SYS_STATUS_SENSOR) and the battery.

    ``voltage_v`` [V] is NaN and ``remaining_pct`` [%] None when not reported."""

    present: int
    enabled: int
    health: int
    voltage_v: float
    remaining_pct: int | None
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class EstimatorReport:
    """EKF_STATUS_REPORT or ESTIMATOR_STATUS: its ``flags`` and which message it was."""

    message: str
    flags: int
    rx_time_s: float


@dataclass(frozen=True, slots=True)
class GpsReport:
    """GPS_RAW_INT: ``fix_type`` (GPS_FIX_TYPE) and satellites visible (None: unknown)."""

    fix_type: int
    satellites: int | None
    rx_time_s: float


class StatusTextAssembler:
    """STATUSTEXT messages -> whole texts (MAVLink 2's ``id`` / ``chunk_seq``).

    ``id`` 0 is a text of one message. A text of several shares a non-zero ``id``; its
    chunks are joined in ``chunk_seq`` order and it is whole at the first chunk shorter than
    50 characters. A text whose end never comes (a lost chunk) is given as it stands after
    :data:`_CHUNK_TTL_S`, with ``...`` where a chunk is missing."""

    def __init__(self) -> None:
        self._parts: dict[int, tuple[int, dict[int, str], float]] = {}  # id -> (severity, seq->text, t0)

    def feed(self, severity: int, text: str, msg_id: int, chunk_seq: int, now_s: float) -> list[tuple[int, str]]:
        """One STATUSTEXT's fields; returns the texts it completes (severity, text)."""
        out = self._expire(now_s)
        if msg_id == 0:
            out.append((severity, text))
            return out
        sev, parts, t0 = self._parts.get(msg_id, (severity, {}, now_s))
        parts[chunk_seq] = text
        if len(text) < _CHUNK:
            self._parts.pop(msg_id, None)
            out.append((sev, _join(parts, chunk_seq)))
        else:
            self._parts[msg_id] = (sev, parts, t0)
        return out

    def _expire(self, now_s: float) -> list[tuple[int, str]]:
        out = []
        for mid, (sev, parts, t0) in list(self._parts.items()):
            if now_s - t0 > _CHUNK_TTL_S:
                del self._parts[mid]
                out.append((sev, _join(parts, max(parts)) + "..."))
        return out


def _join(parts: dict[int, str], last: int) -> str:
    return "".join(parts.get(i, "...") for i in range(last + 1))


class ReadinessReports:
    """The latest readiness reports of one vehicle (see the module).

    Attributes
    ----------
    sys_status : SysStatusReport or None
    estimator : EstimatorReport or None
    gps : GpsReport or None
    prearm : dict of str to float
        The pre-arm failures said lately (the text after its prefix -> when [s, ground-station
        time]); :meth:`prearm_lines` gives the current ones.
    """

    def __init__(self) -> None:
        self.sys_status: SysStatusReport | None = None
        self.estimator: EstimatorReport | None = None
        self.gps: GpsReport | None = None
        self.prearm: dict[str, float] = {}
        self.prearm_prefixes: tuple[str, ...] = ("PreArm:", "Preflight Fail:")
        self.texts = StatusTextAssembler()

    def handlers(self) -> dict[str, Callable[[Any, float], list[Any]]]:
        """Message name -> handler, for the session's table (each returns no event)."""
        return {"SYS_STATUS": self._on_sys_status, "EKF_STATUS_REPORT": self._on_ekf,
                "ESTIMATOR_STATUS": self._on_estimator, "GPS_RAW_INT": self._on_gps}

    def _on_sys_status(self, m: Any, now_s: float) -> list[Any]:
        mv = int(m.voltage_battery)
        rem = int(m.battery_remaining)
        self.sys_status = SysStatusReport(int(m.onboard_control_sensors_present), int(m.onboard_control_sensors_enabled),
                                          int(m.onboard_control_sensors_health),
                                          mv * 1e-3 if mv != 0xFFFF else math.nan,
                                          rem if rem >= 0 else None, now_s)
        return []

    def _on_ekf(self, m: Any, now_s: float) -> list[Any]:
        self.estimator = EstimatorReport("EKF_STATUS_REPORT", int(m.flags), now_s)
        return []

    def _on_estimator(self, m: Any, now_s: float) -> list[Any]:
        self.estimator = EstimatorReport("ESTIMATOR_STATUS", int(m.flags), now_s)
        return []

    def _on_gps(self, m: Any, now_s: float) -> list[Any]:
        sats = int(m.satellites_visible)
        self.gps = GpsReport(int(m.fix_type), sats if sats != 255 else None, now_s)
        return []

    def statustext(self, severity: int, text: str, msg_id: int, chunk_seq: int, now_s: float) -> list[tuple[int, str]]:
        """A STATUSTEXT's fields in; the whole texts out (a pre-arm one is also recorded)."""
        done = self.texts.feed(severity, text, msg_id, chunk_seq, now_s)
        for _, t in done:
            for prefix in self.prearm_prefixes:
                if t.startswith(prefix):
                    self.prearm[t[len(prefix):].strip()] = now_s
        return done

    def prearm_lines(self, now_s: float) -> list[str]:
        """The pre-arm failures said within the last :data:`_PREARM_TTL_S` [s], newest last."""
        for k in [k for k, t in self.prearm.items() if now_s - t > _PREARM_TTL_S]:
            del self.prearm[k]
        return [k for k, _ in sorted(self.prearm.items(), key=lambda kv: kv[1])]

    def clear_prearm(self) -> None:
        """Forget the pre-arm lines (the checks passed: SYS_STATUS says so)."""
        self.prearm.clear()
