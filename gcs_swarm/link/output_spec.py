"""``--out`` strings -> typed MAVLink outputs (:class:`OutputSpec`).

One output is a MAVLink endpoint another ground station (QGroundControl, MAVProxy) watches the
fleet through, written as MAVProxy writes its ``--out``, with options after commas::

    udp:HOST:PORT                 we send to HOST:PORT (QGroundControl listens on 14550);
                                  its answers come back to our socket (= udpout:HOST:PORT)
    udpin:HOST:PORT               we listen on HOST:PORT; we send to whoever spoke last
    HOST:PORT                     shorthand for udp:HOST:PORT (``--forward``'s form)
    ...,rw                        this output may command the fleet (default: read-only)
    ...,sysids=1-5+9              only these vehicles (system ids; ranges joined by ``+``)
    ...,rate=4                    at most 4 frames a second per message type per vehicle [Hz]

``udp:127.0.0.1:14550,sysids=1-3,rate=2,rw`` is all of them at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from ..errors import EndpointError

__all__ = ["OutputSpec", "parse_output"]

Mode = Literal["udpout", "udpin"]


@dataclass(frozen=True, slots=True)
class OutputSpec:
    """One MAVLink output (see the module).

    Attributes
    ----------
    mode : {"udpout", "udpin"}
        ``udpout``: we send to (host, port); ``udpin``: we bind (host, port) and answer the last
        peer heard.
    host, port : str, int
    rw : bool
        Commands from this output reach the fleet (read-only when False: refused and counted).
    sysids : frozenset of int, optional
        Only these vehicles' frames go out, and only they may be asked or commanded (None: all).
    rate_hz : float, optional
        At most this many frames per second [Hz, ground-station time] of each message type of
        each vehicle (None: all of them).
    text : str
        As given (how the status and the summary name it).
    """

    mode: Mode
    host: str
    port: int
    rw: bool = False
    sysids: frozenset[int] | None = None
    rate_hz: float | None = None
    text: str = ""

    def __str__(self) -> str:
        return self.text or f"{'udpin' if self.mode == 'udpin' else 'udp'}:{self.host}:{self.port}"

    def allows(self, sysid: int) -> bool:
        """Whether vehicle ``sysid`` is seen (and may be asked) through this output."""
        return self.sysids is None or sysid in self.sysids


def _sysids(value: str, text: str) -> frozenset[int]:
    out: set[int] = set()
    for part in value.split("+"):
        lo, sep, hi = part.strip().partition("-")
        try:
            ids = range(int(lo), int(hi) + 1) if sep else range(int(lo), int(lo) + 1)
        except ValueError:
            raise EndpointError(f"MAVLink output {text!r}: sysids={value!r} must be system ids like 1-5+9") from None
        if not ids or any(not 1 <= i <= 255 for i in ids):
            raise EndpointError(f"MAVLink output {text!r}: sysids={value!r}: system ids are within 1..255")
        out.update(ids)
    return frozenset(out)


def parse_output(text: str, *, rw: bool = False) -> OutputSpec:
    """Parse one ``--out`` string (see the module); ``rw`` makes it read-write whatever it says.

    Raises
    ------
    EndpointError
        Naming the string and what is wrong in it (scheme, host, port, option, value).
    """
    if not isinstance(text, str) or not text.strip():
        raise EndpointError(f"MAVLink output {text!r}: expected udp:HOST:PORT or udpin:HOST:PORT")
    head, *options = [p.strip() for p in text.strip().split(",")]
    scheme, _, rest = head.partition(":")
    mode: Mode
    if scheme in ("udp", "udpout"):
        mode = "udpout"
    elif scheme == "udpin":
        mode = "udpin"
    elif head.count(":") == 1:
        mode, rest = "udpout", head  # HOST:PORT (--forward's form)
    else:
        raise EndpointError(f"MAVLink output {text!r}: unknown scheme {scheme!r}; expected udp:HOST:PORT "
                            "(= udpout:) or udpin:HOST:PORT")
    rest = rest.removeprefix("//")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise EndpointError(f"MAVLink output {text!r}: expected HOST:PORT after {scheme}:")
    try:
        port = int(port_text)
    except ValueError:
        raise EndpointError(f"MAVLink output {text!r}: port {port_text!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise EndpointError(f"MAVLink output {text!r}: port {port} is not within 1..65535")
    sysids: frozenset[int] | None = None
    rate: float | None = None
    for opt in options:
        name, eq, value = opt.partition("=")
        if name == "rw" and not eq:
            rw = True
        elif name == "sysids" and eq:
            sysids = _sysids(value, text)
        elif name == "rate" and eq:
            try:
                rate = float(value)
            except ValueError:
                rate = math.nan
            if not (math.isfinite(rate) and rate > 0):
                raise EndpointError(f"MAVLink output {text!r}: rate={value!r} must be a positive number [Hz]")
        else:
            raise EndpointError(f"MAVLink output {text!r}: unknown option {opt!r}; expected rw, sysids=1-5+9 or rate=HZ")
    return OutputSpec(mode, host.strip("[]"), port, rw, sysids, rate, text.strip())
