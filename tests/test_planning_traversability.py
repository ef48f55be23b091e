"""Traversability (CNN and geometric), risk -> cost mapping, obstacle grid and footprint costs."""

import functools
import http.server
import math
import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_limo.planning import (
    CnnTraversability,
    GeometricTraversability,
    PlannerConfig,
    cost_map_from_risk,
    footprint_cost_exact,
    footprint_cost_lookup,
    footprint_cost_maps,
    footprint_offsets,
    load_cnn_weights,
    obstacle_grid,
    prepare_maps,
    risk_to_cost,
)

# The released elevation_mapping_cupy filter weights in the LiMo .npz layout (tests/data/README.md).
CNN_WEIGHTS = Path(__file__).resolve().parent / "data" / "traversability_cnn_weights.npz"


def _random_weights(seed=0):
    rng = np.random.default_rng(seed)
    return {
        "conv1_weight": rng.normal(0, 0.2, (4, 1, 3, 3)).astype(np.float32),
        "conv2_weight": rng.normal(0, 0.2, (4, 1, 3, 3)).astype(np.float32),
        "conv3_weight": rng.normal(0, 0.2, (4, 1, 3, 3)).astype(np.float32),
        "conv_final_weight": np.abs(rng.normal(1, 0.5, (1, 12, 1, 1))).astype(np.float32),
    }


def _loop_reference_cnn(z: np.ndarray, w: dict) -> np.ndarray:
    """Plain-loop elevation_mapping_cupy filter: centred 3x3 taps at dilation d, zero outside the map."""
    h, wd = z.shape
    out = np.zeros((h, wd))
    branches = [(w["conv1_weight"], 1), (w["conv2_weight"], 2), (w["conv3_weight"], 3)]
    for i in range(h):
        for j in range(wd):
            feats = []
            for kernel, d in branches:
                for o in range(4):
                    acc = 0.0
                    for a in range(3):
                        for b in range(3):
                            ii, jj = i + (a - 1) * d, j + (b - 1) * d
                            v = z[ii, jj] if 0 <= ii < h and 0 <= jj < wd else 0.0
                            acc += kernel[o, 0, a, b] * v
                    feats.append(abs(acc))
            out[i, j] = math.exp(-sum(w["conv_final_weight"][0, c, 0, 0] * f for c, f in enumerate(feats)))
    return out


def test_cnn_matches_plain_loop_reference_with_released_weights():
    weights = load_cnn_weights(CNN_WEIGHTS)
    rng = np.random.default_rng(1)
    z = np.cumsum(rng.normal(0, 0.03, (18, 16)), axis=0).astype(np.float32)
    z[5:7, 9] = np.nan
    ref = _loop_reference_cnn(z, weights)
    got = CnnTraversability(weights)(torch.from_numpy(z))[0].numpy()
    assert got.shape == z.shape
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    finite = np.isfinite(ref)
    assert finite.sum() > 100
    np.testing.assert_allclose(got[finite], ref[finite], rtol=1e-4, atol=1e-6)
    # A flat map (away from the zero-padded border) is fully traversable.
    flat = CnnTraversability(weights)(torch.full((1, 20, 20), 0.7))[0]
    assert torch.allclose(flat[3:-3, 3:-3], torch.ones(14, 14))


