"""MQTT bridge throughput and the cost it adds to a 20 Hz control loop (issue 5).

A real Mosquitto on a free port of 127.0.0.1 and a counting subscriber in its own process
(paho-mqtt on ``<prefix>vehicle/+/telemetry``). A 20 Hz loop stands in for the live one: each
tick it steps the point-mass model of N vehicles (the loop's own work), then calls
``publish_vehicle_telemetry`` and ``publish_swarm_state``. For each telemetry rate we report

* messages per second the bridge published and the subscriber received, and drops;
* time inside the ``publish_*`` calls per tick (p50/p99/max);
* tick lateness (wake-up time minus schedule, p50/p99/max) with the bridge, and without it
  (same loop, no bridge) — the bridge's sender runs on the same event loop, so its JSON work
  shows up here, not in the call time.

Prints the figures and writes ``mqtt_bridge.json`` in the results directory (``benchmarks/_results.py``). About 5 s per rate.

    .venv/bin/python benchmarks/mqtt_bridge.py [--vehicles 1000] [--rates 1,2,5,10] [--seconds 4]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _results import results_dir  # noqa: E402
from mosquitto import Mosquitto, find_mosquitto  # noqa: E402

from gcs_swarm.mqtt import MqttBridge, MqttConfig, SwarmState, VehicleTelemetry  # noqa: E402
from vehicle_sim.dynamics import PointMassModel  # noqa: E402

COUNTER = textwrap.dedent("""
    import sys, time, json
    import paho.mqtt.client as mqtt
    port, topic, stop = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    st = {"count": 0, "first": None, "last": None}
    def on_message(c, u, m):
        if m.topic == stop:
            print(json.dumps(st), flush=True)
            c.disconnect()
            return
        now = time.monotonic()
        st["count"] += 1
        st["first"] = st["first"] or now
        st["last"] = now
    def on_subscribe(*a):
        print("ready", flush=True)
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    c.on_message = on_message
    c.on_subscribe = on_subscribe
    c.connect("127.0.0.1", port)
    c.subscribe([(topic, 0), (stop, 1)])
    c.loop_forever()
