"""Evaluation plots: success and SPL against goal distance per method, and a gallery of frames.

The gallery shows, per frame, the camera image with every path projected through the camera model (when
the camera is known, `lerobot_limo.evaluation.projection`) beside a bird's-eye view of the ground-truth
risk map (x forward drawn up, y left drawn left; dark = obstacle) with the goals, each method's paths, the
dataset's paths and the oracle planner's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from lerobot_limo import dataset_schema as schema
from lerobot_limo.evaluation.core import GOAL_SETS, EvalResults, GalleryFrame
from lerobot_limo.evaluation.projection import CameraProjection

_FIXED_STYLES = {
    "straight_line": ("tab:gray", "--"),
    "recorded": ("limegreen", "-"),
    "labels": ("black", "--"),
    "planner": ("darkorange", ":"),
}
_POLICY_COLOURS = ("tab:blue", "tab:red", "tab:purple", "tab:olive", "tab:cyan", "tab:brown")


def method_styles(names: Sequence[str]) -> dict[str, tuple[str, str]]:
    """A (colour, line style) per method: fixed for the baselines, a palette for the others."""
    styles, k = {}, 0
    for name in names:
        if name in _FIXED_STYLES:
            styles[name] = _FIXED_STYLES[name]
        else:
            styles[name] = (_POLICY_COLOURS[k % len(_POLICY_COLOURS)], "-")
            k += 1
    return styles


def _figure(**kwargs):
    """A matplotlib Figure outside pyplot: drawing and saving it picks no process-wide backend (a caller's
    notebook or GUI keeps its own)."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def distance_bins(shortest_m: np.ndarray, bin_m: float = 1.0) -> np.ndarray:
    """Bin edges of ``bin_m`` from 0 up to the farthest goal."""
    top = max(float(np.max(shortest_m)) if len(shortest_m) else bin_m, bin_m)
    return np.arange(0.0, np.ceil(top / bin_m) * bin_m + 1e-9, bin_m)


