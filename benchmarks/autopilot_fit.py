"""How closely vehicle-sim answers setpoints as the real autopilots did: the recordings replayed.

Replays each recording of ``tests/data/autopilots/`` on vehicle-sim's matching flavour
(``vehicle_sim.replay``), prints the per-axis RMS and max of ``|v_sim - v_real|`` beside the
paper's double integrator (what vehicle-sim was before its autopilot models), writes
``autopilot_fit.json`` in the results directory (``benchmarks/_results.py``) and, with ``--plot``, ``docs/autopilot_response.png``.

    .venv/bin/python benchmarks/autopilot_fit.py [--plot]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from _results import results_dir

from vehicle_sim import Disturbance
from vehicle_sim.replay import compare, load_recording, replay

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "autopilots"
PROFILE_END_S = 58.8
CASES = [
    # name, flavour, scheme, compared until [s of profile time], disturbance of the recording
    ("arducopter_accel_response", "ardupilot", "accel", None, None),
    ("arducopter_velaccel_response", "ardupilot", "velaccel", None, None),
    ("px4_accel_response", "px4", "accel", PROFILE_END_S + 1.0, Disturbance(wind_accel_ned_mps2=(0.0, 0.1, 0.0))),
    ("px4_velaccel_response", "px4", "velaccel", PROFILE_END_S + 1.0, None),
]


def double_integrator(rec, scheme: str) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The ideal answer: the integral of the commands (NaN after the stream stopped)."""
    times, accs = rec.setpoints()
    v = np.cumsum(accs, axis=0) * 0.05
    idx = np.clip(np.searchsorted(times, rec.t_s) - 1, 0, len(times) - 1)
    out = v[idx].copy()
    out[rec.t_s > PROFILE_END_S] = np.nan
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plot", action="store_true", help="also draw docs/autopilot_response.png")
    args = ap.parse_args(argv)
    results = {}
    series = {}
    for name, flavour, scheme, until, dist in CASES:
        rec = load_recording(DATA / f"{name}.csv")
        sim = replay(rec, flavour, scheme=scheme, disturbance=dist)  # type: ignore[arg-type]
        di = double_integrator(rec, scheme)
        w = rec.t_s <= (until if until is not None else PROFILE_END_S)
        d_di = np.abs(di - rec.vel)[w]
        results[name] = {
            "flavour": flavour, "scheme": scheme,
            "compared_until_s": until if until is not None else float(rec.t_s[-1]),
            "vehicle_sim": {k: {"rms_mps": round(a, 3), "max_mps": round(b, 3)}
                            for k, (a, b) in compare(rec, sim, until_s=until).items()},
            "double_integrator_profile_only": {
                ax: {"rms_mps": round(float(np.sqrt(np.nanmean(d_di[:, j] ** 2))), 3),
                     "max_mps": round(float(np.nanmax(d_di[:, j])), 3)}
                for j, ax in enumerate(("vx", "vy", "vz"))},
        }
        series[name] = (rec, sim, di)
        r = results[name]
        print(f"{name} ({flavour}, {scheme}):")
        for ax in ("vx", "vy", "vz"):
            a, b = r["vehicle_sim"][ax], r["double_integrator_profile_only"][ax]
            print(f"  {ax}: vehicle-sim RMS {a['rms_mps']:.3f} max {a['max_mps']:.3f} m/s   "
                  f"double integrator RMS {b['rms_mps']:.3f} max {b['max_mps']:.3f} m/s")
    out = results_dir()
    out.mkdir(parents=True, exist_ok=True)
    (out / "autopilot_fit.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out / 'autopilot_fit.json'}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(series), 3, figsize=(15, 3.2 * len(series)), sharex=True)
        for row, (name, (rec, sim, di)) in zip(axes, series.items(), strict=True):
            for j, (ax, label) in enumerate(zip(row, ("vx", "vy", "vz"), strict=True)):
                ax.plot(rec.t_s, rec.vel[:, j], "k", lw=1.4, label="recorded")
                ax.plot(rec.t_s, sim[:, j], "C1", lw=1.0, label="vehicle-sim")
                ax.plot(rec.t_s, di[:, j], "C0--", lw=0.8, label="double integrator")
                ax.set_title(f"{name}: {label}", fontsize=9)
                ax.set_ylabel("m/s")
                ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=8)
        for ax in axes[-1]:
            ax.set_xlabel("profile time [s]")
        fig.tight_layout()
        png = ROOT / "docs" / "autopilot_response.png"
        fig.savefig(png, dpi=80)
        print(f"wrote {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
