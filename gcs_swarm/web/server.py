"""The web view: an aiohttp server on the ground station's own event loop.

    async with LiveView(WebConfig(port=8765)) as view:
        view.bind(runner)          # after the MQTT link's bind, if any: the hooks are chained
        print(view.url)            # http://127.0.0.1:8765/?token=...
        await runner.run()

    async with ReplayView("logs/quick_demo", WebConfig(port=8765)) as view:
        ...                        # serves the recorded flight until the context ends

Cost bound: the runner's per-tick hook makes at most ``rate_hz`` frames a second (one JSON text
shared by every page) and puts it in each page's *latest-value slot*; a sender task per page
writes the slot to its socket. A page that reads slower than frames come loses frames (the
slot is overwritten, ``dropped_frames`` counts them), never ticks: nothing in the hook waits.
Events and acks go through a bounded per-page queue and are not dropped while it has room.

Safety: commands need the token printed at start, given as ``?token=`` on the page's URL
(which hands it to the websocket); without it a page only watches. The websocket refuses an
``Origin`` other than the page's own (another web site's script in the operator's browser
cannot drive the swarm), messages over 64 KiB close the connection (code 1009), and a page
sending more than :data:`MESSAGES_PER_S` messages a second has the excess dropped with an
error. A command is validated and answered exactly as one from MQTT
(:func:`gcs_swarm.mqtt.parse_command`, :class:`gcs_swarm.live.operator.CommandExecutor`,
:func:`gcs_swarm.mqtt.ack_payload`). Nothing listens beyond 127.0.0.1 unless a host is given.

Over 500 lines because the live and the replay view share one aiohttp application, its
security checks (token, Origin, Host, message size and rate) and the per-page sender.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hmac
import json
import logging
import math
import secrets
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from aiohttp import WSMsgType, web

from ..clock import monotonic_s, wall_s
from ..errors import GcsSwarmError
from ..flightlog import SUMMARY_JSON, flight_grid, read_flight, read_plan, summarize_grid
from ..live.events import EventInbox
from ..live.loop_stats import LiveSnapshot
from ..live.operator import CommandExecutor, StageEnds, public_events
from ..live.runner import MissionRunner
from ..mqtt.commands import (
    MAX_COMMAND_BYTES,
    CommandBook,
    CommandRejected,
    SwarmCommand,
    ack_payload,
    parse_command,
)
from ..mqtt.payloads import event_payload
from .mapscene import live_origin, map_fields, replay_origin
from .scene import frame_message, live_scene, phase_message, replay_data, worst_pair
from .tiles import add_map_routes, open_tiles

__all__ = ["DEFAULT_PORT", "MESSAGES_PER_S", "LiveView", "ReplayView", "WebConfig", "WebError", "parse_listen"]

log = logging.getLogger("gcs_swarm.web")

DEFAULT_PORT = 8765
MAX_FRAME_RATE_HZ = 10.0
#: Messages a page may send per second (burst: twice that); the excess is dropped.
MESSAGES_PER_S = 10.0
_HISTORY = 200  # events a page that connects late is sent
_QUEUE = 1000  # events and acks waiting for one page at most
_IDLE_PERIOD_S = 0.1
_IDLE_AFTER_S = 0.3
_PAIR_PERIOD_S = 0.5  # how often the closest pair is looked for (its distance: every frame)


class WebError(GcsSwarmError, ValueError):
    """A bad ``--web`` value or a web view that cannot start (the port is taken...)."""


def parse_listen(text: str, *, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); ``[::1]:8765`` for IPv6. Raises WebError."""
    s = text.strip()
    host, sep, port_s = s.rpartition(":")
    if not sep:
        host, port_s = "", s
    host = host.strip("[]") or default_host
    try:
        port = int(port_s)
    except ValueError:
        raise WebError(f"--web: expected [HOST:]PORT, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise WebError(f"--web: port must be within 0..65535, got {port}")
    return host, port


@dataclass
class WebConfig:
    """Where and how the web view serves.

    Attributes
    ----------
    host : str
        Address to listen on (default 127.0.0.1: this machine only).
    port : int
        TCP port (0: any free one; :attr:`LiveView.port` tells which).
    rate_hz : float
        Frames a second at most sent to each page (at most 10).
    token : str or None
        The operator token (default: a new random one per run).
    stale_s : float
        Link age [s] past which a vehicle not flying is drawn as lost.
    tiles : str or None
        The map's tiles (:func:`gcs_swarm.web.tiles.open_tiles`: a URL template, an .mbtiles or .pmtiles file).
    """

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    rate_hz: float = MAX_FRAME_RATE_HZ
    token: str | None = None
    stale_s: float = 1.0
    tiles: str | None = None

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= MAX_FRAME_RATE_HZ:
            raise WebError(f"web rate_hz must be within (0, {MAX_FRAME_RATE_HZ:g}], got {self.rate_hz}")
        if self.token is None:
            self.token = secrets.token_hex(24)


@dataclass
class ClientStats:
    frames_sent: int = 0
    dropped_frames: int = 0
    dropped_messages: int = 0
    refused_commands: int = 0


class _Client:
    """One page: its latest-value frame slot, its queue of events and acks, its flood limit."""

    def __init__(self, ws: web.WebSocketResponse, operator: bool, now_s: float) -> None:
        self.ws = ws
        self.operator = operator
        self.frame: str | None = None
        self.reliable: deque[str] = deque(maxlen=_QUEUE)
        self.wake = asyncio.Event()
        self.stats = ClientStats()
        self._tokens = 2 * MESSAGES_PER_S
        self._refill_s = now_s
        self._warned_s = -math.inf

    def offer(self, frame: str) -> None:
        if self.frame is not None:
            self.stats.dropped_frames += 1
        self.frame = frame
        self.wake.set()

    def push(self, text: str) -> None:
        self.reliable.append(text)
        self.wake.set()

    def allow(self, now_s: float) -> bool:
        """Token bucket: ``MESSAGES_PER_S`` a second, bursts of twice that."""
        self._tokens = min(2 * MESSAGES_PER_S, self._tokens + (now_s - self._refill_s) * MESSAGES_PER_S)
        self._refill_s = now_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.stats.dropped_messages += 1
        if now_s - self._warned_s >= 1.0:  # one error a second, not one per dropped message
            self._warned_s = now_s
            self.push(_error(f"too many messages (at most {MESSAGES_PER_S:g} a second): dropped"))
        return False

    async def send_loop(self) -> None:
        ws = self.ws
        with contextlib.suppress(ConnectionError, asyncio.CancelledError, RuntimeError):
            while not ws.closed:
                await self.wake.wait()
                self.wake.clear()
                while self.reliable:
                    await ws.send_str(self.reliable.popleft())
                frame, self.frame = self.frame, None
                if frame is not None:
                    await ws.send_str(frame)
                    self.stats.frames_sent += 1


def _error(text: str) -> str:
    return json.dumps({"type": "error", "error": text})


def _static(name: str) -> str:
    return resources.files("gcs_swarm.web").joinpath("static", name).read_text(encoding="utf-8")


class _Server:
    """The aiohttp application, site and pages common to the live and the replay view."""

    mode = "live"

    def __init__(self, config: WebConfig | None = None, *, clock: Callable[[], float] = monotonic_s) -> None:
        self.config = config or WebConfig()
        self.clients: set[_Client] = set()
        self.problems: deque[str] = deque(maxlen=100)
        self._clock = clock
        self._runner_web: web.AppRunner | None = None
        self.port: int = self.config.port
        self._index = _static("index.html").replace("{{MODE}}", self.mode)
        self._app_js = _static("app.js")
        self.tiles = open_tiles(self.config.tiles)  # a bad --tiles fails here, before anything flies

    @property
    def token(self) -> str:
        assert self.config.token is not None
        return self.config.token

    @property
    def url(self) -> str:
        """The page's address (with the operator token for a live view)."""
        host = self.config.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.mode == "live" else "")

    def _routes(self, app: web.Application) -> None:
        app.router.add_get("/", self._page)
        app.router.add_get("/app.js", self._js)
        add_map_routes(app, self.tiles)  # Leaflet, the map script, the tiles of a file

    async def __aenter__(self) -> Any:
        app = web.Application(client_max_size=MAX_COMMAND_BYTES)
        self._routes(app)
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, self.config.host, self.config.port, reuse_address=True)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise WebError(f"web view: cannot listen on {self.config.host}:{self.config.port}: {exc.strerror or exc}") from None
        self._runner_web = runner
        server = site._server
        sockets = getattr(server, "sockets", None) or []
        if sockets:
            self.port = int(sockets[0].getsockname()[1])
        return self

    async def __aexit__(self, *exc: Any) -> None:
        for c in list(self.clients):
            with contextlib.suppress(Exception):
                await c.ws.close()
        if self._runner_web is not None:
            await self._runner_web.cleanup()
            self._runner_web = None

    async def _page(self, request: web.Request) -> web.Response:
        return web.Response(text=self._index, content_type="text/html",
                            headers={"Cache-Control": "no-store", "X-Frame-Options": "DENY",
                                     "Referrer-Policy": "no-referrer"})

    async def _js(self, request: web.Request) -> web.Response:
        return web.Response(text=self._app_js, content_type="application/javascript",
                            headers={"Cache-Control": "no-store"})

    def _origin_ok(self, request: web.Request) -> bool:
        """No Origin (not a browser), or the page's own: ``http://<Host>`` with a Host that
        names this server (a DNS-rebinding page has its own name in Host and Origin alike)."""
        origin = request.headers.get("Origin")
        if origin is None:
            return True
        host = request.host
        if origin != f"http://{host}":
            return False
        name = host.rsplit(":", 1)[0].strip("[]") if not host.endswith("]") else host.strip("[]")
        bound = self.config.host
        if bound in ("0.0.0.0", "::", ""):
            return True
        return name in {bound, "127.0.0.1", "localhost", "::1"}

    def _problem(self, what: str, exc: BaseException) -> None:
        msg = f"{what}: {type(exc).__name__}: {exc}"
        if not self.problems or self.problems[-1] != msg:
            log.warning("web view: %s", msg)
        self.problems.append(msg)


