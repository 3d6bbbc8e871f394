"""The web view: the swarm live in a browser, with operator controls, and a flight log replayed.

``gcs-swarm fly|demo ... --web [HOST:]PORT`` and ``gcs-swarm view LOGDIR``; see
:mod:`gcs_swarm.web.server` (serving, safety, cost) and :mod:`gcs_swarm.web.scene` (what the
page is sent). Needs the ``web`` extra (aiohttp).
"""

from .scene import frame_message, live_scene, replay_data, worst_pair
from .server import (
    DEFAULT_PORT,
    MESSAGES_PER_S,
    LiveView,
    ReplayView,
    WebConfig,
    WebError,
    parse_listen,
)

__all__ = [
    "DEFAULT_PORT",
    "MESSAGES_PER_S",
    "LiveView",
    "ReplayView",
    "WebConfig",
    "WebError",
    "frame_message",
    "live_scene",
    "parse_listen",
    "replay_data",
    "worst_pair",
]