def test_weights_dat_pickle_loads_like_npz_and_rejects_code(tmp_path):
    w = _random_weights()
    dat = tmp_path / "weights.dat"
    names = {"conv1_weight": "conv1.weight", "conv2_weight": "conv2.weight"}
    names |= {"conv3_weight": "conv3.weight", "conv_final_weight": "conv_final.weight"}
    with open(dat, "wb") as f:
        pickle.dump({names[k]: v for k, v in w.items()}, f)
    npz = tmp_path / "w.npz"
    np.savez(npz, **w)
    for source in (dat, npz, f"file://{npz}"):
        loaded = load_cnn_weights(source)
        for k in w:
            np.testing.assert_array_equal(loaded[k], w[k])

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    bad = tmp_path / "evil.dat"
    bad.write_bytes(pickle.dumps({"conv1.weight": Evil()}))
    with pytest.raises(ValueError, match="only numpy arrays"):
        load_cnn_weights(bad)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, **{**w, "conv3_weight": np.zeros((4, 1, 5, 5), np.float32)})
    with pytest.raises(ValueError, match="conv3_weight"):
        load_cnn_weights(wrong)
    with pytest.raises(FileNotFoundError, match="nowhere.npz"):
        load_cnn_weights(tmp_path / "nowhere.npz")
    with pytest.raises(ValueError, match="traversability_weights"):
        PlannerConfig(traversability_method="cnn")


def test_downloaded_weights_are_found_in_the_cache_by_another_process(tmp_path, monkeypatch):
    """A URL's weights are downloaded once: a later process (another hash seed) finds them offline."""
    from lerobot_limo.planning import traversability

    served = tmp_path / "served"
    served.mkdir()
    (served / "weights.npz").write_bytes(CNN_WEIGHTS.read_bytes())
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(served))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)  # a free local port
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}/weights.npz"
    cache = tmp_path / "cache"
    monkeypatch.setattr(traversability, "_CACHE_DIR", cache)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    try:
        downloaded = load_cnn_weights(url)
    finally:
        server.shutdown()
        server.server_close()
    assert [p.name for p in (cache / "traversability").iterdir()] == [
        traversability.weights_cache_path(url).name
    ]
    # The server is gone and downloads are off: only a cache hit can load the weights. Python's hash() of a
    # string is salted per process, so the child runs with a hash seed other than this process's.
    seed = "1" if os.environ.get("PYTHONHASHSEED") != "1" else "2"
    child = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from lerobot_limo.planning.traversability import load_cnn_weights; "
            "w = load_cnn_weights(sys.argv[1]); print(float(w['conv1_weight'].sum()))",
            url,
        ],
        env={**os.environ, "LIMO_CACHE": str(cache), "HF_HUB_OFFLINE": "1", "PYTHONHASHSEED": seed},
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert child.returncode == 0, child.stderr[-2000:]
    assert float(child.stdout.split()[-1]) == pytest.approx(float(downloaded["conv1_weight"].sum()))


def test_geometric_traversability_flat_slope_step_roughness_and_unknown():
    cfg = PlannerConfig()
    geo = GeometricTraversability(cfg)
    n = 40
    x = (torch.arange(n) * cfg.map_resolution_m).view(n, 1).expand(n, n)
    flat = geo(torch.zeros(1, n, n) + 0.4)[0]
    assert torch.allclose(flat, torch.ones_like(flat))
    # A tilted plane: the fit recovers its angle exactly, it has no roughness, and the step term sees the
    # height change across its window.
    angle = 0.3
    tilted = geo((x * math.tan(angle)).unsqueeze(0))[0]
    rise = 2 * cfg.step_window_cells * cfg.map_resolution_m * math.tan(angle)
    expected = (
        1 - cfg.slope_weight * angle / cfg.slope_critical_rad - cfg.step_weight * rise / cfg.step_critical_m
    )
    assert torch.allclose(tilted[5:-5, 5:-5], torch.full((n - 10, n - 10), expected), atol=1e-4)
    steep = geo((x * math.tan(cfg.slope_critical_rad + 0.05)).unsqueeze(0))[0]
    assert (steep[5:-5, 5:-5] == 0).all()
    # A 0.25 m step (above the 0.2 m critical value) is untraversable near its edge, flat far from it.
    step = torch.zeros(1, n, n)
    step[:, 20:, :] = 0.25
    t = geo(step)[0]
    assert (t[18:22] == 0).all() and torch.allclose(t[:15], torch.ones(15, n))
    # Unknown cells make every cell whose window touches them unknown, and nothing else.
    z = torch.zeros(1, n, n)
    z[0, 20, 20] = float("nan")
    t = geo(z)[0]
    half = max(cfg.slope_window_cells, cfg.step_window_cells, cfg.roughness_window_cells)
    assert torch.isnan(t[20 - half : 21 + half, 20 - half : 21 + half]).all()
    assert int(torch.isnan(t).sum()) == (2 * half + 1) ** 2


