"""Traversability of robot-centric elevation maps: two methods behind one interface.

Both take elevation maps ``(B, H, W)`` indexed ``[x_idx, y_idx]`` (NaN = unknown) and return a
traversability in [0, 1] of the same shape (1 = flat ground, 0 = untraversable), NaN wherever the filter
window touches an unknown cell. The planner uses the risk ``1 - traversability``.

- `CnnTraversability`: the small network of elevation_mapping_cupy (docs/DESIGN.md section 4): three dilated 3x3
  convolutions (dilation 1, 2, 3), absolute value, a 1x1 convolution, ``exp(-x)``. Its weights come from a
  LiMo-layout ``.npz`` or elevation_mapping_cupy's ``weights.dat``, from a path or a URL.
- `GeometricTraversability`: slope, step height and roughness of a local plane fit, each normalised by a
  critical value and combined as in grid_map's traversability_estimation; needs no weights and is the
  offline default.
"""

from __future__ import annotations

import functools
import hashlib
import io
import os
import pickle
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from lerobot_limo.planning.config import PlannerConfig

CNN_WEIGHT_SHAPES = {
    "conv1_weight": (4, 1, 3, 3),
    "conv2_weight": (4, 1, 3, 3),
    "conv3_weight": (4, 1, 3, 3),
    "conv_final_weight": (1, 12, 1, 1),
}
# elevation_mapping_cupy's weights.dat is a pickled dict keyed by the torch module names.
_DAT_KEYS = {
    "conv1.weight": "conv1_weight",
    "conv2.weight": "conv2_weight",
    "conv3.weight": "conv3_weight",
    "conv_final.weight": "conv_final_weight",
}
_CACHE_DIR = Path(os.environ.get("LIMO_CACHE", Path.home() / ".cache" / "lerobot_limo"))


def _as_batch(elevation: torch.Tensor) -> torch.Tensor:
    if elevation.dim() == 2:
        elevation = elevation.unsqueeze(0)
    if elevation.dim() != 3:
        raise ValueError(f"elevation must be (B, H, W) or (H, W), got shape {tuple(elevation.shape)}")
    return elevation.float()


class _NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickles dicts of numpy arrays and nothing else (a weights file from a URL must not run code)."""

    _ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("collections", "OrderedDict"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"weights.dat refers to {module}.{name}; only numpy arrays are accepted in a weights file"
        )


def weights_cache_path(url: str) -> Path:
    """Where the weights downloaded from ``url`` are cached: ``<digest of the URL>_<file name>``.

    The digest is SHA-256 (first 16 hex digits), the same in every process; Python's ``hash()`` of a string
    is salted per process, so a name built from it would never be found again.
    """
    name = Path(urllib.parse.urlparse(url).path).name or "weights"
    digest = hashlib.sha256(url.encode("utf-8")).hexdigest()[:16]
    return _CACHE_DIR / "traversability" / f"{digest}_{name}"


def _download(url: str) -> Path:
    """Fetch a weights file once into the local cache. ``hf://<repo_id>/<file>`` uses the Hugging Face hub."""
    if url.startswith("hf://"):
        from huggingface_hub import hf_hub_download

        repo_and_file = url[len("hf://") :]
        parts = repo_and_file.split("/")
        if len(parts) < 3:
            raise ValueError(f"hf:// weights URL must be hf://<owner>/<repo>/<file>, got {url!r}")
        return Path(hf_hub_download(repo_id="/".join(parts[:2]), filename="/".join(parts[2:])))
    target = weights_cache_path(url)
    if not target.exists():
        if os.environ.get("HF_HUB_OFFLINE") == "1":
            raise RuntimeError(
                f"offline mode (HF_HUB_OFFLINE=1): cannot download traversability weights {url}"
            )
        target.parent.mkdir(parents=True, exist_ok=True)
        with urllib.request.urlopen(url, timeout=60) as response:  # noqa: S310 (http(s) only, checked below)
            data = response.read()
        tmp = target.with_suffix(target.suffix + ".part")
        tmp.write_bytes(data)
        tmp.replace(target)
    return target


