"""The asyncio side of the MQTT bridge: one aiomqtt client, reconnected with backoff.

The control loop only calls the synchronous ``publish_*`` methods, which put data in an
:class:`~gcs_swarm.mqtt.outbox.Outbox` and return at once; a sender task empties the outbox
into the broker when it can. Commands arrive on a receiver task, are validated there, and wait
in a queue for the ground station (:meth:`MqttBridge.commands` or :meth:`MqttBridge.poll_commands`).
The broker going away costs the loop nothing: the bridge reconnects, re-subscribes and
re-publishes its retained status on its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import aiomqtt

from ..clock import loop_s, monotonic_s, wall_s
from ..errors import MqttBridgeError
from .commands import CommandBook, CommandRejected, SwarmCommand, ack_payload, parse_command
from .config import MqttConfig
from .outbox import Outbox, Outgoing, RateLimiter
from .payloads import (
    EventKind,
    SwarmState,
    VehicleTelemetry,
    event_payload,
    status_payload,
    swarm_payload,
)

__all__ = ["BridgeStats", "MqttBridge"]

log = logging.getLogger("gcs_swarm.mqtt")

_CLOSED = object()
_CHUNK = 16  # messages handed to paho per event-loop pass (see _send_loop)


@dataclass
class BridgeStats:
    """Live counters of one :class:`MqttBridge` (read them any time; ``as_dict()`` for a copy).

    Attributes
    ----------
    published : int
        Messages the broker took (QoS 0 written to the socket, QoS 1 acknowledged).
    telemetry_snapshots : int
        Fleet snapshots accepted by ``publish_vehicle_telemetry`` (after rate limiting).
    dropped_telemetry : int
        Telemetry messages dropped: oldest ones past the queue limit, older snapshots while
        disconnected, or lost in flight when the connection broke.
    dropped_reliable : int
        Events/acks dropped because the reliable queue overflowed (should stay 0).
    events : int
        Events queued.
    commands_received, commands_rejected, commands_duplicate : int
        Command messages seen; refused with an error ack; repeats of a known id not run again.
    connects : int
        Successful connections (the first one included).
    reconnects : int
        Successful connections after the first.
    connected : bool
    last_error : str or None
        Why the last connection attempt failed or the last connection ended.
    queued : int
        Messages waiting in the outbox (updated on each publish call and send).
    """

    published: int = 0
    telemetry_snapshots: int = 0
    dropped_telemetry: int = 0
    dropped_reliable: int = 0
    events: int = 0
    commands_received: int = 0
    commands_rejected: int = 0
    commands_duplicate: int = 0
    connects: int = 0
    reconnects: int = 0
    connected: bool = False
    last_error: str | None = None
    queued: int = 0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class MqttBridge:
    """Publishes the swarm to MQTT and takes commands from it, without ever blocking the caller.

    Parameters
    ----------
    config : MqttConfig
        Broker, credentials, TLS, topic prefix, rates and queue sizes.
    clock : callable() -> float, optional
        Monotonic clock [s] for rate limiting and command de-duplication (default
        ``gcs_swarm.clock.monotonic_s``; pass the simulator's clock to follow its speed-up).
    wall_clock : callable() -> float, optional
        Wall-clock time [s since the epoch] written into payloads (default ``gcs_swarm.clock.wall_s``).

    Examples
    --------
    ::

        async with MqttBridge(cfg) as bridge:
            while flying:                                  # the control loop, 20-50 Hz
                bridge.publish_vehicle_telemetry(VehicleTelemetry.from_fleet_state(fleet.state()))
                bridge.publish_swarm_state(SwarmState(stage, progress, err, dmin, t_s=t))
                for cmd in bridge.poll_commands():         # never waits
                    ...                                     # act on it, then:
                    bridge.ack(cmd, ok=True, result={"stage": stage})

    Entering the context starts the connection task and returns at once, connected or not; use
    :meth:`wait_connected` to require a broker before flying. Leaving it flushes events and
    acks for up to ``close_timeout_s``, publishes the retained ``offline`` status and
    disconnects.
    """

    def __init__(self, config: MqttConfig, *, clock: Callable[[], float] = monotonic_s,
                 wall_clock: Callable[[], float] = wall_s) -> None:
        self.config = config
        self.topics = config.topics
        self._clock = clock
        self._wall = wall_clock
        self.stats = BridgeStats()
        self._outbox = Outbox(config.telemetry_queue, config.reliable_queue, self.topics.telemetry)
        self._telemetry_rate = RateLimiter(config.telemetry_rate_hz)
        self._swarm_rate = RateLimiter(config.telemetry_rate_hz)
        self._book = CommandBook()
        self._commands: asyncio.Queue[Any] = asyncio.Queue()
        self._wakeup = asyncio.Event()
        self._connected = asyncio.Event()
        self._client: aiomqtt.Client | None = None
        self._inflight_reliable = 0
        self._event_seq = 0
        self._task: asyncio.Task[None] | None = None
        self._closed = False

    # -- lifetime -----------------------------------------------------------------------------

    async def __aenter__(self) -> MqttBridge:
        if self._task is not None:
            raise RuntimeError("MqttBridge is not reusable: make a new one")
        self._task = asyncio.create_task(self._run(), name=f"mqtt-bridge {self.config.url}")
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Flush events and acks (up to ``close_timeout_s``), publish ``offline``, disconnect."""
        if self._closed:
            return
        self._closed = True
        deadline = loop_s() + self.config.close_timeout_s
        client = self._client
        if client is not None:
            while ((self._outbox.reliable_pending or self._inflight_reliable)
                   and self._client is client and loop_s() < deadline):
                await asyncio.sleep(0.005)
            if self._client is client:
                payload = status_payload("offline", time_s=self._wall(), swarm=self.config.swarm_name,
                                         client_id=self.config.client_id, reason="shutdown")
                try:
                    await asyncio.wait_for(
                        client.publish(self.topics.status, payload, qos=1, retain=True),
                        max(0.05, deadline - loop_s()))
                except (aiomqtt.MqttError, TimeoutError) as e:
                    log.warning("MQTT %s: could not publish offline status on exit: %s", self.config.url, e)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        while (msg := self._outbox.pop()) is not None:
            if msg.done is not None and not msg.done.done():
                msg.done.cancel()
        self._commands.put_nowait(_CLOSED)

    async def wait_connected(self, timeout_s: float) -> None:
        """Wait until the bridge is connected; raise :class:`MqttBridgeError` after ``timeout_s``."""
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_s)
        except TimeoutError:
            raise MqttBridgeError(f"MQTT broker {self.config.url} not reached in {timeout_s:g} s: "
                                  f"{self.stats.last_error or 'no answer'}") from None

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    # -- the control loop's side (synchronous, never waits) ---------------------------------

    def publish_vehicle_telemetry(self, snapshot: VehicleTelemetry, *, force: bool = False) -> bool:
        """Queue the fleet's telemetry if ``telemetry_rate_hz`` says it is due.

        Returns at once. When due, the snapshot's arrays are checked and copied (so the caller
        may reuse its buffers); one message per vehicle is made later, when sent.

        Parameters
        ----------
        snapshot : VehicleTelemetry
        force : bool
            Publish now regardless of the rate limit (the schedule is not moved).

        Returns
        -------
        bool
            True if the snapshot was queued, False if it was not due (or the bridge is closed).

        Raises
        ------
        ValueError
            A snapshot array has the wrong shape (checked only when due).
        """
        if self._closed or not (force or self._telemetry_rate.due(self._clock())):
            return False
        batch = snapshot.freeze()
        batch.time_s = self._wall()
        if not self._connected.is_set():
            # While the broker is away only the newest snapshot is worth sending.
            self._outbox.clear_telemetry()
        self._outbox.put_telemetry(batch)
        self.stats.telemetry_snapshots += 1
        self._kick()
        return True

    def publish_swarm_state(self, state: SwarmState, *, force: bool = False) -> bool:
        """Queue the swarm state on ``<prefix>swarm`` if due (same rate as telemetry); returns at once."""
        if self._closed or not (force or self._swarm_rate.due(self._clock())):
            return False
        payload = swarm_payload(state, time_s=self._wall())
        self._outbox.put_telemetry(Outgoing(self.topics.swarm, payload))
        self._kick()
        return True

    def publish_event(self, kind: str | EventKind, /, **fields: Any) -> asyncio.Future[None]:
        """Queue an event on ``<prefix>event`` (QoS 1; never dropped to make room for telemetry).

        Parameters
        ----------
        kind : str or EventKind
            ``stage_start``, ``stage_end``, ``vehicle_lost``, ``vehicle_rejoined``,
            ``failsafe``, ``mission_end``, ... (see :class:`EventKind`).
        **fields
            Event details (``stage=2``, ``uav=7``, ``reason="link timeout"``); numpy values and
            arrays are converted.

        Returns
        -------
        asyncio.Future
            Done once the broker acknowledged the event. Awaiting it is optional (and waits
            for the broker); the call itself returns at once.

        Raises
        ------
        ValueError, TypeError
            Unknown kind, a reserved field name, or a value that cannot be JSON.
        """
        payload = event_payload(kind, fields, time_s=self._wall(), seq=self._event_seq)
        self._event_seq += 1
        self.stats.events += 1
        return self._put_reliable(self.topics.event, payload)

    def poll_commands(self) -> list[SwarmCommand]:
        """Every command received and not yet taken (never waits; for the loop's tick)."""
        out: list[SwarmCommand] = []
        while True:
            try:
                item = self._commands.get_nowait()
            except asyncio.QueueEmpty:
                return out
            if item is _CLOSED:
                self._commands.put_nowait(_CLOSED)
                return out
            out.append(item)

    async def commands(self) -> AsyncIterator[SwarmCommand]:
        """Validated commands as they arrive; ends when the bridge closes.

        Malformed, unknown, unauthorised-by-id (reused id) and repeated commands never appear
        here: the bridge answers the bad ones itself with an error ack.
        """
        while True:
            item = await self._commands.get()
            if item is _CLOSED:
                self._commands.put_nowait(_CLOSED)
                return
            yield item

    def ack(self, cmd: SwarmCommand, *, ok: bool = True, result: Mapping[str, Any] | None = None,
            error: str | None = None) -> asyncio.Future[None]:
        """Answer ``cmd`` on ``<prefix>cmd/ack`` (QoS 1). Returns at once.

        Parameters
        ----------
        cmd : SwarmCommand
            The command being answered (its id is echoed).
        ok : bool
            Whether it was carried out.
        result : mapping, optional
            Details when ok (``{"stage": 3}``).
        error : str, optional
            Required when not ok: what went wrong, for the operator.

        Returns
        -------
        asyncio.Future
            Done once the broker acknowledged the ack; may be awaited (``await bridge.ack(...)``)
            but need not be.
        """
        if ok and error is not None:
            raise ValueError("ack: error= is only for ok=False")
        if not ok and not error:
            raise ValueError("ack: ok=False needs error='what went wrong'")
        payload = ack_payload(cmd.id, cmd.command.value, ok=ok, result=result, error=error,
                              time_s=self._wall())
        self._book.answered(cmd.id, payload)
        return self._put_reliable(self.topics.cmd_ack, payload)

    # -- internals ----------------------------------------------------------------------------

    def _kick(self) -> None:
        self.stats.queued = len(self._outbox)
        self.stats.dropped_telemetry = self._outbox.dropped_telemetry
        self._wakeup.set()

    def _put_reliable(self, topic: str, payload: bytes) -> asyncio.Future[None]:
        done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        if self._closed:
            done.cancel()
            return done
        self._outbox.put_reliable(Outgoing(topic, payload, qos=1, done=done))
        self.stats.dropped_reliable = self._outbox.dropped_reliable
        self._kick()
        return done

    def _on_command(self, payload: bytes) -> None:
        now = self._clock()
        self.stats.commands_received += 1
        try:
            cmd = parse_command(payload, received_s=now)
            verdict = self._book.check(cmd.id, bytes(payload), now)
            if verdict == "new" and self._commands.qsize() >= self.config.command_queue:
                self._book.forget(cmd.id)
                raise CommandRejected(f"ground station busy: {self._commands.qsize()} commands not "
                                      "yet taken; try again", id=cmd.id, command=cmd.command.value)
        except CommandRejected as e:
            self.stats.commands_rejected += 1
            log.info("MQTT command refused: %s", e)
            self._put_reliable(self.topics.cmd_ack, ack_payload(e.id, e.command, ok=False, error=str(e),
                                                               time_s=self._wall()))
            return
        if verdict == "new":
            self._commands.put_nowait(cmd)
            return
        self.stats.commands_duplicate += 1
        if isinstance(verdict, bytes):
            self._put_reliable(self.topics.cmd_ack, verdict)

    def _client_for(self) -> aiomqtt.Client:
        cfg = self.config
        will = aiomqtt.Will(self.topics.status,
                            status_payload("offline", time_s=self._wall(), swarm=cfg.swarm_name,
                                           client_id=cfg.client_id, reason="connection lost"),
                            qos=1, retain=True)
        client = aiomqtt.Client(
            cfg.host, cfg.port, username=cfg.username,
            password=cfg.password.get_secret_value() if cfg.password is not None else None,
            identifier=cfg.client_id, will=will, keepalive=cfg.keepalive_s, clean_session=True,
            tls_context=cfg.ssl_context(), logger=log)
        # A chunk of concurrent publishes is normal here, not a sign of trouble.
        client.pending_calls_threshold = 2 * _CHUNK
        return client

    async def _run(self) -> None:
        cfg = self.config
        delay = cfg.reconnect_min_s
        while True:
            try:
                async with self._client_for() as client:
                    delay = cfg.reconnect_min_s
                    await client.subscribe(self.topics.cmd, qos=1)
                    await client.publish(self.topics.status, status_payload(
                        "online", time_s=self._wall(), swarm=cfg.swarm_name, client_id=cfg.client_id),
                        qos=1, retain=True)
                    self._client = client
                    self.stats.connects += 1
                    self.stats.reconnects = self.stats.connects - 1
                    self.stats.connected = True
                    self._connected.set()
                    log.info("MQTT connected to %s as %s (prefix %r)", cfg.url, cfg.client_id,
                             self.topics.prefix)
                    async with asyncio.TaskGroup() as tg:
                        tg.create_task(self._send_loop(client), name="mqtt-send")
                        tg.create_task(self._receive_loop(client), name="mqtt-receive")
            except Exception as e:  # a broken connection, or a bug: never let it reach the flight
                leaf: BaseException = e
                while isinstance(leaf, BaseExceptionGroup):
                    leaf = leaf.exceptions[0]
                self.stats.last_error = f"{type(leaf).__name__}: {leaf}"
                if isinstance(leaf, aiomqtt.MqttError):
                    log.warning("MQTT %s: %s; retrying in %.1f s", cfg.url, leaf, delay)
                else:
                    log.error("MQTT %s: bridge error; retrying in %.1f s", cfg.url, delay, exc_info=leaf)
            finally:
                self._client = None
                self._connected.clear()
                self.stats.connected = False
                self._inflight_reliable = 0
            await asyncio.sleep(delay * random.uniform(0.8, 1.2))
            delay = min(delay * 2.0, cfg.reconnect_max_s)

    async def _send_loop(self, client: aiomqtt.Client) -> None:
        outbox = self._outbox
        stats = self.stats
        while True:
            chunk: list[Outgoing] = []
            while len(chunk) < _CHUNK and (msg := outbox.pop()) is not None:
                chunk.append(msg)
            if not chunk:
                stats.queued = 0
                self._wakeup.clear()
                await self._wakeup.wait()
                continue
            # Publishing a chunk concurrently lets paho write it in one event-loop pass instead
            # of one pass per message (~1.5x the throughput at 1,000 vehicles). Each publish
            # queues its packet before its first await, so the broker sees the chunk in order.
            # Small chunks keep each synchronous stretch short (~1-2 ms) for the control loop
            # and bound what sits in paho's own, unbounded, buffer.
            reliable = sum(1 for m in chunk if m.qos)
            self._inflight_reliable += reliable
            try:
                results = await asyncio.gather(
                    *(client.publish(m.topic, m.payload, qos=m.qos, retain=m.retain) for m in chunk),
                    return_exceptions=True)
            finally:
                self._inflight_reliable -= reliable
            failed: BaseException | None = None
            for m, r in zip(chunk, results, strict=True):
                if isinstance(r, BaseException):
                    failed = failed or r
                    if not m.qos:
                        outbox.dropped_telemetry += 1
                    continue
                stats.published += 1
                if m.done is not None and not m.done.done():
                    m.done.set_result(None)
            if failed is not None:
                for m, r in reversed(list(zip(chunk, results, strict=True))):
                    if isinstance(r, BaseException) and m.qos:
                        outbox.retry_reliable(m)  # at least once: first out after reconnecting
                stats.dropped_telemetry = outbox.dropped_telemetry
                raise failed
            stats.queued = len(outbox)
            stats.dropped_telemetry = outbox.dropped_telemetry

    async def _receive_loop(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            if message.topic.matches(self.topics.cmd):
                payload = message.payload
                if isinstance(payload, str):
                    payload = payload.encode()
                elif not isinstance(payload, bytes | bytearray):
                    payload = b"" if payload is None else str(payload).encode()
                self._on_command(bytes(payload))
