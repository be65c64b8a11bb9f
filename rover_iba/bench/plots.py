"""Benchmark figures: the paths of every algorithm over a world, and distance to goal over time.

Modelled on the figures of Zohaib, Pasha, Javaid and Iqbal, "Intelligent Bug Algorithm (IBA): A
Novel Strategy to Navigate Mobile Robots Autonomously" (trajectories in Fig. 2-3, distance
against time in Fig. 4). Plots are drawn in the NED frame with north up: east (y) runs along
the horizontal axis and north (x) up the vertical one, both in metres at equal scale.

matplotlib is an optional dependency (the ``plot`` extra): it is imported only when a figure is
drawn, through :func:`require_matplotlib`, and always with the non-interactive Agg canvas.
"""

from __future__ import annotations

import importlib.util
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rover_iba.bench.runner import TrajectoryRow
from rover_iba.errors import ConfigError
from rover_iba.planners.base import PLANNER_NAMES
from rover_iba.types import FloatArray
from rover_iba.world import CircleObstacle, PolygonObstacle, World

# One colour per algorithm, the same in every figure (matplotlib's tab10 palette).
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
            "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
# Dashes for the later algorithm of each pair that often drives the same path, so that both
# stay visible when one is drawn over the other.
_DASHES: dict[str, tuple[float, tuple[float, float]]] = {"tangentbug": (0.0, (5.0, 2.5)),
                                                         "distbug-paper": (0.0, (6.0, 2.0)),
                                                         "iba-paper": (0.0, (2.0, 2.0))}
_MIN_ASPECT = 0.4


@dataclass(frozen=True)
class Track:
    """One run's trajectory reduced to what the figures draw."""

    algorithm: str
    outcome: str
    path_length_m: float | None
    time_s: float | None
    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    dist_to_goal_m: FloatArray

    @classmethod
    def from_rows(cls, algorithm: str, outcome: str, path_length_m: float | None,
                  time_s: float | None, rows: Sequence[TrajectoryRow]) -> Track:
        table = np.array([(r.t_s, r.x_m, r.y_m, r.dist_to_goal_m) for r in rows],
                         dtype=np.float64).reshape(-1, 4)
        return cls(algorithm, outcome, path_length_m, time_s,
                   table[:, 0], table[:, 1], table[:, 2], table[:, 3])


def require_matplotlib() -> None:
    """Raise ConfigError (a usage error) when the plot extra is not installed."""
    if importlib.util.find_spec("matplotlib") is None:
        raise ConfigError("--plots", "matplotlib",
                          "plots need matplotlib: pip install 'rover-iba[plot]'")


def colour_for(algorithm: str) -> str:
    """A planner's own colour; a sweep variant (``iba[...]``) one picked by a stable hash."""
    index = (PLANNER_NAMES.index(algorithm) if algorithm in PLANNER_NAMES
             else zlib.crc32(algorithm.encode()))
    return _COLOURS[index % len(_COLOURS)]


def line_style(algorithm: str) -> str | tuple[float, tuple[float, float]]:
    return _DASHES.get(algorithm, "-")


def paths_figure_name(world: str, sensors: str) -> str:
    return f"{world}__{sensors}__paths.png"


def distance_figure_name(world: str, sensors: str) -> str:
    return f"{world}__{sensors}__distance.png"


def _new_figure(width_in: float, height_in: float) -> tuple[Any, Any]:
    from matplotlib.figure import Figure  # lazily: the CLI runs without matplotlib

    fig = Figure(figsize=(width_in, height_in), dpi=110, layout="constrained")
    return fig, fig.add_subplot()


def _label(track: Track) -> str:
    length = "" if track.path_length_m is None else f", {track.path_length_m:.1f} m"
    time = "" if track.time_s is None else f", {track.time_s:.0f} s"
    return f"{track.algorithm}: {track.outcome}{length}{time}"


def view_limits(world: World) -> tuple[tuple[float, float], tuple[float, float]]:
    """(east, north) axis limits: the world padded, and never thinner than 2:5 either way."""
    xmin, xmax, ymin, ymax = world.bounds()
    pad = max(1.0, 0.04 * max(xmax - xmin, ymax - ymin))
    east = [ymin - pad, ymax + pad]
    north = [xmin - pad, xmax + pad]
    for thin, wide in ((east, north), (north, east)):
        least = _MIN_ASPECT * (wide[1] - wide[0])
        if thin[1] - thin[0] < least:
            middle = 0.5 * (thin[0] + thin[1])
            thin[0], thin[1] = middle - least / 2, middle + least / 2
    return (east[0], east[1]), (north[0], north[1])


