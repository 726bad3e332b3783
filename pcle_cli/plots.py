"""Matplotlib figures of a run (the 3-D tip path, CR over time, clearance over time) and figure-file helpers.

Uses the non-interactive Agg backend, imported when a figure is drawn (checking a figure
path does not import matplotlib); every figure function writes one file atomically and
returns its path.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.atomic import check_output_file, replace_file_atomic

#: Figure file types pcle writes (matplotlib's Agg, PDF, PS and SVG backends; pgf needs LaTeX, so it is left out).
PLOT_SUFFIXES: tuple[str, ...] = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff",
                                  ".webp")

from pcle_cli.atomic import write_bytes_atomic  # noqa: E402


def check_plot_path(path: str | Path, *, option: str) -> Path:
    """Refuse a figure path before any work: unknown file type, a folder, a path under a file, no folder."""
    return check_output_file(path, option=option, suffixes=PLOT_SUFFIXES, what="figure file")


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, *, dpi: int = 110, tight: bool = True) -> Path:
    """Lay out, write ``fig`` to ``path`` atomically (format from the suffix) and release it."""
    plt = pyplot()
    try:
        if tight:
            fig.tight_layout()
        replace_file_atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi))
    finally:
        plt.close(fig)
    return Path(path)


def draw_aside(draw: Callable[..., Path], *args: Any) -> Callable[[], Path]:
    """Start ``draw(*args)`` (a figure function) in a forked process; return the wait for its path.

    A study's client draws its figure after the last job, with both CPUs idle and its own
    analysis still to run: drawn beside the analysis, the figure (about 1.6 s with
    matplotlib's import) costs no wall time (issue 15, seventeenth round). The child writes
    the same file the caller would (atomically, as every figure function does). Where ``fork``
    is not available, or other threads run in this process (a forked copy of a threaded
    process can deadlock), or the child dies, the figure is drawn here when waited for. An
    exception of ``draw`` is raised by the wait, in either case.
    """
    import multiprocessing
    import threading

    if "fork" not in multiprocessing.get_all_start_methods() or threading.active_count() > 1:
        return lambda: draw(*args)
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork"))
    future = pool.submit(draw, *args)

    def wait() -> Path:
        try:
            return future.result()
        except BrokenProcessPool:
            return draw(*args)
        finally:
            pool.shutdown(wait=True)

    return wait


def label_3d_axes(ax: Any, x: str = "x [mm]", y: str = "y [mm]", z: str = "z [mm]") -> None:
    """Axis labels of a 3-D axes, each clear of its tick labels (at most five ticks per axis)."""
    from matplotlib.ticker import MaxNLocator

    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel(x, labelpad=8)
    ax.set_ylabel(y, labelpad=8)
    ax.set_zlabel(z, labelpad=12)
    ax.tick_params(axis="z", pad=4)


def _save(fig: Any, path: Path) -> Path:
    return save_figure(fig, path)


def path3d(path: Path, tip_p_m: np.ndarray, title: str, waypoints_m: np.ndarray | None = None) -> Path:
    """The probe tip path in 3-D (mm), with the task path's vertices when given."""
    plt = pyplot()
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    p = np.asarray(tip_p_m) * 1e3
    if p.size:
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.8, color="tab:blue", label="tip")
    if waypoints_m is not None and len(waypoints_m):
        w = np.asarray(waypoints_m) * 1e3
        z0 = float(np.median(p[:, 2])) if p.size else 0.0
        ax.plot(w[:, 0], w[:, 1], np.full(len(w), z0), "--", color="tab:gray", lw=0.8, label="task path")
    label_3d_axes(ax)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def cr_over_time(path: Path, t_s: np.ndarray, cr: np.ndarray, t1: float, t2: float, title: str) -> Path:
    """CR of every frame over time, with the T1 and T2 thresholds."""
    fig, ax = pyplot().subplots(figsize=(7, 3.2))
    ax.plot(t_s, cr, lw=0.7, color="tab:blue", label="CR")
    ax.axhline(t2, color="tab:green", ls="--", lw=0.8, label=f"T2 = {t2:.2f} (in focus)")
    ax.axhline(t1, color="tab:red", ls="--", lw=0.8, label=f"T1 = {t1:.2f} (out of range)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("CR")
    ax.set_ylim(0, max(0.8, float(np.nanmax(cr)) + 0.05) if len(cr) else 0.8)
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def clearance_over_time(path: Path, t_s: np.ndarray, clearance_m: np.ndarray, focus_um: float, title: str) -> Path:
    """Probe-to-tissue clearance (ground truth) over time, with the focus distance and contact."""
    fig, ax = pyplot().subplots(figsize=(7, 3.2))
    ax.plot(t_s, np.asarray(clearance_m) * 1e6, lw=0.7, color="tab:purple", label="clearance (truth)")
    ax.axhline(focus_um, color="tab:green", ls="--", lw=0.8, label=f"focus distance {focus_um:.0f} um")
    ax.axhline(0.0, color="tab:red", lw=1.0, label="contact")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("clearance [um]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def mosaic_panels(path: Path, panels: list[dict], title: str, outline_m: np.ndarray | None = None,
                  dpi: int = 110, limits_mm: tuple[float, float, float, float] | None = None) -> Path:
    """Mosaics side by side: each panel a ``title``, an ``image`` (grey uint8 or RGB) and an ``extent_mm``.

    With ``extent_mm`` (x0, x1, y0, y1) the panel is drawn in tissue millimetres with y up (image
    rows run along +y), and ``outline_m`` (the task path's vertices, closed) is drawn over it
    dashed; without it, in pixels with row 0 at the top. ``limits_mm`` (x0, x1, y0, y1) widens the
    window, so that figures drawn separately show the same tissue.
    """
    n = max(1, len(panels))
    fig, axes = pyplot().subplots(1, n, figsize=(4.6 * n, 4.8), squeeze=False)
    boxes = [p["extent_mm"] for p in panels if p.get("extent_mm") is not None]
    if limits_mm is not None:  # a window shared with other figures
        boxes.append(tuple(limits_mm))
    if outline_m is not None and len(outline_m) and boxes:
        o = np.asarray(outline_m) * 1e3
        boxes.append((o[:, 0].min(), o[:, 0].max(), o[:, 1].min(), o[:, 1].max()))
    lims = None
    if boxes:
        b = np.asarray(boxes, dtype=float)
        pad = 0.03 * max(b[:, 1].max() - b[:, 0].min(), b[:, 3].max() - b[:, 2].min())
        lims = (b[:, 0].min() - pad, b[:, 1].max() + pad, b[:, 2].min() - pad, b[:, 3].max() + pad)
    for ax, panel in zip(axes[0], panels):
        img = panel["image"]
        extent = panel.get("extent_mm")
        kw = {"cmap": "gray", "vmin": 0, "vmax": 255} if img.ndim == 2 else {}
        if extent is not None:
            ax.imshow(img, origin="lower", extent=extent, interpolation="nearest", **kw)
            if outline_m is not None and len(outline_m):
                v = np.vstack([outline_m, outline_m[:1]]) * 1e3
                ax.plot(v[:, 0], v[:, 1], "--", color="tab:orange", lw=0.9, label="task path")
                ax.legend(loc="upper right", fontsize=7)
            ax.set_xlabel("x [mm]")
            ax.set_ylabel("y [mm]")
            if lims is not None:  # the same tissue window in every panel
                ax.set_xlim(lims[0], lims[1])
                ax.set_ylim(lims[2], lims[3])
            ax.set_aspect("equal")
            ax.set_facecolor("black")
        else:
            ax.imshow(img, interpolation="nearest", **kw)
            ax.set_xlabel("x [px]")
            ax.set_ylabel("y [px]")
        ax.set_title(panel["title"], fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    pyplot().close(fig)
    return write_bytes_atomic(path, buf.getvalue())  # a user's file: never half-written
