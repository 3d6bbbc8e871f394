"""Figures of a flight log, like the paper's Fig. 4-7.

* ``trajectories.png``: the paths of every uav, coloured by group (the swarm leader in black),
  seen from above (north up, east right) with the obstacles drawn and the formation marked at
  each stage deadline (Fig. 4 / Fig. 6); the altitude against time; and the formation at each
  deadline relative to the leader, against the plan's slots;
* ``errors.png``: the tracking error of every uav against time, one panel per group, with the
  stage starts and deadlines marked (Fig. 5 / Fig. 7).

Only matplotlib's object API on the Agg canvas is used (no pyplot, no global state), so plotting
works without a display and from any thread.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle
from numpy.typing import NDArray

from .flightlog import FlightGrid, flight_grid, read_flight, read_plan, stage_deadline_ticks

__all__ = ["ERRORS_PNG", "TRAJECTORIES_PNG", "plot_errors", "plot_flight", "plot_trajectories"]

TRAJECTORIES_PNG = "trajectories.png"
ERRORS_PNG = "errors.png"

# Lines longer than this are thinned for drawing (a 430 s flight at 20 Hz has 8,600 points per
# uav; 2,000 still resolve every manoeuvre at figure resolution).
_MAX_POINTS = 2000
_LEADER_COLOUR = "black"
# Formation snapshots drawn under the side view (one per stage deadline, the first ones).
_MAX_SNAPSHOTS = 6


def _group_colour(group: int, groups: int) -> Any:
    if group == 0:
        return _LEADER_COLOUR
    from matplotlib import colormaps

    cmap = colormaps["tab10" if groups <= 10 else "turbo"]
    return cmap((group - 1) % 10) if groups <= 10 else cmap((group - 1) / max(groups - 1, 1))


def _stride(t_count: int) -> int:
    return max(1, int(np.ceil(t_count / _MAX_POINTS)))


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _draw_obstacles_top(ax: Axes, obstacles: Sequence[Mapping[str, Any]]) -> None:
    for ob in obstacles:
        c = ob["center_ned_m"]
        r = float(ob["radius_m"])
        # x = east, y = north. A sphere is drawn at its largest cross-section.
        ax.add_patch(Circle((c[1], c[0]), r, facecolor="0.75", edgecolor="0.35", lw=0.8, zorder=1))
        safety = ob.get("safety_distance_m")
        if safety:
            ax.add_patch(Circle((c[1], c[0]), r + float(safety), fill=False, edgecolor="0.45",
                                lw=0.6, ls="--", zorder=1))


def _limits(values: NDArray[np.float64], obstacles_lo: list[float], obstacles_hi: list[float],
            pad_frac: float = 0.05) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if finite.size else 0.0
    hi = float(finite.max()) if finite.size else 1.0
    lo = min([lo, *obstacles_lo])
    hi = max([hi, *obstacles_hi])
    pad = max((hi - lo) * pad_frac, 1.0)
    return lo - pad, hi + pad


def plot_trajectories(grid: FlightGrid, plan: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write the top and side views of the flight to ``path`` (PNG) and return it."""
    path = Path(path)
    obstacles = list(plan.get("obstacles") or [])
    groups = int(grid.group.max()) if grid.uavs else 0
    pos = np.where(grid.alive[:, :, None], grid.pos_ned_m, np.nan)
    s = _stride(grid.ticks)
    idx = np.unique(np.r_[np.arange(0, grid.ticks, s), grid.ticks - 1])
    north = pos[idx, :, 0]
    east = pos[idx, :, 1]
    alt = -pos[idx, :, 2]
    t_plot = grid.t_s[idx]

    # Only obstacles near the flight are worth widening the axes for.
    near = [ob for ob in obstacles if _near_flight(ob, pos)]
    e_lim = _limits(east, [ob["center_ned_m"][1] - ob["radius_m"] for ob in near],
                    [ob["center_ned_m"][1] + ob["radius_m"] for ob in near])
    n_lim = _limits(north, [ob["center_ned_m"][0] - ob["radius_m"] for ob in near],
                    [ob["center_ned_m"][0] + ob["radius_m"] for ob in near])
    a_lim = _limits(alt, [], [], pad_frac=0.15)
    a_lim = (min(a_lim[0], 0.0), a_lim[1])

    # Tall figure when the route runs north-south, wide when east-west.
    span_n = n_lim[1] - n_lim[0]
    span_e = e_lim[1] - e_lim[0]
    stage_ticks = stage_deadline_ticks(grid, plan)
    snapshots = [(i, k) for i, k in enumerate(stage_ticks) if k is not None][:_MAX_SNAPSHOTS]
    deadlines = [k for _, k in snapshots]
    fig = _new_figure(14.0, 8.0)
    outer = fig.add_gridspec(1, 2, width_ratios=[1.0, 1.7])
    top_ax = fig.add_subplot(outer[0])
    right = outer[1].subgridspec(2, max(len(snapshots), 1), height_ratios=[0.55, 1.45])
    side_ax = fig.add_subplot(right[0, :])
    snap_axes = [fig.add_subplot(right[1, j]) for j in range(len(snapshots))]
    for j in range(1, len(snap_axes)):
        snap_axes[j].sharex(snap_axes[0])
        snap_axes[j].sharey(snap_axes[0])

    for ax in (top_ax, side_ax):
        ax.set_facecolor("white")
        ax.grid(True, lw=0.4, color="0.88")
    _draw_obstacles_top(top_ax, near)
    for i in range(grid.uavs):
        colour = _group_colour(int(grid.group[i]), groups)
        leader = grid.group[i] == 0
        lw = 1.6 if leader else 0.7
        top_ax.plot(east[:, i], north[:, i], color=colour, lw=lw, alpha=1.0 if leader else 0.8,
                    zorder=3 if leader else 2)
        side_ax.plot(t_plot, alt[:, i], color=colour, lw=lw, alpha=1.0 if leader else 0.8,
                     zorder=3 if leader else 2)
    # The formation at the start and at every stage deadline.
    colours = [_group_colour(int(g), groups) for g in grid.group]
    for k in [0, *deadlines]:
        ok = grid.alive[k]
        p = grid.pos_ned_m[k]
        top_ax.scatter(p[ok, 1], p[ok, 0], s=9, c=[colours[i] for i in np.flatnonzero(ok)],
                       edgecolors="white", linewidths=0.3, zorder=4)
    for s_index, k_or_none in enumerate(stage_ticks):
        if k_or_none is None:
            continue
        k = k_or_none
        leader_ne = grid.pos_ned_m[k, 0]
        if np.all(np.isfinite(leader_ne)):
            top_ax.annotate(plan["stages"][s_index]["name"], (leader_ne[1], leader_ne[0]),
                            xytext=(8, 0), textcoords="offset points", fontsize=7, color="0.25",
                            zorder=5)

    if max(span_n, span_e) / max(min(span_n, span_e), 1e-9) < 6:
        # True shapes; the axes may widen one range to keep the aspect (so no fixed limits).
        top_ax.update_datalim([(e_lim[0], n_lim[0]), (e_lim[1], n_lim[1])])
        top_ax.margins(0.0)
        top_ax.autoscale_view()
        top_ax.set_aspect("equal", adjustable="datalim")
    else:
        # A long route: an equal aspect would squash the swarm into a line.
        top_ax.set_xlim(*e_lim)
        top_ax.set_ylim(*n_lim)
    top_ax.set_xlabel("east [m]")
    top_ax.set_ylabel("north [m]")
    top_ax.set_title("top view (dots: the formation at the start and at each stage deadline)",
                     fontsize=10)
    side_ax.set_xlim(float(grid.t_s[0]), float(grid.t_s[-1]))
    side_ax.set_ylim(*a_lim)
    for st in plan["stages"]:
        side_ax.axvline(float(st["t_deadline"]), color="tab:red", lw=0.7, ls="--", zorder=1)
    side_ax.set_xlabel("mission time [s]")
    side_ax.set_ylabel("altitude [m]")
    side_ax.set_title("altitude above the origin (dashed: stage deadlines)", fontsize=10)

    handles: list[Artist] = [Line2D([], [], color=_LEADER_COLOUR, lw=1.6, label="swarm leader")]
    handles += [Line2D([], [], color=_group_colour(g, groups), lw=1.2, label=f"group {g}")
                for g in range(1, min(groups, 12) + 1)]
    if near:
        handles.append(Rectangle((0, 0), 1, 1, facecolor="0.75", edgecolor="0.35", label="obstacle"))
    top_ax.legend(handles=handles, loc="best", fontsize=8, ncol=2, framealpha=0.9)
    _draw_snapshots(snap_axes, snapshots, grid, plan, colours)
    fig.suptitle(f"{plan.get('mission') or 'flight'}: trajectories of {grid.uavs} uavs "
                 f"({groups} groups), {grid.t_s[0]:.0f}-{grid.t_s[-1]:.0f} s")
    fig.savefig(path)
    return path


