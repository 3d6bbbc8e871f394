"""The parameters a simulated vehicle exposes through the MAVLink parameter protocol."""

from __future__ import annotations

import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["Param", "ParamStore", "default_params"]

_INT_TYPES = {mav.MAV_PARAM_TYPE_UINT8, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_UINT16,
              mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_UINT32, mav.MAV_PARAM_TYPE_INT32}


@dataclass(slots=True)
class Param:
    """One parameter: name (<= 16 chars), value, MAV_PARAM_TYPE and allowed range."""

    name: str
    value: float
    type: int = mav.MAV_PARAM_TYPE_REAL32
    min: float = float("-inf")
    max: float = float("inf")


def default_params(flavour: str, sysid: int) -> list[Param]:
    """The parameter table of a fresh vehicle of ``flavour`` with system id ``sysid``."""
    i16, i32, i8, f = (mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_INT8,
                       mav.MAV_PARAM_TYPE_REAL32)
    if flavour == "px4":
        return [
            Param("MAV_SYS_ID", sysid, i32, 1, 255),
            Param("COM_OF_LOSS_T", 1.0, f, 0.0, 60.0),
            Param("COM_OBL_RC_ACT", 0, i32, 0, 7),
            Param("COM_DISARM_LAND", 2.0, f, -1.0, 20.0),
            Param("COM_DISARM_PRFLT", 10.0, f, -1.0, 20.0),
            Param("MIS_TAKEOFF_ALT", 2.5, f, 0.0, 100.0),
            Param("RTL_RETURN_ALT", 30.0, f, 0.0, 150.0),
            Param("MPC_XY_VEL_MAX", 12.0, f, 0.0, 20.0),
            Param("MPC_Z_VEL_MAX_UP", 3.0, f, 0.5, 8.0),
            Param("MPC_Z_VEL_MAX_DN", 1.5, f, 0.5, 4.0),
            Param("MPC_LAND_SPEED", 0.7, f, 0.6, 4.0),
            Param("NAV_DLL_ACT", 0, i32, 0, 6),
            Param("NAV_RCL_ACT", 2, i32, 0, 6),
            Param("COM_DL_LOSS_T", 10, i32, 5, 300),
            Param("SYS_AUTOSTART", 4001, i32, 0, 9999999),
            Param("GF_ACTION", 1, i32, 0, 5),
            Param("GF_MAX_VER_DIST", 0.0, f, 0.0, 10000.0),
            Param("GF_MAX_HOR_DIST", 0.0, f, 0.0, 10000.0),
            Param("BAT_LOW_THR", 0.15, f, 0.12, 0.5),
            Param("BAT_CRIT_THR", 0.07, f, 0.05, 0.5),
            Param("COM_LOW_BAT_ACT", 0, i32, 0, 3),
            Param("BAT1_CAPACITY", 5000.0, f, -1.0, 100000.0),
            Param("BAT1_N_CELLS", 3, i32, 1, 16),
        ]
    return [
        Param("SYSID_THISMAV", sysid, i16, 1, 255),
        Param("GUID_TIMEOUT", 3.0, f, 0.1, 5.0),
        Param("DISARM_DELAY", 10, i8, 0, 127),
        Param("RTL_ALT", 1500, i32, 200, 300000),
        Param("LAND_SPEED", 50, i16, 30, 200),
        Param("WPNAV_SPEED", 1000, f, 10, 2000),
        Param("WPNAV_SPEED_UP", 250, f, 10, 1000),
        Param("WPNAV_SPEED_DN", 150, f, 10, 500),
        Param("ARMING_CHECK", 1, i32, 0, 0x7FFFFFFF),
        Param("FRAME_CLASS", 1, i8, 0, 20),
        Param("FS_GCS_ENABLE", 0, i8, 0, 7),
        Param("FS_GCS_TIMEOUT", 5.0, f, 2.0, 120.0),
        Param("SYSID_MYGCS", 255, i16, 1, 255),
        Param("FENCE_ENABLE", 0, i8, 0, 1),
        Param("FENCE_TYPE", 7, i8, 0, 15),
        Param("FENCE_ACTION", 1, i8, 0, 6),
        Param("FENCE_ALT_MAX", 100.0, f, 10.0, 1000.0),
        Param("FENCE_ALT_MIN", -10.0, f, -100.0, 100.0),
        Param("FENCE_RADIUS", 300.0, f, 30.0, 10000.0),
        Param("FENCE_MARGIN", 2.0, f, 1.0, 10.0),
        Param("BATT_CAPACITY", 5000, i32, 0, 1000000),
        Param("BATT_LOW_VOLT", 10.5, f, 0.0, 100.0),
        Param("BATT_LOW_TIMER", 10, i32, 0, 120),
        Param("BATT_FS_LOW_ACT", 0, i8, 0, 5),
        Param("SIM_BATT_VOLTAGE", 12.6, f, 0.0, 100.0),
        Param("SIM_BATT_CAP_AH", 5.0, f, 0.0, 1000.0),
    ]


class ParamStore:
    """Parameters by name and index, with the flavour's wire encoding.

    ArduPilot puts integer values in ``param_value`` as a C cast (2 -> 2.0); PX4 copies the
    int32's bytes into the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
    """

    def __init__(self, params: list[Param], *, bytewise: bool) -> None:
        self.params = params
        self._index = {p.name: i for i, p in enumerate(params)}
        self.bytewise = bytewise

    def __getitem__(self, name: str) -> float:
        return self.params[self._index[name]].value

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return len(self.params)

    def index(self, name: str) -> int | None:
        """Index of ``name``, or None."""
        return self._index.get(name)

    def wire_value(self, p: Param) -> float:
        """``param_value`` as sent for ``p``."""
        if self.bytewise and p.type in _INT_TYPES:
            return float(struct.unpack("<f", struct.pack("<i", int(p.value)))[0])
        return float(p.value)

    def from_wire(self, p: Param, value: float) -> float:
        """The value a PARAM_SET of ``value`` means for ``p``."""
        if self.bytewise and p.type in _INT_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        if p.type in _INT_TYPES:
            return float(round(value))
        return float(value)

    def set(self, name: str, wire_value: float) -> Param | None:
        """Set ``name`` from a PARAM_SET; out-of-range values are refused (value kept).

        Returns the parameter (to echo in PARAM_VALUE), or None if there is no such name.
        """
        i = self._index.get(name)
        if i is None:
            return None
        p = self.params[i]
        v = self.from_wire(p, wire_value)
        if v == v and p.min <= v <= p.max:
            p.value = v
        return p
