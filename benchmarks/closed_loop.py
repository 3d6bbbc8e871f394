"""The whole live loop over loopback UDP: ground station in this process, `vehicle-sim` in another.

For each configuration a `vehicle-sim` child process (real time, speed-up 1) is spawned at the
mission's launch grid and the ground station (:class:`gcs_swarm.live.MissionRunner`) flies a
short synthetic mission at the control rate. Measured over the mission phase only:

* achieved setpoint rate per vehicle [Hz, vehicle time] (min and median over vehicles);
* telemetry-to-setpoint latency: per vehicle and controller step, from the arrival of the new
  LOCAL_POSITION_NED that step answered to the moment its setpoint left (p50, p99; keepalive
  setpoints, sent when a sample is late, are not counted);
* step time: one controller step, from the fleet snapshot to the last setpoint sent (p50, p99),
  and controller steps per second (the loop is phase-locked: it steps when telemetry arrives,
  at most ``substeps`` times per control period);
* ground-station CPU: this process's CPU time / wall time (the simulator's CPU is not counted).

Goal: 1,000 UAVs at 20 Hz sustained on one core with p99 latency under 10 ms.

    .venv/bin/python benchmarks/closed_loop.py            # 43 @ 50 Hz and 1000 @ 20 Hz
    .venv/bin/python benchmarks/closed_loop.py --only 43  # one configuration
    .venv/bin/python benchmarks/closed_loop.py --mqtt     # 43 @ 20 Hz without / with the MQTT bridge
    .venv/bin/python benchmarks/closed_loop.py --web      # 1000 @ 20 Hz without / with the web view
    .venv/bin/python benchmarks/closed_loop.py --signing  # as the first, MAVLink 2 signing on both sides

``--signing`` flies with every frame signed both ways: the simulator started provisioned from
a fresh key file (``vehicle-sim --signing-key``), the ground station with ``--signing require``
(every received frame checked, every sent one signed); ``closed_loop_signing.json``.

``--mqtt`` flies 43 UAVs at 20 Hz three times: without the bridge, then with
:class:`gcs_swarm.live.mqtt_link.MqttLink` bound to the runner, publishing to a real Mosquitto
(free port of 127.0.0.1) at 2 Hz (the default) and at 20 Hz (every tick) with a subscriber to
everything in its own process. It adds the time spent in the bridge's per-tick hook.

``--web`` flies 1,000 UAVs at 20 Hz twice: without, then with
:class:`gcs_swarm.web.LiveView` bound to the runner and one page connected (a Python websocket
client in another process, with the operator token, reading every frame it is sent). It adds
the time spent in the view's per-tick hook and the frames sent and dropped.

Prints the figures and writes ``closed_loop.json`` in the results directory (``benchmarks/_results.py``) (``closed_loop_mqtt.json``
for ``--mqtt``, ``closed_loop_web.json`` for ``--web``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _results import results_dir

from gcs_swarm.live import FlyOptions, MissionRunner, SimProcess, launch_homes, write_homes_file
from gcs_swarm.mission import build_mission
from gcs_swarm.wire.keyfile import KeyEntry, KeyRing, save_keys

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {43: (6, 6, 50.0), 1000: (37, 26, 20.0)}


def mission(groups: int, followers: int, rate_hz: float, seconds: float):
    return build_mission({
        "name": f"bench_{groups}x{followers}", "altitude_m": 20, "duration_s": max(seconds, 300.0),
        "fleet": {"groups": groups, "followers_per_group": followers, "spacing_m": 8, "safety_radius_m": 2,
                  "limits": {"max_accel_mps2": 4, "max_speed_mps": 15}},
        "route": {"speed_mps": 3},
        "stages": [{"name": "form", "kind": "form", "t_start_s": 0, "duration_s": max(seconds, 300.0)}],
        "control": {"rate_hz": rate_hz},
    }, path=f"<bench {groups}x{followers}>")


async def run_one(n: int, seconds: float, *, rate_hz: float | None = None, link: Any = None,
                  substeps: int = 8, signing: bool = False) -> dict:
    g, f, rate = CONFIGS[n]
    rate = rate_hz or rate
    m = mission(g, f, rate, seconds)
    hook_ms: list[float] = []
    mark: dict[str, float] = {}

    def on_tick(r: MissionRunner) -> None:
        if r.phase == "mission" and "cpu0" not in mark:
            mark.update(cpu0=time.process_time(), wall0=time.perf_counter(), ticks0=r.stats.ticks,
                        lat0=len(r.stats.rx_to_send_ms), tick0=len(r.stats.tick_ms), fleet0=r.stats.fleet_s,
                        steps0=r.stats.steps,
                        keep0=r.stats.keepalives)
            mark["sp0"] = r.stats.setpoints.copy()  # type: ignore[assignment]
        elif r.phase == "mission" and "stopped" not in mark:
            mark.update(cpu1=time.process_time(), wall1=time.perf_counter(), ticks1=r.stats.ticks,
                        fleet1=r.stats.fleet_s, steps1=r.stats.steps, keep1=r.stats.keepalives,
                        lat1=len(r.stats.rx_to_send_ms), tick1=len(r.stats.tick_ms))
            if mark["fleet1"] - mark["fleet0"] >= seconds:
                mark["stopped"] = 1.0
                r.abort("hold")

    with tempfile.TemporaryDirectory() as d:
        homes = write_homes_file(Path(d) / "homes.json", launch_homes(m))
        keys = save_keys(KeyRing(KeyEntry.new()), Path(d) / "keys.json") if signing else None
        t0 = time.perf_counter()
        async with SimProcess(n, homes, speedup=1.0, seed=1, ready_timeout_s=120,
                              extra_args=["--signing-key", str(keys)] if keys else ()) as sim:
            opts = FlyOptions(rate_hz=rate, log_dir=Path(d) / "log", on_exit="hold", plots=False,
                              status=False, stale_s=1.0, discover_timeout_s=60, ready_timeout_s=120,
                              formup_timeout_s=180, substeps=substeps,
                              signing="require" if signing else "off", keys_file=keys)
            # more command attempts: a loaded machine loses take-off ACKs of 1,000 vehicles
            runner = MissionRunner(m, sim.endpoints, opts, on_tick=on_tick if link is None else None,
                                   fleet_kwargs={"command_attempts": 6})
            if link is not None:
                link.bind(runner)
                link_tick = runner.on_tick

                def both(r: MissionRunner) -> None:
                    on_tick(r)
                    c0 = time.perf_counter()
                    link_tick(r)
                    if r.phase == "mission" and "cpu0" in mark and "stopped" not in mark:
                        hook_ms.append((time.perf_counter() - c0) * 1e3)
                runner.on_tick = both
            await runner.run()
            sim_stats = ""
        sim_stats = sim.last_stats
        total_wall = time.perf_counter() - t0
    s = runner.stats
    fleet_s = mark["fleet1"] - mark["fleet0"]
    sp = (s.setpoints - mark["sp0"]) / fleet_s  # type: ignore[operator]
    # both lists grow per controller step (rx_to_send_ms: per step that sent fresh setpoints)
    lat = np.concatenate(s.rx_to_send_ms[int(mark["lat0"]):int(mark["lat1"])])
    lat = lat[np.isfinite(lat)]
    tick = np.asarray(s.tick_ms[int(mark["tick0"]):int(mark["tick1"])])
    cpu = (mark["cpu1"] - mark["cpu0"]) / (mark["wall1"] - mark["wall0"])
    summ = runner.summary or {}
    return {
        "uavs": n, "rate_hz": rate, "mission_s": fleet_s,
        "setpoint_rate_hz": {"min": float(sp.min()), "median": float(np.median(sp))},
        "rx_to_send_ms": {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))},
        "tick_ms": {"p50": float(np.percentile(tick, 50)), "p99": float(np.percentile(tick, 99))},
        "skipped_ticks": s.skipped_ticks, "gcs_cpu_share": cpu, "substeps": substeps,
        "steps_per_s": (mark["steps1"] - mark["steps0"]) / fleet_s,
        "keepalives_per_s": (mark["keep1"] - mark["keep0"]) / fleet_s,
        "min_separation_m": summ.get("min_pairwise_distance", {}).get("distance_m"),
        "simulator": sim_stats, "total_wall_s": total_wall, "signing": "require" if signing else "off",
        "signature_failures": (summ.get("live") or {}).get("signature_failures"),
        "signature_failures_by_reason": _refusals_by_reason(runner),
        "goal": "1000 UAVs at 20 Hz on one core (cpu share < 1), p99 latency < 10 ms" if n == 1000 else None,
        **({"web_hook_ms": _pcts(hook_ms), "web_frames_made": link.frames_made}
           if link is not None and hasattr(link, "frames_made") else {}),
        **({"bridge_hook_ms": {"p50": float(np.percentile(hook_ms, 50)), "p99": float(np.percentile(hook_ms, 99)),
                               "max": float(np.max(hook_ms))},
            "bridge": link.bridge.stats.as_dict()} if link is not None and hook_ms and hasattr(link, "bridge") else {}),
    }


def _refusals_by_reason(runner: MissionRunner) -> dict[str, int] | None:
    """Frames signing refused over the whole flight, summed over system ids, by reason."""
    signing = runner.fleet.signing if runner.fleet is not None else None
    if signing is None:
        return None
    total: dict[str, int] = {}
    for counts in signing.rejected.values():
        for k, v in counts.as_dict().items():
            total[k] = total.get(k, 0) + v
    return total


def _pcts(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms) if ms else np.full(1, np.nan)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(np.max(a)),
            "mean": float(np.mean(a))}


PAGE = """
import asyncio, json, sys, time, aiohttp
async def main():
    n = {"frames": 0, "bytes": 0, "events": 0}
    async with aiohttp.ClientSession() as s, s.ws_connect(sys.argv[1], max_msg_size=0) as ws:
        print("ready", flush=True)
        async for m in ws:
            if m.type != aiohttp.WSMsgType.TEXT:
                break
            kind = m.data[9:14]  # {"type":"frame",...
            n["frames" if kind == "frame" else "events"] += 1
            n["bytes"] += len(m.data)
    n["cpu_s"] = round(time.process_time(), 3)
    print(json.dumps(n), flush=True)