class LiveView(_Server):
    """The live page of a :class:`MissionRunner` (see the module docstring).

    Attributes
    ----------
    runner : MissionRunner or None
    problems : deque of str
        The last 100 things that went wrong in the hook (also logged); the flight goes on.
    frames_made : int
        Frames made (once for every page) since the start.
    """

    mode = "live"

    def __init__(self, config: WebConfig | None = None, *, clock: Callable[[], float] = monotonic_s) -> None:
        super().__init__(config, clock=clock)
        self.runner: MissionRunner | None = None
        self.frames_made = 0
        self._book = CommandBook()
        self._commands: CommandExecutor | None = None
        self._stage_ends = StageEnds()
        self._inbox = EventInbox()
        self._seq = 0
        self._history: deque[str] = deque(maxlen=_HISTORY)
        self._scene: dict[str, Any] | None = None
        self._scene_of: Any = None
        self._scene_n = -1
        self._scene_origin: list[float] | None = None
        self._last_frame_s = -math.inf
        self._last_tick_s = -math.inf
        self._last_snap: LiveSnapshot | None = None
        self._pair: tuple[int, int] | None = None
        self._pair_s = -math.inf
        self._idle_task: asyncio.Task[None] | None = None

    def _routes(self, app: web.Application) -> None:
        super()._routes(app)
        app.router.add_get("/ws", self._ws)

    async def __aenter__(self) -> LiveView:
        await super().__aenter__()
        self._commands = CommandExecutor(problem=self._problem, pool=False)
        self._idle_task = asyncio.create_task(self._idle(), name="web-view idle")
        return self

    async def __aexit__(self, *exc: Any) -> None:
        task, self._idle_task = self._idle_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self._commands is not None:
            await self._commands.drain()
        if self.runner is not None:
            with contextlib.suppress(Exception):
                self._service(self.runner, None)  # the last events (mission_end, landed)
            for c in list(self.clients):  # give them a moment to leave
                for _ in range(20):
                    if not c.reliable or c.ws.closed:
                        break
                    await asyncio.sleep(0.01)
        if self._commands is not None:
            self._commands.shutdown()
        await super().__aexit__(*exc)

    def bind(self, runner: MissionRunner) -> None:
        """Show and command ``runner``; its ``on_tick`` hook (the MQTT link's) still runs first."""
        self.runner = runner
        before = runner.on_tick
        if before is None:
            runner.on_tick = self._on_tick
            return

        def both(r: MissionRunner) -> None:
            before(r)
            self._on_tick(r)
        runner.on_tick = both

    # -- the hook and the idle task -------------------------------------------------------------

    def _on_tick(self, runner: MissionRunner) -> None:
        self._last_tick_s = self._clock()
        self._service(runner, runner.snapshot())

    async def _idle(self) -> None:
        while True:
            await asyncio.sleep(_IDLE_PERIOD_S)
            runner = self.runner
            if runner is not None and self._clock() - self._last_tick_s > _IDLE_AFTER_S:
                try:
                    self._service(runner, self._idle_snapshot(runner))
                except Exception as exc:
                    self._problem("idle frame", exc)

    def _idle_snapshot(self, runner: MissionRunner) -> LiveSnapshot | None:
        """Outside the setpoint loop (climb, landing): the last snapshot moved to where the fleet is."""
        last = self._last_snap
        fleet = runner.fleet
        if last is None or fleet is None or runner.phase in ("done", "failed"):
            return None
        st = fleet.state()
        offset = last.fleet_state.pos_ned_m[0] - last.pos_ned_m[0]
        return dataclasses.replace(last, phase=runner.phase, pos_ned_m=st.pos_ned_m - offset,
                                   vel_ned_mps=st.vel_ned_mps, fleet_state=st, target_ned_m=None,
                                   group_err_m=[], stage=-1, stage_name="", stage_progress=math.nan,
                                   closest_pair=True)

    def _service(self, runner: MissionRunner, snap: LiveSnapshot | None) -> None:
        try:
            self._events(runner, snap)
        except Exception as exc:
            self._problem("events not sent", exc)
        if snap is not None and snap.phase != "idle":
            self._last_snap = snap if snap.fleet_state is not None else self._last_snap
        if not self.clients:
            return
        now = self._clock()
        if now - self._last_frame_s < 1.0 / self.config.rate_hz:
            return
        self._last_frame_s = now
        try:
            self._check_scene(runner)
            if snap is None:
                text = phase_message(runner.phase)
            else:
                if now - self._pair_s >= _PAIR_PERIOD_S or self._pair is None:
                    shared = snap.closest_pair  # the kernel's, found with the separation
                    if isinstance(shared, tuple):
                        self._pair = (int(shared[0]), int(shared[1]))
                    elif shared is None:  # fewer than two flying
                        self._pair = None
                    else:  # not known this tick: look
                        found = worst_pair(np.asarray(snap.pos_ned_m), np.asarray(snap.flying, dtype=bool))
                        self._pair = None if found is None else (found[1], found[2])
                    self._pair_s = now
                text = frame_message(snap, stale_s=self.config.stale_s, pair=self._pair)
        except Exception as exc:
            self._problem("frame not made", exc)
            return
        self.frames_made += 1
        for c in self.clients:
            c.offer(text)

    def _events(self, runner: MissionRunner, snap: LiveSnapshot | None) -> None:
        new = self._inbox.drain(runner.bus)  # a subscriber of the runner's bus, as MQTT is
        # a stage's end before what the tick that ended it brought (the next stage's start)
        out = self._stage_ends.update(runner, snap) if snap is not None and snap.phase == "mission" else []
        out += public_events(new)
        for kind, t_s, fields in out:
            try:
                body = event_payload(kind, {"t_s": t_s, **fields}, time_s=wall_s(), seq=self._seq)
            except (TypeError, ValueError):
                body = event_payload(kind, {"t_s": t_s, **{k: str(v) for k, v in fields.items()}},
                                     time_s=wall_s(), seq=self._seq)
            self._seq += 1
            text = '{"type":"event","event":' + body.decode() + "}"
            self._history.append(text)
            for c in self.clients:
                c.push(text)

    def _check_scene(self, runner: MissionRunner) -> None:
        n, origin = len(runner.vehicles), live_origin(runner)  # the origin: known once the fleet is
        if runner.mission is self._scene_of and (n, origin) == (self._scene_n, self._scene_origin):
            return
        sysid = [int(v.sysid) for v in runner.vehicles] if n == runner.mission.layout.size else None
        self._scene = live_scene(runner.mission, sysid=sysid) | map_fields(runner.mission, origin, self.tiles)
        self._scene_of, self._scene_n, self._scene_origin = runner.mission, n, origin
        for c in self.clients:
            c.push(self._scene_text(c))

    def _scene_text(self, client: _Client) -> str:
        assert self._scene is not None
        return json.dumps(self._scene | {"operator": client.operator}, separators=(",", ":"))

    # -- the websocket --------------------------------------------------------------------------

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self._origin_ok(request):
            raise web.HTTPForbidden(text=f"websocket: origin {request.headers.get('Origin')!r} not allowed")
        given = request.query.get("token", "")
        operator = bool(given) and hmac.compare_digest(given.encode(), self.token.encode())
        ws = web.WebSocketResponse(max_msg_size=MAX_COMMAND_BYTES, heartbeat=30.0)
        await ws.prepare(request)
        client = _Client(ws, operator, self._clock())
        if self.runner is not None:
            try:
                self._check_scene(self.runner)
            except Exception as exc:
                self._problem("scene not made", exc)
        if self._scene is not None:
            client.push(self._scene_text(client))
        for text in self._history:
            client.push(text)
        if given and not operator:
            client.push(_error("wrong token: this page is read-only"))
        self.clients.add(client)
        self._last_frame_s = -math.inf  # a frame at the next tick, not up to 1/rate later
        sender = asyncio.create_task(client.send_loop(), name="web-view sender")
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._on_message(client, msg.data)
                elif msg.type == WSMsgType.BINARY:
                    if client.allow(self._clock()):
                        client.push(_error("binary messages are not accepted (send a JSON command)"))
                elif msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.discard(client)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
        return ws

    def _ack(self, client: _Client, cmd: SwarmCommand | None, *, id: str | None, command: str | None,
             result: dict[str, Any] | None = None, error: str | None = None) -> bytes:
        body = ack_payload(id, command, ok=error is None, time_s=wall_s(), result=result, error=error)
        client.push('{"type":"ack","ack":' + body.decode() + "}")
        return body

    def _on_message(self, client: _Client, text: str) -> None:
        now = self._clock()
        if not client.allow(now):
            return
        payload = text.encode("utf-8", errors="surrogateescape")
        try:
            cmd = parse_command(payload, received_s=now)
            if not client.operator:
                client.stats.refused_commands += 1
                raise CommandRejected("read-only: commands need the operator token the ground station "
                                      "printed at start (open the page's URL with ?token=...)",
                                      id=cmd.id, command=cmd.command.value)
            if self.runner is None:
                raise CommandRejected("no flight to command", id=cmd.id, command=cmd.command.value)
            verdict = self._book.check(cmd.id, payload, now)
        except CommandRejected as e:
            self._ack(client, None, id=e.id, command=e.command, error=str(e))
            return
        if isinstance(verdict, bytes):
            client.push('{"type":"ack","ack":' + verdict.decode() + "}")
            return
        if verdict == "pending":
            return
        assert self._commands is not None

        def answer(c: SwarmCommand, *, result: dict[str, Any] | None = None, error: str | None = None) -> None:
            body = self._ack(client, c, id=c.id, command=c.command.value, result=result, error=error)
            self._book.answered(c.id, body)
        self._commands.execute(self.runner, cmd, answer)


