"""One simulated autopilot's state and the moves every part of it makes.

:class:`AutopilotBase` is the ground floor of :class:`~vehicle_sim.autopilot.Autopilot`: who the
vehicle is (index, system id, flavour), its row of the fleet's :class:`~vehicle_sim.state.FleetState`,
its parameters and stream schedule, how its frames leave (the encoder, status texts, signing),
arming, when it needs its next step (``FleetState.wake_s``), and the guard every message handler
runs behind (:meth:`AutopilotBase._handle`). The floors above it, each one concern, build on
this one and on those below them: the setpoints (:mod:`vehicle_sim.setpoints`), modes and the
failsafes (:mod:`vehicle_sim.flight`), the telemetry streams (:mod:`vehicle_sim.telemetry`), the
commands (:mod:`vehicle_sim.commands`); :mod:`vehicle_sim.autopilot` is the top.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs_swarm.wire import FrameEncoder

from .codec import BadInputCounters
from .modes import Flavour, ModeSpec
from .params import ParamStore, default_params
from .signing import VehicleSigning
from .state import FleetState
from .streams import ARDUPILOT_DEFAULT_RATES_HZ, PX4_DEFAULT_RATES_HZ, StreamSchedule

__all__ = ["POLL_S", "PREARM_PERIOD_S", "AutopilotBase", "AutopilotConfig"]

_log = logging.getLogger("vehicle_sim.autopilot")

#: How often an armed autopilot checks its mode's progress [sim s].
POLL_S = 0.1
#: How often a failing pre-arm check is said again (ArduCopter's PREARM_DISPLAY_PERIOD) [sim s].
PREARM_PERIOD_S = 30.0


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """Start-up behaviour of a simulated autopilot (sim seconds).

    Attributes
    ----------
    ekf_delay_s : float
        Time from boot until the EKF has a position: LOCAL_POSITION_NED starts, home is set,
        arming is allowed (a real ArduCopter SITL takes ~42 s; short by default).
    boot_s : float
        Time until ArduPilot says "ArduPilot Ready" (and resets a mode set during boot to
        STABILIZE).
    boot_text : bool
        Send plain (non-MAVLink) boot text during boot, as a real ArduPilot console does.
    takeoff_alt_m : float
        Takeoff altitude when MAV_CMD_NAV_TAKEOFF gives none (NaN or 0) [m above home].
    """

    ekf_delay_s: float = 3.0
    boot_s: float = 1.0
    boot_text: bool = False
    takeoff_alt_m: float = 2.5


_BOOT_TEXT = (
    b"Init ArduCopter V4.6.0-dev (vehicle_sim)\r\n",
    b"Free RAM: 65535\r\n",
    b"FW Ver: 120\r\n",
    b"----------------------------------------\r\n",
    b"Starting sketch 'ArduCopter'\r\n",
    b"Init Gyro**\r\n",
)


class AutopilotBase:
    """The state and shared moves of simulated vehicle ``index`` (see the module).

    Parameters
    ----------
    index : int
        Row of this vehicle in ``state``.
    sysid : int
        Its MAVLink system id (1..255); component id is 1.
    flavour : Flavour
        ArduCopter or PX4 conventions.
    state : FleetState
        The fleet's physics and setpoint arrays.
    uid : int
        AUTOPILOT_VERSION ``uid`` (unique per vehicle).
    config : AutopilotConfig, optional
    unix_at_boot_s : float
        Unix time [s] at sim time 0 (SYSTEM_TIME.time_unix_usec).
    phase_s : float
        Offset of this vehicle's stream schedule [s].
    signing_key : bytes, optional
        Start with MAVLink 2 signing on, with this 32-byte key (as if provisioned with
        SETUP_SIGNING before boot; see :mod:`vehicle_sim.signing`).
    """

    def __init__(self, index: int, sysid: int, flavour: Flavour, state: FleetState, *, uid: int,
                 config: AutopilotConfig | None = None, unix_at_boot_s: float = 0.0,
                 phase_s: float = 0.0, signing_key: bytes | None = None) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"Autopilot: sysid must be 1..255, got {sysid}")
        self.index = index
        self.sysid = sysid
        self.compid = 1
        self.flavour = flavour
        self.state = state
        self.uid = uid
        self.config = config or AutopilotConfig()
        self.unix_at_boot_s = unix_at_boot_s
        self.px4 = flavour.mav_autopilot == mav.MAV_AUTOPILOT_PX4
        self.counters = BadInputCounters()
        self.internal_errors = 0
        self.signing = VehicleSigning(self.counters)
        if signing_key is not None:
            self.signing.setup(signing_key, 0)
        # frames are signed when they leave (receive / step), in the order they leave: a reply
        # framed before the COMMAND_ACK that goes first must not carry the older timestamp
        self.encoder = FrameEncoder(sysid, self.compid)
        self._mav = self.encoder.mav
        self.params = ParamStore(default_params(flavour.name, sysid), bytewise=self.px4)
        self.schedule = StreamSchedule(PX4_DEFAULT_RATES_HZ if self.px4 else ARDUPILOT_DEFAULT_RATES_HZ,
                                       phase_s)
        self.mode: ModeSpec = flavour.mode(flavour.boot_mode)
        self.booted = self.px4 or self.config.boot_s <= 0
        self.ekf_ready = False
        #: sim time the EKF gets its position (a fault may move it later: SimFleet.delay_ekf)
        self.ekf_at_s = self.config.ekf_delay_s
        self._prearm_said_s = -math.inf  # the last "PreArm: ..." line [sim s]
        self._mode_set_in_boot = False
        self._boot_lines = list(_BOOT_TEXT) if (self.config.boot_text and not self.px4) else []
        self._outbox: list[bytes] = []
        self._ground_since_s = 0.0
        self._armed_s = 0.0
        self._apply_params()
        self.state.wake_s[index] = 0.0

    @property
    def armed(self) -> bool:
        """Whether the motors are armed."""
        return bool(self.state.armed[self.index])

    def _set_armed(self, armed: bool, now_s: float) -> None:
        self.state.armed[self.index] = armed
        self._armed_s = now_s
        self._ground_since_s = now_s
        if armed:
            self.state.set_hold(self.index)
            self._wake(now_s)

    def _handle(self, name: str, target: int, handler: Callable[..., bytes | None], *args: Any) -> bytes:
        """``handler(*args)`` for a message of type ``name`` addressed to ``target``: another
        system's is counted and dropped, an absurd one counted as malformed, a bug logged."""
        if target not in (0, self.sysid):
            self.counters.other_sysid += 1
            return b""
        try:
            return handler(*args) or b""
        except (ValueError, OverflowError, struct.error):
            # a well-formed frame with absurd values (NaN ids, huge ints): ignore it
            self.counters.malformed += 1
        except Exception:
            # a simulator bug must not take the vehicle down: log it, keep flying
            self.internal_errors += 1
            if self.internal_errors == 1:
                _log.exception("vehicle %d: error handling %s", self.index, name)
        return b""

    def _wake(self, now_s: float) -> None:
        """Tell the caller when the next step() is needed."""
        t = self.schedule.next_due_s()
        if self._boot_lines:
            t = min(t, now_s + 0.2)
        if not self.booted:
            t = min(t, self.config.boot_s)
        if not self.ekf_ready:
            t = min(t, self.ekf_at_s)
            if self.booted and self._prearm_said_s > -math.inf:
                t = min(t, self._prearm_said_s + PREARM_PERIOD_S)
        if self.armed:
            t = min(t, now_s + POLL_S)
        self.state.wake_s[self.index] = t

    def _apply_params(self) -> None:
        st, i, pr = self.state, self.index, self.params
        vmax = st.limits.max_speed_mps
        if self.px4:
            st.vmax_xy[i] = min(pr["MPC_XY_VEL_MAX"], vmax)
            st.vmax_up[i] = pr["MPC_Z_VEL_MAX_UP"]
            st.vmax_down[i] = pr["MPC_Z_VEL_MAX_DN"]
        else:
            st.vmax_xy[i] = min(pr["WPNAV_SPEED"] / 100.0, vmax)
            st.vmax_up[i] = pr["WPNAV_SPEED_UP"] / 100.0
            st.vmax_down[i] = pr["WPNAV_SPEED_DN"] / 100.0

    def _text_bytes(self, severity: int, text: str) -> bytes:
        return self.encoder.encode(self._mav.statustext_encode(severity, text.encode()[:50]))

    def _text(self, severity: int, text: str) -> None:
        self._outbox.append(self._text_bytes(severity, text))
