"""Per-vehicle work run side by side, where one failure stops all of it.

``asyncio.gather`` raises the first failure but leaves the other awaitables running: in a
start-up that fails on one vehicle, the others would go on being armed and launched while the
ground station lands the fleet, and their retried commands (ARM, TAKEOFF, a GUIDED after the
LAND) would reach them during the landing. :func:`all_or_cancel` cancels them first; a command
whose awaiting task is cancelled is withdrawn from the vehicle's session
(:meth:`FleetVehicle.command`), so nothing it had begun is resent.

``asyncio.TaskGroup`` does the cancelling; this only gives the caller the failure itself (the
first one, with the others as notes) instead of an ``ExceptionGroup``, so that the messages the
operator reads and the ``except CommandError`` clauses stay as they were.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import Any, TypeVar

__all__ = ["all_or_cancel"]

T = TypeVar("T")


async def all_or_cancel(*aws: Awaitable[T]) -> list[T]:
    """Await ``aws`` concurrently and return their results in order; on the first failure,
    cancel the rest, wait until they have ended, and raise that failure (later ones, raised
    while the rest were cancelled, are attached to it as notes)."""
    tasks: list[asyncio.Task[T]] = []
    try:
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(_coro(a)) for a in aws]
    except BaseExceptionGroup as group:
        first, *rest = _leaves(group)
        for other in rest:
            first.add_note(f"also: {type(other).__name__}: {other}")
        raise first from None
    return [t.result() for t in tasks]


async def _coro(aw: Awaitable[T]) -> T:
    return await aw


def _leaves(group: BaseExceptionGroup[Any]) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out