class ReplayView(_Server):
    """The page on a recorded flight (``flight.csv``, ``plan.json``, ``summary.json``).

    Raises
    ------
    FlightLogError
        When the log cannot be read (naming the file, line and column).
    """

    mode = "replay"

    def __init__(self, log_dir: str | Path, config: WebConfig | None = None) -> None:
        super().__init__(config)
        self.log_dir = Path(log_dir)
        plan = read_plan(self.log_dir)
        rows = read_flight(self.log_dir, plan=plan)
        grid = flight_grid(rows, plan, path=self.log_dir / "flight.csv")
        summary_path = self.log_dir / SUMMARY_JSON
        if summary_path.exists():
            try:
                summary = json.loads(summary_path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise WebError(f"{summary_path}: cannot read: {exc}") from None
        else:
            summary = summarize_grid(grid, plan)
        meta, self._data = replay_data(grid, plan, summary)
        meta |= map_fields(plan, replay_origin(self.log_dir, plan), self.tiles)
        self.meta = meta
        self._meta_text = json.dumps(_clean(meta), separators=(",", ":"), allow_nan=False)

    def _routes(self, app: web.Application) -> None:
        super()._routes(app)
        app.router.add_get("/api/replay/meta.json", self._meta)
        app.router.add_get("/api/replay/data.bin", self._bin)

    async def _meta(self, request: web.Request) -> web.Response:
        return web.Response(text=self._meta_text, content_type="application/json")

    async def _bin(self, request: web.Request) -> web.Response:
        return web.Response(body=self._data, content_type="application/octet-stream")


def _clean(obj: Any) -> Any:
    """NaN and infinities as null (JSON has neither)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