def load_cnn_weights(source: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read the traversability CNN weights from a path or URL (http(s):// or hf://owner/repo/file).

    Accepts the LiMo ``.npz`` layout (conv1_weight, conv2_weight, conv3_weight, conv_final_weight) and
    elevation_mapping_cupy's ``weights.dat`` (a pickled dict with conv1.weight ... conv_final.weight).
    Returns float32 arrays under the npz key names, shapes checked.
    """
    text = str(source)
    scheme = urllib.parse.urlparse(text).scheme
    if scheme in ("http", "https", "hf"):
        path = _download(text)
    elif scheme in ("", "file"):
        path = Path(urllib.parse.urlparse(text).path if scheme == "file" else text)
    else:
        raise ValueError(f"traversability weights: unsupported URL scheme {scheme!r} in {text!r}")
    if not path.exists():
        raise FileNotFoundError(f"traversability weights file not found: {path}")
    raw = path.read_bytes()
    if raw[:2] == b"PK":  # zip container: numpy .npz
        with np.load(io.BytesIO(raw)) as data:
            weights = {k: np.asarray(data[k]) for k in data.files}
    else:
        try:
            loaded = _NumpyOnlyUnpickler(io.BytesIO(raw)).load()
        except Exception as err:
            raise ValueError(
                f"{path}: neither a .npz nor a pickled elevation_mapping_cupy weights.dat ({err})"
            ) from err
        if not isinstance(loaded, dict):
            raise ValueError(f"{path}: weights.dat must hold a dict, got {type(loaded).__name__}")
        weights = {_DAT_KEYS.get(k, k): np.asarray(v) for k, v in loaded.items()}
    out = {}
    for key, shape in CNN_WEIGHT_SHAPES.items():
        if key not in weights:
            raise KeyError(f"{path}: missing traversability weight {key!r} (found {sorted(weights)})")
        if tuple(weights[key].shape) != shape:
            raise ValueError(f"{path}: {key} has shape {tuple(weights[key].shape)}, expected {shape}")
        out[key] = weights[key].astype(np.float32)
    return out


class CnnTraversability(nn.Module):
    """The elevation_mapping_cupy traversability network (weights loaded, never trained here)."""

    def __init__(self, weights: dict[str, np.ndarray]):
        super().__init__()
        for key in CNN_WEIGHT_SHAPES:
            self.register_buffer(key, torch.from_numpy(np.asarray(weights[key], dtype=np.float32)))

    @classmethod
    def from_source(cls, source: str | os.PathLike) -> CnnTraversability:
        return cls(load_cnn_weights(source))

    @torch.no_grad()
    def forward(self, elevation: torch.Tensor) -> torch.Tensor:
        z = _as_batch(elevation).to(self.conv1_weight.device)
        unknown = torch.isnan(z)
        x = torch.nan_to_num(z, nan=0.0).unsqueeze(1)
        # Zero padding of 3 on every branch; the dilation-1 and -2 outputs are centre-cropped to the
        # dilation-3 output, which has the input's size.
        out1 = F.conv2d(x, self.conv1_weight, padding=3, dilation=1)[..., 2:-2, 2:-2]
        out2 = F.conv2d(x, self.conv2_weight, padding=3, dilation=2)[..., 1:-1, 1:-1]
        out3 = F.conv2d(x, self.conv3_weight, padding=3, dilation=3)
        features = torch.cat([out1, out2, out3], dim=1).abs()
        trav = torch.exp(-F.conv2d(features, self.conv_final_weight)).squeeze(1)
        # An unknown input cell makes every output it reaches unknown (as NaN propagation would).
        m = unknown.float().unsqueeze(1)
        ones = torch.ones(1, 1, 3, 3, device=z.device)
        reach = (
            F.conv2d(m, ones, padding=3, dilation=1)[..., 2:-2, 2:-2]
            + F.conv2d(m, ones, padding=3, dilation=2)[..., 1:-1, 1:-1]
            + F.conv2d(m, ones, padding=3, dilation=3)
        ).squeeze(1)
        return trav.masked_fill(reach > 0, float("nan"))


def _window_sum(z: torch.Tensor, weights: list[float], dim: int) -> torch.Tensor:
    """``sum_j weights[j] * z`` shifted by ``j`` along ``dim`` (a 1-D valid correlation; ``len(weights) - 1``
    fewer entries along ``dim``)."""
    size = z.shape[dim] - len(weights) + 1
    out = z.narrow(dim, 0, size) * weights[0]
    for shift, weight in enumerate(weights[1:], start=1):
        if weight:
            out.add_(z.narrow(dim, shift, size), alpha=weight)
    return out


def _window_extreme(z: torch.Tensor, size: int, combine) -> torch.Tensor:
    """``combine`` (torch.maximum, torch.minimum, torch.logical_or) over ``size x size`` windows of the last
    two dims of ``z`` (valid windows: ``size - 1`` fewer entries along each), as two separable 1-D passes
    (an order of magnitude faster on a CPU than max_pool2d, which has no separable path)."""
    for dim in (-2, -1):
        length = z.shape[dim] - size + 1
        out = z.narrow(dim, 0, length)
        for shift in range(1, size):
            out = combine(out, z.narrow(dim, shift, length))
        z = out
    return z


def square_window(z: torch.Tensor, radius: int, combine) -> torch.Tensor:
    """``combine`` (torch.maximum or torch.logical_or) over the ``(2 radius + 1)^2`` window around every cell
    of the last two dims of ``z``, the same size as ``z``; cells off the map take no part (max_pool2d with
    ``padding=radius``). A boolean ``z`` with torch.logical_or is a square dilation."""
    fill = False if z.dtype == torch.bool else float("-inf")
    return _window_extreme(F.pad(z, (radius,) * 4, value=fill), 2 * radius + 1, combine)


class GeometricTraversability(nn.Module):
    """Slope, step and roughness traversability (grid_map traversability_estimation style).

    Per cell: slope = angle of the least-squares plane over a square window; step = highest minus lowest
    cell in a window; roughness = RMS residual of the plane fit. Each is divided by its critical value;
    a cell reaching any critical value is untraversable (0), otherwise traversability is
    ``1 - (w_slope s_slope + w_step s_step + w_rough s_rough)``.
    """

    def __init__(self, config: PlannerConfig | None = None):
        super().__init__()
        self.config = config or PlannerConfig()

    def _plane_fit(self, z_pad: torch.Tensor, half: int, pad: int, res: float):
        """Plane gradient (gx, gy) and residual variance over a (2 half + 1)^2 window.

        The window sums of 1, x and y are separable (an outer product of a row and a column weight), so
        they are taken as two 1-D passes of shifted adds: 2k instead of k^2 terms per cell, and no float64
        conv2d (PyTorch's slow fallback on a CPU, most of the labeller's map preparation before)."""
        k = 2 * half + 1
        offsets = [(i - half) * res for i in range(k)]
        ones = [1.0] * k
        n = float(k * k)
        sxx = k * sum(o * o for o in offsets)
        crop = pad - half
        zc = z_pad[:, 0, crop : z_pad.shape[-2] - crop, crop : z_pad.shape[-1] - crop]
        rows = _window_sum(zc, ones, dim=-2)  # the x offset runs along dim -2 (the map's [x_idx, y_idx])
        rows_x = _window_sum(zc, offsets, dim=-2)
        mean = _window_sum(rows, ones, dim=-1) / n
        gx = _window_sum(rows_x, ones, dim=-1) / sxx
        gy = _window_sum(rows, offsets, dim=-1) / sxx
        sq = _window_sum(_window_sum(zc * zc, ones, dim=-2), ones, dim=-1)
        # Residual variance of the fit: var(z) minus what the plane explains (x, y, 1 are orthogonal on a
        # symmetric window).
        var = sq / n - mean**2 - (gx**2 + gy**2) * sxx / n
        return gx, gy, var.clamp_min(0.0)

    @torch.no_grad()
    def forward(self, elevation: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        # float64: the roughness is a square root of a difference of sums of squares.
        z = _as_batch(elevation).double()
        unknown = torch.isnan(z)
        # Centre heights per map so the sums of squares keep their precision.
        filled = torch.nan_to_num(z, nan=0.0)
        count = (~unknown).sum(dim=(1, 2), keepdim=True).clamp_min(1)
        centre = filled.sum(dim=(1, 2), keepdim=True) / count
        filled = torch.where(unknown, centre, z) - centre
        half_max = max(cfg.slope_window_cells, cfg.step_window_cells, cfg.roughness_window_cells)
        # Replicate padding: the map edge is not a step.
        z_pad = F.pad(filled.unsqueeze(1), (half_max,) * 4, mode="replicate")
        res = cfg.map_resolution_m

        gx, gy, _ = self._plane_fit(z_pad, cfg.slope_window_cells, half_max, res)
        slope = torch.atan(torch.hypot(gx, gy))
        _, _, var = self._plane_fit(z_pad, cfg.roughness_window_cells, half_max, res)
        roughness = var.sqrt()
        hs = cfg.step_window_cells
        crop = half_max - hs
        zs = z_pad[:, 0, crop : z_pad.shape[-2] - crop, crop : z_pad.shape[-1] - crop]
        step = _window_extreme(zs, 2 * hs + 1, torch.maximum) - _window_extreme(zs, 2 * hs + 1, torch.minimum)

        s_slope = slope / cfg.slope_critical_rad
        s_step = step / cfg.step_critical_m
        s_rough = roughness / cfg.roughness_critical_m
        risk = cfg.slope_weight * s_slope + cfg.step_weight * s_step + cfg.roughness_weight * s_rough
        critical = (s_slope >= 1) | (s_step >= 1) | (s_rough >= 1)
        trav = torch.where(critical, torch.zeros_like(risk), 1.0 - risk.clamp(0.0, 1.0))
        reach = square_window(unknown, half_max, torch.logical_or)
        return trav.float().masked_fill(reach, float("nan"))


@functools.lru_cache(maxsize=4)
def _cached_cnn_weights(source: str) -> dict[str, np.ndarray]:
    return load_cnn_weights(source)


def make_traversability(config: PlannerConfig) -> nn.Module:
    """The traversability filter the config asks for (CNN weights are read once per source and process)."""
    if config.traversability_method == "cnn":
        return CnnTraversability(_cached_cnn_weights(str(config.traversability_weights)))
    return GeometricTraversability(config)


def risk_map(
    elevation: torch.Tensor, config: PlannerConfig, filter_module: nn.Module | None = None
) -> torch.Tensor:
    """Risk ``1 - traversability`` of elevation maps ``(B, H, W)``; NaN where unknown."""
    module = filter_module if filter_module is not None else make_traversability(config)
    if isinstance(module, CnnTraversability):
        module = module.to(elevation.device)
    return 1.0 - module(elevation)


__all__ = [
    "CNN_WEIGHT_SHAPES",
    "CnnTraversability",
    "GeometricTraversability",
    "load_cnn_weights",
    "make_traversability",
    "risk_map",
]