asyncio.run(main())
"""


async def run_web(seconds: float) -> list[dict]:
    """1000 UAVs at 20 Hz: without the web view, then with it and one page reading every frame."""
    from gcs_swarm.web import LiveView, WebConfig

    out = [await run_one(1000, seconds) | {"web": False}]
    _print(out[-1])
    async with LiveView(WebConfig(port=0)) as view:
        page = await asyncio.create_subprocess_exec(
            sys.executable, "-c", PAGE, f"ws://127.0.0.1:{view.port}/ws?token={view.token}",
            stdout=subprocess.PIPE)
        assert page.stdout is not None
        assert (await page.stdout.readline()).strip() == b"ready"
        r = await run_one(1000, seconds, link=view)
        clients = list(view.clients)
        r["page"] = {"frames_sent": sum(c.stats.frames_sent for c in clients),
                     "dropped_frames": sum(c.stats.dropped_frames for c in clients)}
    got = await page.stdout.read()
    await page.wait()
    r["page_received"] = json.loads(got.strip().splitlines()[-1]) if got.strip() else None
    out.append(r | {"web": True})
    _print(out[-1])
    return out


COUNTER = """
import json, sys, paho.mqtt.client as mqtt
n = {"count": 0}
def on_message(c, u, m):
    if m.topic.endswith("/stop"):
        print(json.dumps(n), flush=True); c.disconnect(); return
    n["count"] += 1
