"""Figures of a coverage run, drawn from plain arrays (so simulated and live runs share them).

`save_coverage_png` is the paper's Fig. 2 (density, sensing disks, trajectories); `save_metrics_png`
is Fig. 3 (H(t) against H_max, then one panel per extra quantity). Matplotlib with the Agg canvas,
no pyplot state, so figures can be drawn from any thread.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from matplotlib.patheffects import withStroke

from groundstation.coverage.density import Density
from groundstation.coverage.domain import Domain

Extent = tuple[float, float, float, float]  # x_min, x_max, y_min, y_max
_OUTLINE = [withStroke(linewidth=3.5, foreground="black", alpha=0.6)]
_HALO = [withStroke(linewidth=3.6, foreground="black", alpha=0.45)]


def robot_colors(n: int) -> list[str]:
    """One colour per robot, the same in every figure; the first five stand out on viridis."""
    palette = ("#e8262a", "#ff8c1a", "#f27fd0", "#19d3e6", "#111111")
    palette += ("#9467bd", "#8c564b", "#bcbd22", "#1f77b4", "#7f7f7f")
    return [palette[i % len(palette)] for i in range(n)]


def density_image(domain: Domain, density: Density, cells: int = 500) -> tuple[Extent, np.ndarray]:
    """φ sampled at cell centres of a grid with about `cells` cells along the longer side of the
    domain's bounding box; NaN (drawn blank) outside the domain and in its keep-out zones.

    Returns the extent and the (rows, cols) image, rows are y from low to high.
    """
    h = max(domain.width, domain.height) / cells
    nx, ny = max(2, round(domain.width / h)), max(2, round(domain.height / h))
    xs = domain.x_min + (np.arange(nx) + 0.5) * domain.width / nx
    ys = domain.y_min + (np.arange(ny) + 0.5) * domain.height / ny
    x, y = np.meshgrid(xs, ys)
    extent = (domain.x_min, domain.x_max, domain.y_min, domain.y_max)
    inside = domain.contains(np.stack([x, y], axis=-1))
    return extent, np.where(inside, density.value(x, y), np.nan)


def _label_spots(points: np.ndarray, reach: float) -> np.ndarray:
    """A spot near each point for its label, greedily away from the points and earlier labels.

    points: (N, 2) data coordinates; reach: distance from a point to its label.
    """
    angles = np.radians([45, 135, -45, -135, 90, -90, 0, 180])
    offsets = reach * np.column_stack([np.cos(angles), np.sin(angles)])
    taken = [*points]
    spots = []
    for p in points:
        candidates = p + offsets
        clearance = np.min(
            np.linalg.norm(candidates[:, None, :] - np.array(taken)[None], axis=2), axis=1
        )
        # First candidate (in the order above) that is nearly as clear as the clearest one.
        best = candidates[np.argmax(clearance >= 0.999 * min(clearance.max(), reach))]
        spots.append(best)
        taken.append(best)
    return np.array(spots)


def save_coverage_png(
    path: str | Path,
    *,
    extent: Extent,
    density: np.ndarray,
    positions: np.ndarray,
    tan_theta: float | np.ndarray,
    t: np.ndarray,
    H: np.ndarray,
    H_max: float,
    rings: tuple[np.ndarray, ...] = (),
) -> None:
    """Top view: density heat map, trajectories, and the sensing disks at the start and the end.

    density: (rows, cols) image over `extent`; positions: (T, N, 3) domain units; t, H: (T,);
    tan_theta: one for all, or one per robot (N,); rings: the domain's boundary (the outer ring,
    then the keep-out zones, drawn hatched).
    Start disks are dashed and faint, end disks solid in the robot's colour; each robot's id is
    written by its end point, and the legend gives its altitude at the start and the end.
    """
    fig = Figure(figsize=(9.0, 6.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x0, x1, y0, y1 = extent
    image = ax.imshow(
        density, origin="lower", extent=extent, cmap="viridis", vmin=0.0, interpolation="bilinear"
    )
    fig.colorbar(image, ax=ax, shrink=0.7, pad=0.02, label="density φ")
    ax.set_facecolor("#d9d9d9")
    for k, ring in enumerate(rings):
        closed = np.vstack([ring, ring[:1]])
        if k:
            ax.fill(*closed.T, fc="#8c8c8c", ec="black", lw=1.2, hatch="//", alpha=0.9)
        else:
            ax.plot(*closed.T, color="white", lw=2.0, path_effects=_OUTLINE)
    tan_each = np.broadcast_to(np.asarray(tan_theta, dtype=float), (positions.shape[1],))
    colors = robot_colors(positions.shape[1])
    ends = positions[-1, :, :2]
    spots = _label_spots(ends, 0.03 * max(x1 - x0, y1 - y0))
    robots = []
    for i, color in enumerate(colors):
        track = positions[:, i]
        start, end = track[0], track[-1]
        ax.add_patch(
            Circle(
                start[:2],
                start[2] * tan_each[i],
                fill=False,
                ec="white",
                lw=1.2,
                ls="--",
                alpha=0.55,
            )
        )
        ax.add_patch(
            Circle(end[:2], end[2] * tan_each[i], fill=False, ec=color, lw=2.2, path_effects=_HALO)
        )
        ax.plot(track[:, 0], track[:, 1], color=color, lw=2.2, path_effects=_OUTLINE)
        ax.plot(*start[:2], "o", ms=9, mfc="none", mec=color, mew=2.2, path_effects=_OUTLINE)
        ax.plot(*end[:2], "o", ms=10, mfc=color, mec="white", mew=1.5)
        ax.text(
            *spots[i],
            str(i),
            ha="center",
            va="center",
            color="white",
            fontsize=11,
            fontweight="bold",
            path_effects=[withStroke(linewidth=3, foreground="black")],
        )
        robots.append(
            Line2D(
                [],
                [],
                color=color,
                lw=2.2,
                marker="o",
                ms=8,
                mec="white",
                label=f"robot {i}: z {start[2]:.2f} → {end[2]:.2f}",
            )
        )
    ax.set(xlim=(x0, x1), ylim=(y0, y1), aspect="equal", xlabel="x", ylabel="y")
    ax.set_title(
        f"t = {t[0]:g} → {t[-1]:g} s    H = {H[0]:.4f} → {H[-1]:.4f}"
        f"  ({100 * H[-1] / H_max:.1f} % of H_max = {H_max:.4f})"
    )
    keys = [
        Line2D([], [], ls="none", marker="o", ms=9, mfc="none", mec="0.3", mew=2, label="start"),
        Line2D([], [], ls="none", marker="o", ms=10, mfc="0.3", mec="white", label="end"),
        Line2D([], [], color="0.3", lw=1.2, ls="--", label="sensing disk at start"),
        Line2D([], [], color="0.3", lw=2.2, label="sensing disk at end"),
    ]
    fig.legend(handles=keys, loc="outside upper center", ncols=4, frameon=False)
    fig.legend(handles=robots, loc="outside lower center", ncols=min(3, len(robots)))
    fig.savefig(path, dpi=130)


@dataclass(frozen=True)
class Panel:
    """An extra panel of the metrics figure: one quantity over time, per robot or swarm-wide."""

    ylabel: str
    values: np.ndarray  # (T,) for the swarm, (T, N) per robot
    reference: float | None = None  # a level drawn as a dashed line (e.g. 0 for a barrier)
    log: bool = False  # logarithmic y axis (for quantities that decay to 0)


def save_metrics_png(
    path: str | Path,
    *,
    t: np.ndarray,
    H: np.ndarray,
    H_max: float | np.ndarray,
    panels: Sequence[Panel] = (),
    marks: Sequence[float] = (),
) -> None:
    """H(t) against H_max (the paper's Fig. 3a), then each extra panel below, same time axis.

    H_max: one value, or one per sample (T,) when the density changed in flight; marks: the
    times it changed, drawn as vertical lines on every panel."""
    rows = 1 + len(panels)
    fig = Figure(figsize=(8.0, 3.0 + 2.3 * len(panels)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    ax = axes[0]
    ax.plot(t, H, color="black", lw=2, label="H(t)")
    h_max_t = np.broadcast_to(np.asarray(H_max, dtype=float), np.shape(t))
    ax.plot(t, h_max_t, color="0.4", ls="--", lw=1.2, drawstyle="steps-post",
            label="H_max = ∫_D φ")  # fmt: skip
    H_max = float(h_max_t[-1])
    for k, mark in enumerate(marks):
        for a in axes:
            a.axvline(mark, color="#d62728", lw=1.2, ls=":",
                      label="density changed" if (k == 0 and a is ax) else None)  # fmt: skip
    ax.set(ylim=(0.0, 1.08 * float(np.nanmax(h_max_t))), ylabel="coverage H",
           title="Coverage performance (eq. 1)")  # fmt: skip
    ax.annotate(
        f"H = {H[-1]:.4f} ({100 * H[-1] / H_max:.1f} %)",
        (t[-1], H[-1]),
        xytext=(-6, -16),
        textcoords="offset points",
        ha="right",
    )
    ratio = ax.secondary_yaxis("right", functions=(lambda h: h / H_max, lambda r: r * H_max))
    ratio.set_ylabel("H / H_max")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    for ax, panel in zip(axes[1:], panels, strict=True):
        values = np.asarray(panel.values, float)
        if values.ndim == 1:
            ax.plot(t, values, color="black", lw=1.8)
        else:
            for i, color in enumerate(robot_colors(values.shape[1])):
                ax.plot(t, values[:, i], color=color, lw=1.8, label=f"robot {i}")
            ax.legend(loc="best", ncols=min(5, values.shape[1]), fontsize=8)
        if panel.reference is not None:
            ax.axhline(panel.reference, color="0.4", ls="--", lw=1.2)
        if panel.log:
            ax.set_yscale("log")
        ax.set_ylabel(panel.ylabel)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.savefig(path, dpi=130)
