"""What ``gcs-swarm fly`` can check before discovery: do the endpoints and system ids fit the mission?

A mission of N uavs needs N vehicles. Waiting out a discovery timeout to learn that the command
line names fewer is a waste of the user's time when the mismatch is knowable at once:

* ``--sysids`` is an explicit mapping (uav i is the vehicle with the i-th system id): it must
  list exactly N distinct ids;
* ``udp://HOST:PORT`` endpoints carry one vehicle each: if every endpoint is one of those, there
  must be at least N of them. ``udpin://``, ``tcp://`` and ``serial://`` links may carry several
  vehicles (told apart by system id), so their count says nothing.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import FlightError
from ..link.endpoints import parse_endpoints

__all__ = ["check_fleet_arguments"]


def check_fleet_arguments(mission_name: str, uavs: int, connect: Sequence[str],
                          sysids: Sequence[int] | None) -> None:
    """Raise :class:`~gcs_swarm.errors.FlightError` if ``connect`` / ``sysids`` cannot give ``uavs``.

    Raises
    ------
    FlightError
        Naming the mission's uav count and what the arguments give.
    EndpointError
        An endpoint string is malformed.
    """
    if sysids is not None:
        dup = sorted({s for s in sysids if list(sysids).count(s) > 1})
        if dup:
            raise FlightError(f"--sysids lists system id{'s' if len(dup) > 1 else ''} {dup} more than once")
        if len(sysids) != uavs:
            raise FlightError(f"mission {mission_name} has {uavs} uavs but --sysids lists {len(sysids)} system "
                              f"ids ({_ids(sysids)}); give one per uav, e.g. --sysids 1-{uavs}")
    endpoints = parse_endpoints(list(connect))
    if all(ep.scheme == "udp" for ep in endpoints) and len(endpoints) < uavs:
        first = endpoints[0]
        raise FlightError(
            f"mission {mission_name} has {uavs} uavs but --connect gives {len(endpoints)} udp endpoint"
            f"{'s' if len(endpoints) > 1 else ''} (one vehicle each); give a range such as "
            f"udp://{first.host}:{first.port}-{first.port + uavs - 1}, or udpin://HOST:PORT for vehicles "
            "sharing one port")


def _ids(ids: Sequence[int]) -> str:
    shown = ", ".join(str(i) for i in ids[:8])
    return shown + (", ..." if len(ids) > 8 else "")
