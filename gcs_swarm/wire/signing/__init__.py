"""MAVLink 2 message signing on the wire: sign what we send (:mod:`.sign`), check what we
receive (:mod:`.check`).

The rules are the MAVLink signing specification's, as the MAVLink C library and ArduPilot
(``libraries/GCS_MAVLink/GCS_Signing.cpp``) apply them; both the ground station
(:mod:`gcs_swarm.link.signing`) and the simulator (:mod:`vehicle_sim.signing`) build on them.
"""

from .check import SignatureCheck, SignatureStatus, signed_frame_end, strip_verified, verify_frame
from .sign import (
    EPOCH_2015_UNIX_S,
    IFLAG_SIGNED,
    KEY_LEN,
    NEW_STREAM_WINDOW,
    SIGNATURE_LEN,
    UNSIGNED_ACCEPTED,
    FrameSigner,
    SigningClock,
    all_keys,
    fixed_signer,
    frame_signature,
    is_signed,
    key_fingerprint,
    sign_flagged,
    sign_rows,
    sign_stream,
    sign_unsigned,
    signing_timestamp,
)

__all__ = [
    "EPOCH_2015_UNIX_S",
    "IFLAG_SIGNED",
    "KEY_LEN",
    "NEW_STREAM_WINDOW",
    "SIGNATURE_LEN",
    "UNSIGNED_ACCEPTED",
    "FrameSigner",
    "SignatureCheck",
    "SignatureStatus",
    "SigningClock",
    "all_keys",
    "fixed_signer",
    "frame_signature",
    "is_signed",
    "key_fingerprint",
    "sign_flagged",
    "sign_rows",
    "sign_stream",
    "sign_unsigned",
    "signed_frame_end",
    "signing_timestamp",
    "strip_verified",
    "verify_frame",
]