def _reference_geometric(z: np.ndarray, cfg: PlannerConfig, i: int, j: int) -> float:
    """Traversability of cell (i, j) of a map without unknown cells, from its windows one at a time: a
    least-squares plane (numpy lstsq) over the slope and roughness windows, max - min over the step
    window, the map's edge replicated."""
    res = cfg.map_resolution_m
    padded = np.pad(z, 10, mode="edge")

    def window(half):
        return padded[i + 10 - half : i + 11 + half, j + 10 - half : j + 11 + half]

    def plane_fit(half):
        offsets = (np.arange(2 * half + 1) - half) * res
        ox, oy = np.meshgrid(offsets, offsets, indexing="ij")
        design = np.stack([np.ones(ox.size), ox.ravel(), oy.ravel()], axis=1)
        values = window(half).ravel()
        coef, *_ = np.linalg.lstsq(design, values, rcond=None)
        return coef, np.mean((values - design @ coef) ** 2)

    (_, gx, gy), _ = plane_fit(cfg.slope_window_cells)
    _, variance = plane_fit(cfg.roughness_window_cells)
    s_slope = math.atan(math.hypot(gx, gy)) / cfg.slope_critical_rad
    s_step = np.ptp(window(cfg.step_window_cells)) / cfg.step_critical_m
    s_rough = math.sqrt(variance) / cfg.roughness_critical_m
    if max(s_slope, s_step, s_rough) >= 1:
        return 0.0
    risk = cfg.slope_weight * s_slope + cfg.step_weight * s_step + cfg.roughness_weight * s_rough
    return 1.0 - min(max(risk, 0.0), 1.0)


def test_geometric_traversability_equals_a_cell_by_cell_plane_fit_on_rough_ground():
    cfg = PlannerConfig()
    rng = np.random.default_rng(3)
    n = 48
    z = np.cumsum(rng.normal(0, 0.01, (n, n)), axis=0) + 0.3  # rough, rolling ground
    z[30:34, 10:14] += 0.12  # a low box: some cells critical, some not
    out = GeometricTraversability(cfg)(torch.from_numpy(z).float()[None])[0].numpy()
    cells = [(0, 0), (5, 47), (12, 20), (29, 12), (31, 9), (32, 11), (40, 40), (47, 3)]
    cells += [tuple(c) for c in rng.integers(0, n, (24, 2))]
    for i, j in cells:
        assert out[i, j] == pytest.approx(_reference_geometric(z, cfg, i, j), abs=2e-5), (i, j)
    assert (out == 0).any() and ((out > 0) & (out < 1)).any()


def test_risk_to_cost_thresholds_exact():
    cfg = PlannerConfig()
    risk = torch.tensor([0.0, 0.29, 0.3, 0.55, 0.8, 0.85, 0.8999, 0.9, 1.0, float("nan")])
    cost = risk_to_cost(risk, cfg)
    expected = torch.tensor([0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 1e5, 1e5, float("nan")])
    assert torch.allclose(cost, expected, equal_nan=True, atol=1e-5)


def test_released_cost_mapping_option_reproduces_the_sequential_thresholds():
    cfg = PlannerConfig(released_cost_mapping=True, unknown_border_cells=0, gdf_obstacle_buffer=0)
    risk = (
        torch.tensor([0.1, 0.4, 0.5, 0.51, 0.53, 0.7, 0.85, 0.95, float("nan")]).view(1, 1, 9).expand(1, 9, 9)
    )
    cost = cost_map_from_risk(risk.contiguous(), cfg)[0, 0]
    # ramp (r - 0.3) * 4: 0.4 -> 0.4, 0.5 -> 0.8; 0.51 -> 0.84 -> "risky" 2.0 -> above 0.9 -> fatal; the
    # same for everything above 0.5
    expected = torch.tensor([0.0, 0.4, 0.8, 1e5, 1e5, 1e5, 1e5, 1e5, float("nan")])
    assert torch.allclose(cost, expected, equal_nan=True, atol=1e-5)
    maps = prepare_maps(torch.zeros(1, 200, 200), cfg)
    assert not maps.gdf_obstacle.any()