def _draw_snapshots(axes: Sequence[Axes], snapshots: Sequence[tuple[int, int]], grid: FlightGrid,
                    plan: Mapping[str, Any], colours: Sequence[Any]) -> None:
    """The formation at each stage deadline, relative to the swarm leader, against the plan."""
    for j, (ax, (s_index, k)) in enumerate(zip(axes, snapshots, strict=True)):
        st = plan["stages"][s_index]
        ok = grid.alive[k] & np.all(np.isfinite(grid.pos_ned_m[k]), axis=1)
        rel = grid.pos_ned_m[k] - grid.pos_ned_m[k, 0]
        targets = np.asarray(st["targets"], dtype=np.float64)
        if targets.shape == rel.shape:
            ax.scatter(targets[:, 1], targets[:, 0], s=34, facecolors="none", edgecolors="0.55",
                       linewidths=0.7, zorder=2)
        members = np.flatnonzero(ok)
        ax.scatter(rel[ok, 1], rel[ok, 0], s=10, c=[colours[int(i)] for i in members], zorder=3)
        ax.set_title(f"{st['name']}\nt = {grid.t_s[k]:.1f} s", fontsize=8)
        ax.set_aspect("equal", adjustable="box")
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.4, color="0.9")
        ax.set_xlabel("east of leader [m]", fontsize=7)
        if j == 0:
            ax.set_ylabel("north of leader [m]", fontsize=7)
            ax.scatter([], [], s=34, facecolors="none", edgecolors="0.55", label="planned slot")
            ax.legend(loc="lower left", fontsize=6, frameon=False, handletextpad=0.2,
                      borderaxespad=0.1)
        else:
            ax.tick_params(labelleft=False)


