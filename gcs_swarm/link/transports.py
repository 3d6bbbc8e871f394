"""Links: thin asyncio transports that only move bytes, and the one an endpoint opens.

Every link has the same small interface (:class:`~.interface.Link`); the transports are UDP
(:mod:`.udp`: :class:`UdpLink`, :class:`UdpInLink`), byte streams (:mod:`.stream`:
:class:`TcpLink`, :class:`SerialLink`) and the fault wrapper (:mod:`.lossy`:
:class:`LossyLink`). :func:`open_link` builds the unopened link for a parsed endpoint.
"""

from __future__ import annotations

from ..errors import LinkError
from .endpoints import Endpoint
from .interface import Link
from .lossy import LossyLink
from .stream import SerialLink, TcpLink
from .udp import UdpInLink, UdpLink

__all__ = ["Link", "LossyLink", "SerialLink", "TcpLink", "UdpInLink", "UdpLink", "open_link"]


def open_link(endpoint: Endpoint) -> Link:
    """The (unopened) :class:`Link` for an endpoint."""
    if endpoint.scheme == "udp":
        return UdpLink(endpoint.host, endpoint.port, name=str(endpoint))
    if endpoint.scheme == "udpin":
        return UdpInLink(endpoint.host, endpoint.port, name=str(endpoint))
    if endpoint.scheme == "tcp":
        return TcpLink(endpoint.host, endpoint.port, name=str(endpoint))
    if endpoint.scheme == "serial":
        return SerialLink(endpoint.device, endpoint.baud, name=str(endpoint))
    raise LinkError(f"{endpoint}: no transport for scheme {endpoint.scheme!r}")