c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
c.on_message = on_message
c.on_subscribe = lambda *a: print("ready", flush=True)
c.connect("127.0.0.1", int(sys.argv[1]))
c.subscribe(sys.argv[2] + "#", qos=0)
c.loop_forever()
"""


async def run_mqtt(seconds: float) -> list[dict]:
    """43 UAVs at 20 Hz: no bridge, bridge at 2 Hz, bridge at 20 Hz (a subscriber receiving)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from mosquitto import Mosquitto

    from gcs_swarm.live.mqtt_link import MqttLink
    from gcs_swarm.mqtt import MqttConfig

    out = [await run_one(43, seconds, rate_hz=20.0) | {"mqtt_rate_hz": None}]
    for rate in (2.0, 20.0):
        with tempfile.TemporaryDirectory() as d, Mosquitto(Path(d)) as broker:
            prefix = f"bench/{rate:g}/"
            sub = subprocess.Popen([sys.executable, "-c", COUNTER, str(broker.port), prefix],
                                   stdout=subprocess.PIPE, text=True)
            try:
                assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
                cfg = MqttConfig.from_url(broker.url, prefix=prefix, telemetry_rate_hz=rate)
                async with MqttLink(cfg) as link:
                    await link.bridge.wait_connected(5)
                    r = await run_one(43, seconds, rate_hz=20.0, link=link)
                    await asyncio.sleep(0.5)
                import paho.mqtt.publish

                paho.mqtt.publish.single(prefix + "stop", b"x", qos=1, hostname="127.0.0.1", port=broker.port)
                got, _ = sub.communicate(timeout=10)
                r["subscriber_received"] = json.loads(got.strip().splitlines()[-1])["count"] if got.strip() else None
            finally:
                if sub.poll() is None:
                    sub.kill()
                    sub.wait()
        out.append(r | {"mqtt_rate_hz": rate})
    return out


