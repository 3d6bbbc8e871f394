"""The consoles of a live flight: the MQTT link (``--mqtt``) and the web view (``--web``).

:func:`_consoles` opens the ones asked for around a flight and yields the hook that binds them to
its runner. Both are optional extras: without the MQTT extra its flags are absent; without the
web extra ``--web`` is refused and the demo's default view is left out.
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Any

from ..errors import GcsSwarmError

# -- MQTT (--mqtt) -----------------------------------------------------------------------------


def _mqtt_link(args: argparse.Namespace, mission_name: str) -> Any:
    """The MQTT link for ``--mqtt URL`` (None without it)."""
    try:
        from ..mqtt import MqttConfig
    except ImportError:  # the MQTT extra is not installed
        return None
    cfg = MqttConfig.from_args(args, swarm_name=mission_name)
    if cfg is None:
        return None
    from ..live.mqtt_link import MqttLink

    return MqttLink(cfg)


# -- the web view (--web) ----------------------------------------------------------------------


def _add_web_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--web", metavar="[HOST:]PORT", default=None,
                   help="serve the live view (top and side views, stage, errors, links, events, operator "
                        "controls) on 127.0.0.1:PORT, or HOST:PORT; demo: on by default (127.0.0.1:8765)")
    p.add_argument("--no-web", action="store_true", help="demo: no web view")
    p.add_argument("--tiles", metavar="URL|FILE", default=None, help="the map's tiles: a URL template http(s)://HOST/{z}/{x}/{y}.png the browser fetches, or a "
                        "local raster .mbtiles / .pmtiles file the ground station serves (no internet "
                        "needed); default none: a scaled grid with lat / lon labels")


def _web_view(args: argparse.Namespace, *, default: str | None) -> Any:
    """The live web view of ``--web`` (``default`` without it; None: none), or None."""
    listen = None if args.no_web else (args.web or default)
    if listen is None:
        return None
    try:
        from ..web import LiveView, WebConfig, parse_listen
    except ImportError:
        if args.web:
            raise GcsSwarmError("--web needs the web extra: pip install 'gcs-swarm[web]'") from None
        return None  # the demo's default view without the extra: none
    host, port = parse_listen(listen)
    return LiveView(WebConfig(host=host, port=port, stale_s=args.stale, tiles=getattr(args, "tiles", None)))


@contextlib.asynccontextmanager
async def _consoles(args: argparse.Namespace, mission_name: str, *, web_default: str | None) -> Any:
    """The MQTT link and the web view asked for; yields the hook binding both to a runner."""
    link = _mqtt_link(args, mission_name)
    view = _web_view(args, default=web_default)
    async with contextlib.AsyncExitStack() as stack:
        if link is not None:
            await stack.enter_async_context(link)
        if view is not None:
            try:
                await stack.enter_async_context(view)
            except GcsSwarmError:
                if args.web:
                    raise
                view = _web_view(args, default="127.0.0.1:0")  # the demo's default port is taken
                await stack.enter_async_context(view)
            print(f"gcs-swarm: live view at {view.url}  (the token in it allows commands)", flush=True)

        def bind(runner: Any) -> None:
            if link is not None:
                link.bind(runner)
            if view is not None:
                view.bind(runner)  # after the MQTT link: it chains the link's hook
        yield bind
