"""MAVLink 2 on the wire, for the ground station and the simulator alike.

One place for what both ends do to bytes without pymavlink's message objects: the CRC-16/MCRF4XX
with CRC_EXTRA (:mod:`.crc`), framing with precomputed layouts (:mod:`.framing`: pack one
message, check a frame, :func:`scan` a run of known messages), signing (:mod:`.signing`: sign
what is sent, check what is received), a sender's :class:`FrameEncoder` (:mod:`.encoder`:
sequence numbers, signed while it has a key), the hot messages' decoders (:mod:`.hot`:
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, the setpoint stream), the fleet's setpoint encoder
(:mod:`.setpoints`) and the key file (:mod:`.keyfile`). Imports run up that list: ``crc`` and
``framing`` are the leaves, nothing imports back. Every byte is pymavlink's (``tests/test_wire.py``); what
is not a whole, unsigned MAVLink 2 frame of a known message is left to pymavlink, which
decodes or counts it. A leaf: it imports numpy and pymavlink only.
"""

from .crc import crc16, crc_mcrf4xx
from .encoder import FrameEncoder
from .framing import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    MessageLayout,
    WireMessage,
    layout,
    layouts,
    scan,
    scan_fields,
)
from .hot import (
    LPN_FRAME,
    SETPOINT,
    TELEMETRY,
    lpn_record,
)
from .setpoints import (
    FRAME_LEN,
    MAV_FRAME_LOCAL_NED,
    TYPE_MASK_ACCEL_ONLY,
    TYPE_MASK_VEL_ACCEL,
    AccelSetpointBatch,
    encode_accel_setpoint,
)

__all__ = [
    "FRAME_LEN",
    "GCS_COMPONENT_ID",
    "GCS_SYSTEM_ID",
    "LPN_FRAME",
    "MAV_FRAME_LOCAL_NED",
    "SETPOINT",
    "TELEMETRY",
    "TYPE_MASK_ACCEL_ONLY",
    "TYPE_MASK_VEL_ACCEL",
    "AccelSetpointBatch",
    "FrameEncoder",
    "MessageLayout",
    "WireMessage",
    "crc16",
    "crc_mcrf4xx",
    "encode_accel_setpoint",
    "layout",
    "layouts",
    "lpn_record",
    "scan",
    "scan_fields",
]
