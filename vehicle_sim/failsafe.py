"""The vehicle-side failsafe for a lost ground station, as ArduCopter and PX4 implement it.

A vehicle that stops hearing its ground station's HEARTBEAT for a while acts on its own:

* **ArduCopter** (``Copter::failsafe_gcs_check`` / ``failsafe_gcs_on_event`` in
  ArduCopter/events.cpp): HEARTBEATs from system ``SYSID_MYGCS`` (255) count; once one was
  heard, ``FS_GCS_TIMEOUT`` seconds (default 5, range 2-120) without one trigger the action of
  ``FS_GCS_ENABLE`` (default 0). Armed and landed, it disarms ("GCS Failsafe - Disarming").
  Values: 0 none, 1 RTL, 2 RTL (the removed "continue mission"), 3 SmartRTL or RTL,
  4 SmartRTL or Land, 5 Land, 6 Auto DO_LAND_START or RTL, 7 Brake or Land; anything else RTL.
  A Land entered by a failsafe waits :data:`LAND_PAUSE_S` before it descends
  (``set_mode_land_with_pause``). Contact regained clears the failsafe; the mode stays.
* **PX4** (commander's GCS connection loss, ``Failsafe::fromNavDllOrRclActParam``): HEARTBEATs
  of type MAV_TYPE_GCS count; ``COM_DL_LOSS_T`` seconds (default 10, range 5-300) without one
  trigger ``NAV_DLL_ACT`` (default 0): 0 none, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm;
  other values only warn.

The simulator has no AUTO mission to jump into (6 goes straight to RTL, as ArduCopter does
without a DO_LAND_START) and a Terminate stops the motors, as a Disarm does.

Sans-IO and clock-free: :class:`GcsWatch` is told when a HEARTBEAT arrives and asked with the
current time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LAND_PAUSE_S", "GcsLossAction", "GcsWatch", "ardupilot_gcs_action", "px4_gcs_action"]

#: ArduCopter's LAND_WITH_DELAY_MS: a failsafe Land holds this long [s] before descending.
LAND_PAUSE_S = 4.0


@dataclass(frozen=True, slots=True)
class GcsLossAction:
    """What a vehicle does when the ground station is lost.

    ``mode`` is the mode to enter (None: no mode change); ``disarm`` stops the motors;
    ``text`` is the STATUSTEXT the autopilot sends (empty: none).
    """

    mode: str | None
    disarm: bool = False
    text: str = ""


def ardupilot_gcs_action(fs_gcs_enable: float) -> GcsLossAction:
    """The action of ArduCopter's ``FS_GCS_ENABLE`` (armed and flying)."""
    value = int(fs_gcs_enable)
    if value == 0:
        return GcsLossAction(None)
    if value in (3, 4):  # SmartRTL (its "or RTL" / "or Land" fallback needs no path history)
        return GcsLossAction("SMART_RTL", text="GCS Failsafe")
    if value == 5:
        return GcsLossAction("LAND", text="GCS Failsafe")
    if value == 6:  # no mission with a DO_LAND_START here: RTL, as ArduCopter falls back
        return GcsLossAction("RTL", text="Trying RTL Mode")
    if value == 7:
        return GcsLossAction("BRAKE", text="GCS Failsafe")
    return GcsLossAction("RTL", text="GCS Failsafe")  # 1, 2 and invalid values


def px4_gcs_action(nav_dll_act: float) -> GcsLossAction:
    """The action of PX4's ``NAV_DLL_ACT`` (armed)."""
    value = int(nav_dll_act)
    text = "Connection to ground station lost"  # under STATUSTEXT's 50 characters
    if value == 0:
        return GcsLossAction(None)
    if value == 1:
        return GcsLossAction("HOLD", text=text)
    if value == 2:
        return GcsLossAction("RTL", text=text)
    if value == 3:
        return GcsLossAction("LAND", text=text)
    if value in (5, 6):
        return GcsLossAction(None, disarm=True, text=text)
    return GcsLossAction(None, text=text)  # warn only


def px4_offboard_loss_action(com_obl_rc_act: float, nav_rcl_act: float) -> GcsLossAction:
    """PX4's action when OFFBOARD's setpoints stop for COM_OF_LOSS_T, on a vehicle without RC
    (every simulated one, and PX4 SIH without a joystick), as commander's failsafe decides it
    (``failsafe.cpp``: ``fromOffboardLossActParam`` then ``checkModeFallback``).

    ``COM_OBL_RC_ACT`` 0-2 (the default 0: Position, Altitude, Stabilized) are manual modes:
    without RC PX4 takes ``NAV_RCL_ACT`` instead (default 2: Return), and where that is
    disabled the manual mode cannot run and it falls back to Return too. 3 Return, 4 Land,
    5 Hold; 6 (terminate) and 7 (disarm) stop the motors."""
    value = int(com_obl_rc_act)
    text = "Failsafe activated: offboard lost"
    if value in (0, 1, 2):
        # NAV_RCL_ACT takes NAV_DLL_ACT's values (both through fromNavDllOrRclActParam); where
        # it changes no mode (disabled, warn only) the manual mode cannot run: Return
        rc = px4_gcs_action(nav_rcl_act)
        if rc.disarm:
            return GcsLossAction(None, disarm=True, text=text)
        return GcsLossAction(rc.mode or "RTL", text=text)
    if value in (6, 7):
        return GcsLossAction(None, disarm=True, text=text)
    return GcsLossAction({3: "RTL", 4: "LAND", 5: "HOLD"}.get(value, "RTL"), text=text)


class GcsWatch:
    """When the ground station was last heard, and whether its loss is in effect.

    The failsafe only arms once a ground station was heard at all (a vehicle nobody ever
    connected to does not fail safe), and triggers once per loss: :meth:`check` returns
    ``"lost"`` once, then ``"regained"`` when HEARTBEATs come back.
    """

    def __init__(self) -> None:
        self.last_heard_s = -math.inf
        self.lost = False
        self.losses = 0  # failsafes triggered (for tests and status)

    def heard(self, now_s: float) -> None:
        """A HEARTBEAT of the ground station arrived at sim time ``now_s``."""
        self.last_heard_s = now_s

    def check(self, now_s: float, timeout_s: float) -> str | None:
        """``"lost"`` when the ground station has just been silent for ``timeout_s`` [s],
        ``"regained"`` when it was lost and is heard again, else None."""
        if self.last_heard_s == -math.inf:
            return None
        silent = now_s - self.last_heard_s > timeout_s
        if silent and not self.lost:
            self.lost = True
            self.losses += 1
            return "lost"
        if not silent and self.lost:
            self.lost = False
            return "regained"
        return None
