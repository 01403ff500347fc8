"""Trajectory plots (truth, odometry, EKF, obstacles, goal), like Choomuang Figs. 15-17."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from sim import Scenario  # noqa: E402


def draw_world(ax, scenario: Scenario) -> None:  # noqa: ANN001
    for ob in scenario["obstacles"]:
        if ob["type"] == "circle":
            ax.add_patch(Circle((ob["x_m"], ob["y_m"]), ob["radius_m"], color="0.55"))
        elif ob["type"] == "polygon":
            ax.add_patch(Polygon(ob["points_m"], closed=True, color="0.55"))
        else:
            (x1, y1), (x2, y2) = ob["from_m"], ob["to_m"]
            ax.plot([x1, x2], [y1, y2], color="0.3", lw=3)
    g = scenario.data.get("goal")
    if g:
        ax.add_patch(Circle((g["x_m"], g["y_m"]), g["tolerance_m"], fill=False, color="g"))
        ax.plot(g["x_m"], g["y_m"], "g*", ms=14, label="goal")
    x0, y0, _ = scenario.start
    ax.plot(x0, y0, "ko", label="start")


def style(ax, title: str, xlabel: str, ylabel: str, equal: bool = False) -> None:  # noqa: ANN001
    """Labels, title, grid and legend: every plot of ours looks the same."""
    if equal:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def save(fig, path) -> None:  # noqa: ANN001
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def trajectory_png(path: str, scenario: Scenario, truth: list[tuple[float, float]],
                   odo: list[tuple[float, float]], ekf: list[tuple[float, float]],
                   collisions: list[tuple[float, float]], title: str) -> None:
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    draw_world(ax, scenario)
    if truth:
        ax.plot(*zip(*truth, strict=True), "k-", lw=2, label="truth")
    if odo:
        ax.plot(*zip(*odo, strict=True), "r--", lw=1.2, label="odometry only")
    if ekf:
        ax.plot(*zip(*ekf, strict=True), "b-", lw=1.2, label="EKF")
    if collisions:
        ax.plot(*zip(*collisions, strict=True), "rx", ms=12, mew=3, label="collision")
    style(ax, title, "x (m, east)", "y (m, north)", equal=True)
    save(fig, path)