def _world_figure(world: World) -> tuple[Any, Any]:
    """A figure whose axes have the world's proportions, with room for the legend on the right."""
    (e0, e1), (n0, n1) = view_limits(world)
    aspect = (e1 - e0) / (n1 - n0)
    axes_w = min(9.0, 6.0 * aspect) if aspect >= 1.0 else max(2.6, 6.0 * aspect)
    axes_h = axes_w / aspect
    return _new_figure(axes_w + 3.4, axes_h + 1.0)


def draw_world(ax: Any, world: World) -> None:
    """Obstacles filled grey, the boundary outlined, start and goal marked; east right, north up."""
    from matplotlib.patches import Circle, Polygon

    for ob in world.obstacles:
        if isinstance(ob, PolygonObstacle):
            ax.add_patch(Polygon([(y, x) for x, y in ob.points], closed=True,
                                 facecolor="0.7", edgecolor="0.35", linewidth=0.8, zorder=1))
        elif isinstance(ob, CircleObstacle):
            ax.add_patch(Circle((ob.center_y_m, ob.center_x_m), ob.radius_m,
                                facecolor="0.7", edgecolor="0.35", linewidth=0.8, zorder=1))
    if world.boundary is not None:
        ring = [*world.boundary, world.boundary[0]]
        ax.plot([p[1] for p in ring], [p[0] for p in ring], color="0.15", linewidth=1.6,
                zorder=1, label="_boundary")
    ax.plot(world.start.y_m, world.start.x_m, marker="o", markersize=9, color="#2ca02c",
            markeredgecolor="black", linestyle="none", zorder=5, label="start")
    ax.plot(world.goal.y_m, world.goal.x_m, marker="*", markersize=15, color="#d62728",
            markeredgecolor="black", linestyle="none", zorder=5, label="goal")
    east, north = view_limits(world)
    ax.set_xlim(*east)
    ax.set_ylim(*north)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("y east (m)")
    ax.set_ylabel("x north (m)")
    ax.grid(True, linewidth=0.3, alpha=0.5)


def plot_paths(path: Path, world: World, sensors: str, tracks: Sequence[Track],
               optimal_length_m: float | None,
               optimal_points: Sequence[tuple[float, float]]) -> None:
    """``<world>__<sensors>__paths.png``: the world, the optimal path dashed, every algorithm."""
    fig, ax = _world_figure(world)
    draw_world(ax, world)
    if optimal_length_m is not None and optimal_points:
        ax.plot([p[1] for p in optimal_points], [p[0] for p in optimal_points], color="black",
                linestyle="--", linewidth=1.1, zorder=4,
                label=f"shortest path: {optimal_length_m:.1f} m")
    for tr in tracks:
        colour = colour_for(tr.algorithm)
        ax.plot(tr.y_m, tr.x_m, color=colour, linestyle=line_style(tr.algorithm), linewidth=1.5,
                zorder=3, label=_label(tr))
        if tr.outcome in {"collision", "timeout", "error"} and len(tr.x_m):
            ax.plot(tr.y_m[-1], tr.x_m[-1], marker="X", markersize=9, color=colour,
                    markeredgecolor="black", linestyle="none", zorder=6)
    ax.set_title(f"{world.name}: paths ({sensors})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")


def plot_live_run(path: Path, world: World, x_m: FloatArray, y_m: FloatArray, title: str) -> None:
    """One ground-truth track over the world (the SITL demo's picture)."""
    fig, ax = _world_figure(world)
    draw_world(ax, world)
    ax.plot(y_m, x_m, color="tab:red", linewidth=1.6, zorder=3, label="rover (SITL ground truth)")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")


def plot_distance(path: Path, world: World, sensors: str, tracks: Sequence[Track]) -> None:
    """``<world>__<sensors>__distance.png``: distance to goal against time, per algorithm."""
    fig, ax = _new_figure(8.0, 4.5)
    for tr in tracks:
        ax.plot(tr.t_s, tr.dist_to_goal_m, color=colour_for(tr.algorithm),
                linestyle=line_style(tr.algorithm), linewidth=1.5, label=_label(tr))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to goal (m)")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.set_title(f"{world.name}: distance to goal ({sensors})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