def _near_flight(ob: Mapping[str, Any], pos: NDArray[np.float64]) -> bool:
    """Whether an obstacle lies within the flight's bounding box widened by its radius."""
    c = ob["center_ned_m"]
    r = float(ob["radius_m"])
    with np.errstate(invalid="ignore"):
        lo = np.nanmin(pos[..., :2].reshape(-1, 2), axis=0)
        hi = np.nanmax(pos[..., :2].reshape(-1, 2), axis=0)
    span = float(np.max(hi - lo))
    return bool(np.all(c[:2] >= lo - r - span) and np.all(np.asarray(c[:2]) <= hi + r + span))


def _short_length(x_m: float) -> str:
    """``0.0123`` -> ``"12 mm"``: deadline errors span mm to tens of m."""
    if x_m < 0.0005:
        return "< 1 mm"
    if x_m < 1.0:
        return f"{x_m * 1000:.0f} mm"
    return f"{x_m:.2f} m"


def plot_errors(grid: FlightGrid, plan: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write the tracking-error curves, one panel per group, to ``path`` (PNG) and return it."""
    path = Path(path)
    groups = int(grid.group.max()) if grid.uavs else 0
    panels = list(range(1, groups + 1)) or [0]
    ncols = min(3, len(panels))
    nrows = int(np.ceil(len(panels) / ncols))
    fig = _new_figure(4.6 * ncols, 2.9 * nrows + 0.6)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)).ravel()
    s = _stride(grid.ticks)
    idx = np.unique(np.r_[np.arange(0, grid.ticks, s), grid.ticks - 1])
    t = grid.t_s[idx]
    err = np.where(grid.alive, grid.err_m, np.nan)[idx]
    deadlines = stage_deadline_ticks(grid, plan)
    stages = plan["stages"]
    top = np.nanmax(err) if np.isfinite(err).any() else 1.0
    for ax, g in zip(axes, panels, strict=False):
        members = np.flatnonzero(grid.group == g)
        colour = _group_colour(g, groups)
        for i in members:
            coleader = grid.role[i] == 1
            ax.plot(t, err[:, i], color=colour if coleader else "0.35", lw=1.3 if coleader else 0.7,
                    alpha=1.0 if coleader else 0.75, zorder=3 if coleader else 2)
        for s_index, st in enumerate(stages):
            ax.axvline(float(st["t_start"]), color="0.6", lw=0.6, ls=":", zorder=1)
            ax.axvline(float(st["t_deadline"]), color="tab:red", lw=0.8, ls="--", zorder=1)
            k = deadlines[s_index]
            if k is not None:
                at = grid.err_m[k, members][grid.alive[k, members]]
                if at.size:
                    ax.annotate(_short_length(float(np.max(at))), (float(st["t_deadline"]), top),
                                xytext=(-2, -2), textcoords="offset points", ha="right", va="top",
                                fontsize=6.5, color="tab:red", rotation=90)
        ax.set_title(f"group {g}" if g else "swarm leader", fontsize=10)
        ax.grid(True, lw=0.4, color="0.9")
        ax.set_xlim(float(grid.t_s[0]), float(grid.t_s[-1]))
        ax.set_ylim(bottom=0.0, top=top * 1.05 if top > 0 else 1.0)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    for ax in axes[(nrows - 1) * ncols:]:
        ax.set_xlabel("mission time [s]")
    for ax in axes[::ncols]:
        ax.set_ylabel("tracking error [m]")
    handles = [
        Line2D([], [], color=_group_colour(1, max(groups, 1)), lw=1.3, label="co-leader"),
        Line2D([], [], color="0.35", lw=0.7, label="followers"),
        Line2D([], [], color="0.6", lw=0.6, ls=":", label="stage start"),
        Line2D([], [], color="tab:red", lw=0.8, ls="--", label="stage deadline (worst error)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(f"{plan.get('mission') or 'flight'}: distance of each uav to its desired position")
    fig.savefig(path)
    return path


def plot_flight(log_dir: str | os.PathLike[str]) -> list[Path]:
    """Read the log in ``log_dir`` and write trajectories.png and errors.png next to it.

    Returns
    -------
    list of Path
        The two PNG files written.

    Raises
    ------
    FlightLogError
        The log is missing or malformed (the message names the file, line and column).
    """
    log_dir = Path(log_dir)
    plan = read_plan(log_dir)
    rows = read_flight(log_dir, plan=plan)
    if rows.size == 0:
        from .errors import FlightLogError

        raise FlightLogError("no rows to plot", path=str(log_dir / "flight.csv"), line=2)
    grid = flight_grid(rows, plan, path=log_dir / "flight.csv")
    return [plot_trajectories(grid, plan, log_dir / TRAJECTORIES_PNG),
            plot_errors(grid, plan, log_dir / ERRORS_PNG)]
