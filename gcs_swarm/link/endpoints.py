"""Endpoint strings -> typed endpoints.

===================================  ================================================
``udp://HOST:PORT``                  one vehicle per UDP port; we send first, it answers
``udp://HOST:P1-P2`` (or ``/STEP``)  a range of those (``127.0.0.1:14540-14582``)
``HOST:PORT``                        shorthand for ``udp://HOST:PORT``
``udpin://HOST:PORT``                listen; many vehicles push to one port (range too)
``tcp://HOST:PORT``                  TCP client with reconnect (ArduPilot SITL: 5760 + 10 i)
``serial:///dev/ttyUSB0:57600``      serial port at a baud rate (57600 if omitted)
===================================  ================================================
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from ..errors import EndpointError

__all__ = ["Endpoint", "parse_endpoint", "parse_endpoints"]

Scheme = Literal["udp", "udpin", "tcp", "serial"]
_DEFAULT_BAUD = 57600
_PORTS = re.compile(r"^(?P<first>\d+)(?:-(?P<last>\d+)(?:/(?P<step>\d+))?)?$")
_MAX_RANGE = 4096


@dataclass(frozen=True, slots=True)
class Endpoint:
    """One link to open.

    Attributes
    ----------
    scheme : {"udp", "udpin", "tcp", "serial"}
    host : str
        Host for udp/udpin/tcp ("" for serial).
    port : int
        Port for udp/udpin/tcp (0 for serial).
    device : str
        Serial device path ("" otherwise).
    baud : int
        Serial baud rate (0 otherwise).
    """

    scheme: Scheme
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_endpoint(text: str) -> list[Endpoint]:
    """Parse one endpoint string (a port range gives several endpoints).

    Raises
    ------
    EndpointError
        Naming the string and what is wrong with it.
    """
    if not isinstance(text, str) or not text.strip():
        raise EndpointError(f"bad endpoint {text!r}: empty")
    s = text.strip()
    scheme, sep, rest = s.partition("://")
    if not sep:
        if s.startswith("serial:"):
            scheme, rest = "serial", s[len("serial:"):]
        else:
            scheme, rest = "udp", s
    scheme = scheme.lower()
    if scheme == "serial":
        return [_parse_serial(text, rest)]
    if scheme not in ("udp", "udpin", "tcp"):
        raise EndpointError(f"bad endpoint {text!r}: unknown scheme {scheme!r} "
                            "(use udp://, udpin://, tcp:// or serial://)")
    host, colon, ports = rest.rpartition(":")
    if not colon or not host:
        raise EndpointError(f"bad endpoint {text!r}: expected {scheme}://HOST:PORT")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    m = _PORTS.match(ports)
    if not m:
        raise EndpointError(f"bad endpoint {text!r}: port {ports!r} is not a number or range P1-P2[/STEP]")
    first = int(m["first"])
    last = int(m["last"]) if m["last"] else first
    step = int(m["step"]) if m["step"] else 1
    for p in (first, last):
        if not 1 <= p <= 65535:
            raise EndpointError(f"bad endpoint {text!r}: port {p} out of range 1..65535")
    if last < first:
        raise EndpointError(f"bad endpoint {text!r}: range {first}-{last} runs backwards")
    if step < 1:
        raise EndpointError(f"bad endpoint {text!r}: step must be >= 1")
    count = (last - first) // step + 1
    if count > _MAX_RANGE:
        raise EndpointError(f"bad endpoint {text!r}: range has {count} ports (at most {_MAX_RANGE})")
    return [Endpoint(scheme, host=host, port=p) for p in range(first, last + 1, step)]  # type: ignore[arg-type]


def _parse_serial(text: str, rest: str) -> Endpoint:
    device, baud = rest, _DEFAULT_BAUD
    head, colon, tail = rest.rpartition(":")
    if colon and tail.isdigit():
        device, baud = head, int(tail)
    elif colon and tail and not tail.startswith("/"):
        raise EndpointError(f"bad endpoint {text!r}: baud rate {tail!r} is not a number")
    if not device:
        raise EndpointError(f"bad endpoint {text!r}: expected serial://DEVICE[:BAUD]")
    if baud <= 0:
        raise EndpointError(f"bad endpoint {text!r}: baud rate must be > 0")
    return Endpoint("serial", device=device, baud=baud)


def parse_endpoints(texts: str | Iterable[str]) -> list[Endpoint]:
    """Parse endpoints from a list, or from one string separated by commas or spaces."""
    if isinstance(texts, str):
        texts = [t for t in re.split(r"[,\s]+", texts) if t]
    out: list[Endpoint] = []
    for t in texts:
        out.extend(parse_endpoint(t))
    if not out:
        raise EndpointError("no endpoints given")
    seen: set[str] = set()
    for ep in out:
        if str(ep) in seen:
            raise EndpointError(f"endpoint {ep} is given twice")
        seen.add(str(ep))
    return out