""")


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


async def control_loop(n: int, seconds: float, bridge: MqttBridge | None) -> dict:
    """The stand-in loop: returns its per-tick timings [s]."""
    rng = np.random.default_rng(0)
    model = PointMassModel.at_rest(rng.uniform(-500, 500, (n, 3)) * [1, 1, 0.02] - [0, 0, 30])
    modes = ["GUIDED"] * n
    armed = np.ones(n, bool)
    sysid = np.arange(n) % 255 + 1
    dt = 0.05
    loop = asyncio.get_running_loop()
    call_s: list[float] = []
    late_s: list[float] = []
    work_s: list[float] = []
    t_next = loop.time() + dt
    ticks = round(seconds / dt)
    for k in range(ticks):
        await asyncio.sleep(max(0.0, t_next - loop.time()))
        late_s.append(loop.time() - t_next)
        t_next += dt
        w0 = time.perf_counter()
        model.step(rng.normal(0, 0.5, (n, 3)), dt)
        w1 = time.perf_counter()
        work_s.append(w1 - w0)
        if bridge is not None:
            c0 = time.perf_counter()
            bridge.publish_vehicle_telemetry(VehicleTelemetry(
                model.pos_ned_m, model.vel_ned_mps, modes, armed, np.full(n, 0.02), sysid=sysid,
                origin_lla=(47.397742, 8.545594, 488.0)))
            bridge.publish_swarm_state(SwarmState(stage=1, progress=k / ticks, group_err_m=np.zeros(38),
                                                  min_separation_m=4.0, t_s=k * dt, vehicles=n))
            call_s.append(time.perf_counter() - c0)
    return {"call_s": call_s, "late_s": late_s, "work_s": work_s}


async def run_rate(broker: Mosquitto, n: int, rate_hz: float, seconds: float) -> dict:
    prefix = f"bench/{int(rate_hz * 10)}/"
    cfg = MqttConfig.from_url(broker.url, prefix=prefix, telemetry_rate_hz=rate_hz,
                              telemetry_queue=max(20_000, 4 * n))
    stop_topic = prefix + "bench/stop"
    counter = subprocess.Popen([sys.executable, "-c", COUNTER, str(broker.port),
                                cfg.topics.all_telemetry, stop_topic],
                               stdout=subprocess.PIPE, text=True)
    try:
        assert counter.stdout is not None
        assert counter.stdout.readline().strip() == "ready"
        async with MqttBridge(cfg) as bridge:
            await bridge.wait_connected(5)
            t0 = time.monotonic()
            timings = await control_loop(n, seconds, bridge)
            loop_s = time.monotonic() - t0
            while bridge.stats.queued and time.monotonic() - t0 < loop_s + 10:
                await asyncio.sleep(0.01)
            drain_s = time.monotonic() - t0 - loop_s
            await bridge.publish_event("mission_end")  # QoS 1: after all telemetry of this run
            stats = bridge.stats.as_dict()
            # Stop the counter: a QoS 1 message on its control topic, sent after everything else.
            bridge._put_reliable(stop_topic, b"stop")
            await asyncio.sleep(0.2)
        line = counter.stdout.readline()
        got = json.loads(line) if line else {"count": 0, "first": None, "last": None}
    finally:
        counter.kill()
        counter.wait()
    telemetry_published = stats["telemetry_snapshots"] * n - stats["dropped_telemetry"]
    return {
        "vehicles": n,
        "telemetry_rate_hz": rate_hz,
        "seconds": round(loop_s, 3),
        "expected_telemetry_msgs": round(seconds * rate_hz) * n,
        "published_telemetry_msgs": telemetry_published,
        "received_telemetry_msgs": got["count"],
        "dropped_telemetry_msgs": stats["dropped_telemetry"],
        "published_msgs_per_s": round(stats["published"] / (loop_s + drain_s), 1),
        "received_msgs_per_s": round(got["count"] / (loop_s + drain_s), 1),
        "drain_after_loop_s": round(drain_s, 3),
        "publish_call_per_tick_ms": {"p50": pct(timings["call_s"], 50) * 1e3, "p99": pct(timings["call_s"], 99) * 1e3,
                                     "max": max(timings["call_s"]) * 1e3},
        "tick_lateness_ms": {"p50": pct(timings["late_s"], 50) * 1e3, "p99": pct(timings["late_s"], 99) * 1e3,
                             "max": max(timings["late_s"]) * 1e3},
        "loop_work_ms_p50": pct(timings["work_s"], 50) * 1e3,
    }


async def main_async(args: argparse.Namespace) -> dict:
    rates = [float(r) for r in args.rates.split(",")]
    results: dict = {"host": platform.node(), "python": platform.python_version(),
                     "vehicles": args.vehicles, "loop_hz": 20.0, "runs": []}
    base = await control_loop(args.vehicles, args.seconds, None)
    results["without_bridge"] = {
        "tick_lateness_ms": {"p50": pct(base["late_s"], 50) * 1e3, "p99": pct(base["late_s"], 99) * 1e3,
                             "max": max(base["late_s"]) * 1e3},
        "loop_work_ms_p50": pct(base["work_s"], 50) * 1e3,
    }
    with tempfile.TemporaryDirectory() as tmp, Mosquitto(Path(tmp)) as broker:
        for rate in rates:
            results["runs"].append(await run_rate(broker, args.vehicles, rate, args.seconds))
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--rates", default="1,2,5,10", help="telemetry rates [Hz], comma-separated")
    ap.add_argument("--seconds", type=float, default=4.0, help="loop time per rate [s]")
    args = ap.parse_args()
    if find_mosquitto() is None:
        print("mosquitto not found (apt-get install mosquitto)", file=sys.stderr)
        return 1
    res = asyncio.run(main_async(args))
    wb = res["without_bridge"]["tick_lateness_ms"]
    print(f"{res['vehicles']} vehicles, 20 Hz loop; without bridge: tick lateness p50 {wb['p50']:.2f} ms, "
          f"p99 {wb['p99']:.2f} ms, max {wb['max']:.2f} ms")
    print(f"{'rate Hz':>7} {'pub msg/s':>10} {'recv msg/s':>10} {'recv/expected':>14} {'dropped':>8} "
          f"{'call p50 ms':>11} {'call p99 ms':>11} {'late p50 ms':>11} {'late p99 ms':>11} {'late max':>9}")
    for r in res["runs"]:
        c, lt = r["publish_call_per_tick_ms"], r["tick_lateness_ms"]
        print(f"{r['telemetry_rate_hz']:>7g} {r['published_msgs_per_s']:>10.0f} {r['received_msgs_per_s'] or 0:>10.0f} "
              f"{r['received_telemetry_msgs']:>7}/{r['expected_telemetry_msgs']:<6} {r['dropped_telemetry_msgs']:>8} "
              f"{c['p50']:>11.3f} {c['p99']:>11.3f} {lt['p50']:>11.2f} {lt['p99']:>11.2f} {lt['max']:>9.2f}")
    out = results_dir() / "mqtt_bridge.json"
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
