"""One event bus (issue 21): the runner publishes each event once; the record, the status
printer, the flight log's summary, the MQTT link and the web view are its subscribers, and no
consumer reads the runner's record or keeps a queue of its own."""

from __future__ import annotations

import ast
import io
from pathlib import Path

from gcs_swarm.flight import LiveEvent
from gcs_swarm.live import FlyOptions, MissionRunner
from gcs_swarm.live.events import EventBus, EventInbox

PKG = Path(__file__).resolve().parents[1] / "gcs_swarm"
DEMO = Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml"


def _ev(i: int, kind: str = "armed") -> LiveEvent:
    return LiveEvent(float(i), kind, {"i": i})


def test_every_subscriber_gets_every_event_once_in_order():
    bus = EventBus()
    got: list[LiveEvent] = []
    bus.subscribe(got.append)
    early = [_ev(0), _ev(1)]
    for ev in early:
        bus.publish(ev)
    late = bus.queue()  # opened after two events: starts with the record
    fresh = bus.queue(replay=False)
    rest = [_ev(2), _ev(3, "landed")]
    for ev in rest:
        bus.publish(ev)
    assert got == early + rest
    assert list(bus.record) == early + rest
    assert late.drain() == early + rest and late.drain() == []
    assert fresh.drain() == rest


def test_a_queue_is_bounded_and_counts_what_it_dropped():
    bus = EventBus(record_len=5)
    q = bus.queue(maxlen=3)
    for i in range(7):
        bus.publish(_ev(i))
    assert [e.t_s for e in q.drain()] == [4.0, 5.0, 6.0], "the newest three are kept"
    assert q.dropped == 4
    assert len(bus.record) == 5


def test_an_inbox_follows_the_runners_bus_and_lets_go_of_the_old_one():
    a, b = EventBus(), EventBus()
    inbox = EventInbox()
    a.publish(_ev(0))
    assert inbox.drain(a) == [_ev(0)]
    a.publish(_ev(1))
    assert inbox.drain(b) == [], "a new runner: its own events only"
    a.publish(_ev(2))
    b.publish(_ev(3))
    assert inbox.drain(b) == [_ev(3)]
    assert not a._queues, "the old bus no longer fills the inbox's queue"


def test_the_runner_publishes_to_its_record_the_printer_and_the_flight_log():
    out = io.StringIO()
    runner = MissionRunner(DEMO, "udp:127.0.0.1:0", FlyOptions(status=True), status_stream=out)
    seen = runner.bus.queue()
    runner._record(LiveEvent(1.0, "cannot_follow", {"uav": 2, "vehicle": "uav2", "detail": "x"}))
    runner._record(LiveEvent(2.0, "armed", {}))
    assert runner.events is runner.bus.record
    assert [e.kind for e in runner.events] == ["cannot_follow", "armed"]
    assert [e.kind for e in seen.drain()] == ["cannot_follow", "armed"]
    assert [e.kind for e in runner._logged_events.events] == ["cannot_follow"]
    assert out.getvalue().count("gcs-swarm: ") == 2, out.getvalue()


def _reads_of(attr: str) -> list[str]:
    """Where a module of gcs_swarm reads ``<something>.<attr>``."""
    found = []
    for path in sorted(PKG.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr == attr:
                found.append(f"{path.relative_to(PKG.parent)}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_no_consumer_reads_the_runners_record_or_keeps_its_own_queue():
    """The MQTT link scanned a list of its own (``drain_events``) while the web view scanned
    ``runner.events``: now both subscribe to the bus, and the record is the runner's alone."""
    consumers = ("gcs_swarm/live/", "gcs_swarm/web/", "gcs_swarm/mqtt/", "gcs_swarm/flightlog/")
    readers = [r for r in _reads_of("events") if r.startswith(consumers)
               and ("runner.events" in r or "self.events" in r)]
    own = ("gcs_swarm/live/runner_base.py", "gcs_swarm/live/events.py")  # the record; KindLog's list
    assert [r for r in readers if not r.startswith(own)] == []
    assert _reads_of("drain_events") == [] and _reads_of("_new_events") == []


def test_every_consumer_subscribes_to_the_bus():
    uses = {p: p.read_text(encoding="utf-8") for p in (
        PKG / "live" / "mqtt_link.py", PKG / "web" / "server.py", PKG / "live" / "runner_base.py")}
    assert "EventInbox()" in uses[PKG / "live" / "mqtt_link.py"], "the MQTT link"
    assert "EventInbox()" in uses[PKG / "web" / "server.py"], "the web view"
    base = uses[PKG / "live" / "runner_base.py"]
    assert "self.bus.subscribe(self._print_event)" in base, "the status printer"
    assert "self.bus.subscribe(self._logged_events)" in base, "the flight log's summary"
    assert "_logged_events.events" in (PKG / "live" / "flight_records.py").read_text(encoding="utf-8")
