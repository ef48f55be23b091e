"""A PNG grid of evaluation frames: camera image, risk map with goals, predicted paths and references."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from lerobot_limo import dataset_schema as schema

_METHOD_COLOURS = ("tab:blue", "tab:red", "tab:purple", "tab:olive")


def render_frames(
    out_path: str | Path,
    images: torch.Tensor,
    risk: torch.Tensor,
    goals: torch.Tensor,
    sources: torch.Tensor,
    labels: torch.Tensor,
    predictions: dict[str, torch.Tensor],
    rows: Sequence[int],
    oracle_paths: torch.Tensor | None = None,
    resolution_m: float = 0.04,
    title: str | None = None,
) -> Path:
    """One row per frame in ``rows``: the image ``(F, 3, H, W)`` and the robot-centric risk map ``(F, N, N)``
    (x forward drawn up, y left drawn left) with every used goal slot, its label (recorded teleop path:
    green, planner label: black dashed), the oracle plan (grey dotted) and each policy's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(rows)
    n = risk.shape[-1]
    half = n * resolution_m / 2
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 4.2 * len(rows)), squeeze=False)
    for r, f in enumerate(rows):
        ax_img, ax_map = axes[r]
        ax_img.imshow(images[f].permute(1, 2, 0).clamp(0, 1).numpy())
        ax_img.set_title(f"frame {f}: front camera")
        ax_img.axis("off")
        # x (forward) drawn up, y (left) drawn left: flip both grid axes, then imshow with that extent.
        ax_map.imshow(
            np.flip(risk[f].numpy(), axis=(0, 1)),
            extent=(half, -half, -half, half),
            origin="upper",
            cmap="Greys",
            vmin=0,
            vmax=1,
        )
        used = torch.nonzero(sources[f] >= 0).flatten().tolist()
        for s in used:
            colour = "limegreen" if int(sources[f, s]) == schema.SOURCE_TELEOP else "black"
            style = "-" if int(sources[f, s]) == schema.SOURCE_TELEOP else "--"
            path = labels[f, s]
            ax_map.plot(path[:, 1], path[:, 0], style, color=colour, lw=1.6)
            if oracle_paths is not None:
                o = oracle_paths[f, s]
                ax_map.plot(o[:, 1], o[:, 0], ":", color="darkorange", lw=1.4)
            for i, pred in enumerate(predictions.values()):
                p = pred[f, s]
                ax_map.plot(p[:, 1], p[:, 0], "-", color=_METHOD_COLOURS[i % 4], lw=1.2, alpha=0.9)
            g = goals[f, s]
            ax_map.plot(g[1], g[0], "*", color=colour, ms=12, mec="grey")
        ax_map.plot(0, 0, "o", color="tab:cyan", ms=6)
        ax_map.add_patch(plt.Rectangle((-half, -half), 2 * half, 2 * half, fill=False, ec="grey", lw=0.8))
        # Goals may lie beyond the 8 m map (the D_GEO Gaussian is centred 5 m ahead): widen the view to them.
        reach = goals[f][sources[f] >= 0]
        y_lim = max(half, float(reach[:, 1].abs().max()) + 0.5) if len(reach) else half
        x_top = max(half, float(reach[:, 0].max()) + 0.5) if len(reach) else half
        ax_map.set_xlim(y_lim, -y_lim)
        ax_map.set_ylim(-half, x_top)
        ax_map.set_aspect("equal")
        ax_map.set_xlabel("y (m, left)")
        ax_map.set_ylabel("x (m, forward)")
        ax_map.set_title("risk on the true map (dark = obstacle), goals *, 5 s paths")
    handles = [
        plt.Line2D([], [], color="limegreen", label="recorded path (teleop goal *)"),
        plt.Line2D([], [], color="black", ls="--", label="planner label (geometric goal *)"),
        plt.Line2D([], [], color="darkorange", ls=":", label="oracle planner (true map)"),
    ] + [plt.Line2D([], [], color=_METHOD_COLOURS[i % 4], label=name) for i, name in enumerate(predictions)]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path
