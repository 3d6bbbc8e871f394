"""The error classes of gcs_swarm.

One base class, :class:`GcsSwarmError`; each subclass also inherits the builtin it resembles,
so ``except ValueError`` still catches a bad mission file. Messages say what to fix: the file,
the field and the value, or the vehicle and the result code.
"""

from __future__ import annotations

__all__ = [
    "CommandError",
    "ControllerError",
    "DiscoveryError",
    "EndpointError",
    "FlightError",
    "FlightLogError",
    "GcsSwarmError",
    "InfeasibleStageError",
    "KeyFileError",
    "LinkError",
    "MissionError",
    "ModeError",
    "MqttBridgeError",
    "MqttConfigError",
    "ParamError",
    "SigningError",
]


class GcsSwarmError(Exception):
    """Base class of every error gcs_swarm raises on purpose."""


class MissionError(GcsSwarmError, ValueError):
    """A mission file is malformed or inconsistent.

    Attributes
    ----------
    path : str or None
        The mission file.
    field : str or None
        The dotted path of the bad field inside it (``stages[2].duration_s``).
    value : object
        The offending value (``None`` when the field is missing).
    errors : list of (field, message, value)
        Every problem found (the first is ``field`` / ``value``).
    """

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None,
                 value: object = None) -> None:
        where = ""
        if path:
            where += f"{path}: "
        if field:
            where += f"{field}: "
        super().__init__(where + message)
        self.path = path
        self.field = field
        self.value = value
        #: every problem found, as ``(field, message, value)`` (the schema lists them all)
        self.errors: list[tuple[str, str, object]] = [(field or "", message, value)]


class InfeasibleStageError(MissionError):
    """A stage cannot converge in its prescribed time within the vehicle limits.

    The message gives the numbers: the acceleration or speed the stage needs and the limit.
    """


class ControllerError(GcsSwarmError, RuntimeError):
    """The swarm controller could not compute a command (bad input shapes, NaN state)."""


class LinkError(GcsSwarmError, ConnectionError):
    """A MAVLink link could not be opened, or was lost."""


class EndpointError(LinkError, ValueError):
    """An endpoint string (``udp://HOST:PORT``, ``tcp://...``, ``serial://...``) is malformed."""


class ModeError(GcsSwarmError, ValueError):
    """A flight mode name is unknown to the vehicle's autopilot."""


class FlightLogError(GcsSwarmError, ValueError):
    """A flight log (``flight.csv``, ``plan.json``) is missing, truncated or malformed.

    Attributes
    ----------
    path : str
        The file.
    line : int or None
        1-based line number of the bad line, when known.
    column : str or None
        The column name (``flight.csv``) or field path (``plan.json``: ``stages[1].t_deadline``).
    """

    def __init__(self, message: str, *, path: str, line: int | None = None,
                 column: str | None = None) -> None:
        where = str(path)
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column!r}"
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line
        self.column = column


class DiscoveryError(GcsSwarmError, LookupError):
    """Vehicles are missing, duplicated, or of an unexpected kind after discovery."""


class CommandError(GcsSwarmError, RuntimeError):
    """A vehicle refused a command or did not acknowledge it.

    Attributes
    ----------
    vehicle : str
        The vehicle, as ``link/sysid``.
    command : str
        The command's name (``MAV_CMD_COMPONENT_ARM_DISARM``).
    result : str
        The MAV_RESULT name, or ``"TIMEOUT"`` when no COMMAND_ACK arrived.
    """

    def __init__(self, vehicle: str, command: str, result: str, detail: str = "") -> None:
        msg = f"vehicle {vehicle}: {command} -> {result}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)
        self.vehicle = vehicle
        self.command = command
        self.result = result


class ParamError(GcsSwarmError, RuntimeError):
    """A vehicle did not take (or did not answer for) a parameter.

    Attributes
    ----------
    vehicle : str
        The vehicle, as ``link/sysid``.
    param : str
        The parameter's name (``FS_GCS_ENABLE``).
    value : float or None
        The value asked for (None for a read).
    result : str
        ``"REJECTED"`` (the vehicle answered with another value) or ``"TIMEOUT"``.
    got : float or None
        The value the vehicle answered with, if any.
    """

    def __init__(self, vehicle: str, param: str, value: float | None, result: str, got: float | None = None,
                 detail: str = "") -> None:
        what = f"PARAM_SET {param} = {value:g}" if value is not None else f"PARAM_REQUEST_READ {param}"
        msg = f"vehicle {vehicle}: {what} -> {result}"
        if got is not None and value is not None:
            msg += f" (the vehicle kept {got:g})"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)
        self.vehicle = vehicle
        self.param = param
        self.value = value
        self.result = result
        self.got = got


class MqttConfigError(GcsSwarmError, ValueError):
    """An MQTT bridge setting (``--mqtt`` URL, prefix, rate, TLS file) is malformed.

    Attributes
    ----------
    field : str
        The setting (``url``, ``telemetry_rate_hz``, ``ca_file``, ...).
    value : object
        The offending value (passwords are never included).
    """

    def __init__(self, message: str, *, field: str, value: object = None) -> None:
        super().__init__(f"MQTT {field}: {message}")
        self.field = field
        self.value = value


class MqttBridgeError(GcsSwarmError, ConnectionError):
    """The MQTT bridge could not reach its broker in time (the message names the last error)."""


class FlightError(GcsSwarmError, RuntimeError):
    """The live flight could not go on: the fleet does not fit the mission, telemetry does not
    arrive, the form-up does not converge, or the fleet simulator of ``gcs-swarm demo`` failed.
    The message names the vehicles (uav index and name) and the figures concerned."""


class KeyFileError(GcsSwarmError, ValueError):
    """A signing key file is missing, unsafe (readable by others) or malformed. The message
    names the file and the field, never a key."""

    def __init__(self, path: object, message: str, *, field: str | None = None) -> None:
        where = str(path) + (f": {field}" if field else "")
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.field = field


class SigningError(GcsSwarmError, PermissionError):
    """MAVLink signing refused a vehicle: it does not sign, signs with another key, or a key
    could not be provisioned. The message names the vehicle."""