def plot_success_spl_vs_distance(out_path: str | Path, results: EvalResults, bin_m: float = 1.0) -> Path:
    """Success % and SPL % per bin of geodesic start-to-goal distance, per method, for each goal set."""
    rec = results.records
    edges = distance_bins(rec.shortest_m[rec.kept], bin_m)
    centres = (edges[:-1] + edges[1:]) / 2
    styles = method_styles(list(results.method_labels))
    fig = _figure(figsize=(11, 4 * len(GOAL_SETS)))
    axes = fig.subplots(len(GOAL_SETS), 2, squeeze=False)
    for r, spec in enumerate(GOAL_SETS):
        in_set = np.isin(rec.source, spec.sources) & rec.kept
        which = np.digitize(rec.shortest_m, edges[1:-1]) if len(edges) > 2 else np.zeros(len(rec.source), int)
        for name in results.goal_sets[spec.key].methods:
            s = rec.scores[name]
            chosen = in_set & s.scored
            succ, spl = [], []
            for b in range(len(centres)):
                m = chosen & (which == b)
                succ.append(100 * s.success[m].mean() if m.any() else np.nan)
                spl.append(100 * s.spl[m].mean() if m.any() else np.nan)
            colour, style = styles[name]
            label = results.method_labels[name]
            axes[r, 0].plot(centres, succ, style, marker="o", color=colour, label=label)
            axes[r, 1].plot(centres, spl, style, marker="o", color=colour, label=label)
        counts = [int((in_set & (which == b)).sum()) for b in range(len(centres))]
        for c, metric in enumerate(("success %", "SPL %")):
            ax = axes[r, c]
            ax.set_title(f"{spec.label}: {metric} by goal distance")
            ax.set_xlabel("geodesic start-to-goal distance (m); goals per bin in brackets")
            ax.set_xticks(
                centres,
                [f"{lo:g}-{hi:g}\n({n})" for lo, hi, n in zip(edges, edges[1:], counts, strict=False)],
            )
            ax.set_ylim(-3, 103)
            ax.grid(alpha=0.3)
        axes[r, 1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    return out_path


def _used_slots(frame: GalleryFrame) -> list[int]:
    return [int(s) for s in np.nonzero(frame.sources >= 0)[0]]


def _draw_image(ax, frame: GalleryFrame, camera: CameraProjection | None, styles, labels, resolution_m):
    ax.imshow(np.clip(frame.image.transpose(1, 2, 0), 0, 1))
    ax.axis("off")
    if camera is None:
        ax.set_title(f"frame {frame.index}: {frame.camera_key} (camera unknown: no projection)", fontsize=9)
        return
    h, w = frame.image.shape[1:]
    if (camera.height, camera.width) != (h, w):
        camera = camera.resized(h, w)
    for s in _used_slots(frame):
        for name, paths in frame.paths.items():
            pts = camera.ground_points(paths[s, :, :2], frame.elevation, resolution_m)
            uv, ok = camera.project(pts)
            uv = np.where(ok[:, None], uv, np.nan)
            colour, style = styles[name]
            ax.plot(uv[:, 0], uv[:, 1], style, color=colour, lw=1.5)
        uv, ok = camera.project(
            camera.ground_points(frame.goals[s : s + 1, :2], frame.elevation, resolution_m)
        )
        if ok[0]:
            star = "limegreen" if frame.sources[s] == schema.SOURCE_TELEOP else "black"
            ax.plot(uv[0, 0], uv[0, 1], "*", color=star, ms=11, mec="white")
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_title(f"frame {frame.index}: {frame.camera_key}, paths projected on the ground", fontsize=9)


def _draw_map(ax, frame: GalleryFrame, styles, resolution_m):
    from matplotlib.patches import Rectangle

    n = frame.risk.shape[-1]
    half = n * resolution_m / 2
    shown = np.where(frame.obstacle, 1.0, np.nan_to_num(frame.risk, nan=0.5) * 0.6)
    # x (forward) drawn up, y (left) drawn left: flip both grid axes, then imshow with that extent.
    ax.imshow(np.flip(shown, axis=(0, 1)), extent=(half, -half, -half, half), cmap="Greys", vmin=0, vmax=1)
    for s in _used_slots(frame):
        for name, paths in frame.paths.items():
            colour, style = styles[name]
            ax.plot(paths[s, :, 1], paths[s, :, 0], style, color=colour, lw=1.4, alpha=0.9)
        g = frame.goals[s]
        star = "limegreen" if frame.sources[s] == schema.SOURCE_TELEOP else "black"
        ax.plot(g[1], g[0], "*", color=star, ms=12, mec="grey")
    ax.plot(0, 0, "o", color="tab:cyan", ms=6)
    ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, ec="grey", lw=0.8))
    # Goals may lie beyond the 8 m map (the D_GEO Gaussian is centred 5 m ahead): widen the view to them.
    reach = frame.goals[frame.sources >= 0]
    y_lim = max(half, float(np.abs(reach[:, 1]).max()) + 0.5) if len(reach) else half
    x_top = max(half, float(reach[:, 0].max()) + 0.5) if len(reach) else half
    ax.set_xlim(y_lim, -y_lim)
    ax.set_ylim(-half, x_top)
    ax.set_aspect("equal")
    ax.set_xlabel("y (m, left)")
    ax.set_ylabel("x (m, forward)")
    ax.set_title("ground-truth risk (black = obstacle), goals *, 5 s paths", fontsize=9)


def render_gallery(
    out_path: str | Path,
    frames: Sequence[GalleryFrame],
    method_labels: Mapping[str, str],
    cameras: Mapping[int, CameraProjection] | None = None,
    resolution_m: float = 0.04,
    title: str | None = None,
) -> Path:
    """One row per frame: camera image with projected paths (``cameras[episode]`` when known) and the
    bird's-eye view. ``method_labels`` orders and names the methods drawn."""
    from matplotlib.lines import Line2D

    styles = method_styles(list(method_labels))
    rows = max(len(frames), 1)
    fig = _figure(figsize=(11, 4.4 * rows))
    axes = fig.subplots(rows, 2, squeeze=False)
    for r, frame in enumerate(frames):
        camera = (cameras or {}).get(frame.episode)
        _draw_image(axes[r, 0], frame, camera, styles, method_labels, resolution_m)
        _draw_map(axes[r, 1], frame, styles, resolution_m)
    if not frames:
        for ax in axes[0]:
            ax.axis("off")
        axes[0, 0].set_title("no frames to show")
    handles = [
        Line2D([], [], color=styles[name][0], ls=styles[name][1], label=method_labels[name])
        for name in method_labels
    ] + [
        Line2D([], [], color="limegreen", marker="*", ls="", label="teleop goal"),
        Line2D([], [], color="black", marker="*", ls="", label="geometric goal"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    return out_path