def _print(r: dict) -> None:
    n = r["uavs"]
    print(f"{n:5d} UAVs @ {r['rate_hz']:g} Hz: setpoints {r['setpoint_rate_hz']['median']:.1f} Hz/vehicle "
          f"(min {r['setpoint_rate_hz']['min']:.1f}), telemetry->setpoint p50 "
          f"{r['rx_to_send_ms']['p50']:.1f} ms p99 {r['rx_to_send_ms']['p99']:.1f} ms, tick p50 "
          f"{r['tick_ms']['p50']:.2f} ms p99 {r['tick_ms']['p99']:.2f} ms, GCS CPU "
          f"{100 * r['gcs_cpu_share']:.0f} % of a core, skipped ticks {r['skipped_ticks']}", flush=True)
    print(f"      substeps {r['substeps']}: {r['steps_per_s']:.0f} controller steps/s, "
          f"{r['keepalives_per_s']:.1f} keepalive setpoints/s", flush=True)
    if "web" in r:
        if not r["web"]:
            print("      no web view", flush=True)
        else:
            h = r.get("web_hook_ms", {})
            print(f"      web view, one page: hook p50 {h.get('p50', float('nan')):.3f} ms p99 "
                  f"{h.get('p99', float('nan')):.3f} ms max {h.get('max', float('nan')):.2f} ms; frames made "
                  f"{r.get('web_frames_made')}, page got {r.get('page_received')}", flush=True)
    if "mqtt_rate_hz" in r:
        if r["mqtt_rate_hz"] is None:
            print("      no MQTT bridge", flush=True)
        else:
            h, b = r.get("bridge_hook_ms", {}), r.get("bridge", {})
            print(f"      MQTT at {r['mqtt_rate_hz']:g} Hz: bridge hook p50 {h.get('p50', float('nan')):.3f} ms "
                  f"p99 {h.get('p99', float('nan')):.3f} ms max {h.get('max', float('nan')):.2f} ms; published "
                  f"{b.get('published')}, dropped {b.get('dropped_telemetry')}, subscriber got "
                  f"{r.get('subscriber_received')}", flush=True)
    if r.get("signing") == "require":
        print(f"      signing require: {r.get('signature_failures')} frame(s) refused "
              f"{r.get('signature_failures_by_reason')}", flush=True)
    print(f"      {r['simulator']}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", type=int, choices=sorted(CONFIGS), default=None)
    ap.add_argument("--seconds", type=float, default=20.0, help="mission length [s] (real time)")
    ap.add_argument("--substeps", type=int, default=8, help="controller steps per control period (FlyOptions)")
    ap.add_argument("--mqtt", action="store_true", help="43 UAVs at 20 Hz without / with the MQTT bridge")
    ap.add_argument("--web", action="store_true", help="1000 UAVs at 20 Hz without / with the web view")
    ap.add_argument("--signing", action="store_true", help="MAVLink 2 signing on (require) on both sides")
    a = ap.parse_args()
    if a.web:
        results = asyncio.run(run_web(a.seconds))  # prints each run as it ends
        out = results_dir() / "closed_loop_web.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"benchmark": "closed_loop --web", "python": platform.python_version(),
                                   "machine": platform.machine(), "results": results}, indent=2) + "\n")
        print(f"wrote {out}")
        return
    if a.mqtt:
        results = asyncio.run(run_mqtt(a.seconds))
        for r in results:
            _print(r)
        out = results_dir() / "closed_loop_mqtt.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"benchmark": "closed_loop --mqtt", "python": platform.python_version(),
                                   "machine": platform.machine(), "results": results}, indent=2) + "\n")
        print(f"wrote {out}")
        return
    results = []
    for n in [a.only] if a.only else sorted(CONFIGS):
        r = asyncio.run(run_one(n, a.seconds, substeps=a.substeps, signing=a.signing))
        results.append(r)
        _print(r)
    out = results_dir() / ("closed_loop_signing.json" if a.signing else "closed_loop.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "closed_loop", "python": platform.python_version(),
                               "machine": platform.machine(), "results": results}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    sys.exit(main())
