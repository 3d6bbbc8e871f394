"""Figures of a flight log: both PNGs are written, are real images, and show the flight."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from gcs_swarm.cli import main
from gcs_swarm.errors import FlightLogError
from gcs_swarm.flightlog import FlightRecorder
from gcs_swarm.plotting import plot_flight
from gcs_swarm.swarm import ControlOutput, SwarmLayout

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def synthetic_flight(log_dir, groups: int = 3, followers: int = 3) -> None:
    """A swarm flying north at 5 m/s past two obstacles; slot errors decay within each stage."""
    layout = SwarmLayout.hierarchical(groups, followers)
    n = layout.size
    rng = np.random.default_rng(1)
    slots = np.zeros((n, 3))
    for g in range(1, groups + 1):
        members = np.flatnonzero(layout.group == g)
        centre = 25.0 * np.array([np.cos(2 * np.pi * g / groups), np.sin(2 * np.pi * g / groups), 0.0])
        ang = 2 * np.pi * np.arange(members.size) / members.size
        slots[members] = centre + 6.0 * np.stack([np.cos(ang), np.sin(ang), 0 * ang], axis=1)
        slots[members[0]] = centre
    stages = [("form", 0.0, 20.0), ("squeeze", 20.0, 35.0), ("restore", 35.0, 50.0)]
    obstacles = [
        {"type": "cylinder", "center_ned_m": [130.0, 45.0, 0.0], "radius_m": 8.0, "top_down_m": -40.0,
         "safety_distance_m": 2.0},
        {"type": "sphere", "center_ned_m": [200.0, -45.0, -20.0], "radius_m": 10.0,
         "safety_distance_m": 2.0},
    ]
    plan = {
        "mission": "synthetic", "safety_radius_m": 1.0, "max_accel_mps2": 4.0,
        "max_speed_mps": 10.0, "spacing_m": 6.0, "control_rate_hz": 10.0, "obstacles": obstacles,
        "layout": {"role": [layout.role_name(i) for i in range(n)], "group": layout.group.tolist()},
        "stages": [{"name": a, "kind": "form", "t_start": b, "t_deadline": c, "targets": slots.tolist()}
                   for a, b, c in stages],
    }
    offset = rng.normal(0, 8.0, (n, 3)) * [1, 1, 0.2]
    with FlightRecorder(log_dir, layout, plan=plan) as rec:
        for k in range(501):
            t = 0.1 * k
            s_index = 0 if t < 20 else (1 if t < 35 else 2)
            t0, td = stages[s_index][1:]
            if k in (200, 350):
                offset = rng.normal(0, 5.0, (n, 3)) * [1, 1, 0.2]
            decay = np.exp(-6.0 * (t - t0) / (td - t0))
            squeeze = np.array([1.0, 0.4 if s_index == 1 else 1.0, 1.0])
            leader = np.array([5.0 * t, 0.0, -20.0])
            pos = leader + slots * squeeze + offset * decay
            pos[0] = leader
            vel = np.tile([5.0, 0.0, 0.0], (n, 1))
            err = np.linalg.norm(offset * decay, axis=1)
            err[0] = 0.0
            out = ControlOutput(np.zeros((n, 3)), pos, err, s_index, np.zeros(n, dtype=bool))
            rec.record(t, pos, vel, out, stages[s_index][0])


@pytest.mark.slow
def test_plot_writes_both_figures_as_real_pngs(tmp_path):
    synthetic_flight(tmp_path)
    paths = plot_flight(tmp_path)
    assert [p.name for p in paths] == ["trajectories.png", "errors.png"]
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC
        img = imread(p)
        assert img.shape[0] > 300 and img.shape[1] > 800
        # Non-trivial: many distinct colours, not a blank canvas.
        rgb = (img[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
        assert np.unique(rgb, axis=0).shape[0] > 50
        assert (rgb.min(axis=1) < 200).mean() > 0.01


def test_errors_figure_has_one_panel_per_group(tmp_path):
    synthetic_flight(tmp_path, groups=6, followers=2)
    paths = plot_flight(tmp_path)
    img = imread(paths[1])
    assert img.shape[1] > 1200  # three columns of panels


def test_cli_plot_prints_the_paths(tmp_path, capsys):
    synthetic_flight(tmp_path)
    assert main(["plot", str(tmp_path)]) == 0
    out = capsys.readouterr().out.split()
    assert out == [str(tmp_path / "trajectories.png"), str(tmp_path / "errors.png")]


def test_cli_plot_on_a_missing_log_names_the_file(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "nowhere")]) == 1
    err = capsys.readouterr().err
    assert "gcs-swarm plot: error:" in err and "plan.json: file not found" in err
    with pytest.raises(FlightLogError):
        plot_flight(tmp_path / "nowhere")