def test_cost_map_border_buffer_and_obstacle_grid():
    cfg = PlannerConfig(fatal_cells_buffer=1)
    risk = torch.zeros(1, 20, 20)
    risk[0, 10, 10] = 0.95
    risk[0, 4, 4] = float("nan")
    cost = cost_map_from_risk(risk, cfg)[0]
    assert torch.isnan(cost[:3]).all() and torch.isnan(cost[-3:]).all()
    assert torch.isnan(cost[:, :3]).all() and torch.isnan(cost[:, -3:]).all()
    assert torch.isnan(cost[4, 4]) and int(torch.isnan(cost[3:-3, 3:-3]).sum()) == 1
    assert (cost[9:12, 9:12] == 1e5).all() and int((cost == 1e5).sum()) == 9  # max-pooled by one cell
    obstacle = obstacle_grid(cost[None], cfg)[0]  # dilated once more, unknown is free
    assert obstacle[8:13, 8:13].all() and int(obstacle.sum()) == 25
    assert int(obstacle_grid(cost[None], cfg, dilation_cells=0).sum()) == 9


def test_footprint_points_are_symmetric_and_inside_the_rectangle():
    cfg = PlannerConfig()
    fp = footprint_offsets(cfg)
    assert fp.shape == (27 * 13, 2)
    assert torch.allclose(fp.mean(0), torch.zeros(2), atol=1e-6)
    assert fp[:, 0].abs().max() <= 0.55 and fp[:, 1].abs().max() <= 0.26 + 1e-6


def test_fast_footprint_maps_equal_exact_at_cell_centres_and_bin_headings():
    cfg = PlannerConfig(num_headings=16)
    g = torch.Generator().manual_seed(3)
    cost = torch.rand(2, 200, 200, generator=g) * 2
    cost[torch.rand(2, 200, 200, generator=g) < 0.02] = 1e5
    cost[torch.rand(2, 200, 200, generator=g) < 0.05] = float("nan")
    fast = footprint_cost_maps(cost, cfg)
    n_states = 300
    ij = torch.randint(-20, 220, (2, n_states, 2), generator=g)
    bins = torch.randint(0, 16, (2, n_states), generator=g)
    yaw = bins * cfg.heading_bin_width + math.pi * torch.randint(0, 2, (2, n_states), generator=g)
    xy = (ij.double() + 0.5) * cfg.map_resolution_m - 4.0
    states = torch.cat([xy.float(), yaw[..., None].float()], dim=-1)
    map_index = torch.tensor([1, 0])
    mean_e, unk_e = footprint_cost_exact(cost, map_index, states, cfg)
    mean_f, unk_f = footprint_cost_lookup(fast, map_index, states, cfg)
    assert torch.allclose(unk_f, unk_e, atol=1e-6)
    assert torch.allclose(mean_f, mean_e, rtol=1e-4, atol=1e-3)
    assert (unk_e > 0).any() and (mean_e > 100).any() and (mean_e == 0).any()  # off-map robots score 0


def test_prepare_maps_shapes_and_errors():
    maps = prepare_maps(torch.zeros(2, 200, 200))
    assert maps.cost.shape == (2, 200, 200) and maps.obstacle.dtype == torch.bool
    assert not maps.obstacle.any() and torch.isnan(maps.cost[:, 0]).all()
    with pytest.raises(ValueError, match="200"):
        prepare_maps(torch.zeros(2, 100, 100))
