"""Round trip on synthetic GrandTour missions (lerobot_limo/sim): bags and zarr -> dataset -> reload.

Checked against the saved ground truth: poses (1 cm / 0.01 rad), teleop labels (recomputed from the true
trajectory), elevation maps (2 cm where known, correct orientation), and the zarr route against the bag route.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from scipy import ndimage

from converters.grandtour_bags import GrandTourBagMission
from converters.grandtour_zarr import GrandTourZarrMission
from converters.mission import PoseTrack
from converters.teleop import TeleopConfig, teleop_samples
from converters.to_lerobot import LimoDatasetWriter, WriterConfig
from lerobot_limo import se2
from lerobot_limo.dataset_schema import SOURCE_TELEOP
from lerobot_limo.gridmap import robot_centric_crop
from lerobot_limo.io_utils import LIMO_FRAMES_FILE
from lerobot_limo.sim.ground_truth import load_ground_truth
from lerobot_limo.sim.mission import generate_mission


def _convert(mission, root):
    import pyarrow.parquet as pq
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    small = WriterConfig(image_height=32, image_width=48)
    with LimoDatasetWriter("test/syn", root, small, show_progress=False) as writer:
        writer.add_mission(mission, split="test")
    ds = LeRobotDataset("test/syn", root=root)
    hf = ds.hf_dataset.with_format("numpy")
    cols = {k: np.asarray(hf[k]) for k in hf.column_names}
    cols["observation.goal_source"] = cols["observation.goal_source"].reshape(len(ds), -1)
    frames = pq.read_table(root / LIMO_FRAMES_FILE).to_pandas()
    cols["t"] = frames["source_time_s"].to_numpy()
    cols["id"] = frames["source_image_index"].to_numpy()
    return ds, cols


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    out = tmp_path_factory.mktemp("synthetic")
    mission = generate_mission(
        out, seed=1, duration_s=12.0, image_hw=(64, 96), show_progress=False, zarr_packing="both"
    )
    gt = load_ground_truth(mission.ground_truth_npz)
    bag_mission = GrandTourBagMission(mission.bag_dir)
    dlio_times = bag_mission.pose_track().times
    ds, from_bags = _convert(bag_mission, out / "ds_bags")
    return mission, gt, ds, from_bags, dlio_times, out


def test_poses_within_1cm(synthetic):
    mission, gt, ds, cols, _, _ = synthetic
    assert len(ds) == len(gt.image_times["hdr_front"]) and ds.meta.total_episodes == 1
    err = se2.relative(gt.base_pose_at(cols["t"]), cols["observation.state"].astype(np.float64))
    assert np.abs(err[:, :2]).max() < 0.01
    assert np.abs(err[:, 2]).max() < 0.01


def test_teleop_labels_equal_ground_truth(synthetic):
    mission, gt, _, cols, dlio_times, _ = synthetic
    keep = (gt.trajectory_t >= dlio_times[0]) & (gt.trajectory_t <= dlio_times[-1])
    track = PoseTrack(gt.trajectory_t[keep], gt.trajectory_pose[keep], "dlio_map")
    expected = teleop_samples(track, cols["t"], cols["id"], mission.name, TeleopConfig())
    valid = cols["observation.goal_source"][:, 0] == SOURCE_TELEOP
    np.testing.assert_array_equal(valid, expected.valid)
    assert valid.sum() >= 30
    np.testing.assert_allclose(cols["observation.goal"][valid, 0], expected.goals[valid], atol=0.01)
    np.testing.assert_allclose(cols["action"][valid, 0], expected.paths[valid], atol=0.01)


def test_elevation_matches_world(synthetic):
    _, gt, _, cols, _, _ = synthetic
    elev = cols["observation.elevation"]
    checked = 0
    for k in range(0, len(elev), 10):
        truth = robot_centric_crop(gt.world, gt.base_pose_at(cols["t"][k]))
        smooth = (ndimage.maximum_filter(truth, 5) - ndimage.minimum_filter(truth, 5)) < 0.02
        known = np.isfinite(elev[k]) & np.isfinite(truth) & smooth
        assert known.mean() > 0.1
        err = np.abs(elev[k][known] - truth[known])
        assert err.max() < 0.02, f"frame {k}: {err.max():.3f} m"
        # Orientation: the same map mirrored left/right (y) fits much worse wherever the world is not symmetric.
        mirrored = elev[k][:, ::-1]
        both = np.isfinite(mirrored) & np.isfinite(truth) & smooth
        if np.ptp(truth[both]) > 0.2:
            assert np.abs(mirrored[both] - truth[both]).mean() > 5 * err.mean()
        checked += 1
    assert checked >= 10


def test_zarr_route_equals_bag_route(synthetic, tmp_path):
    """The hub layout (only <topic>.tar files); extracted folders are covered in test_convert_zarr.py."""
    mission, _, _, from_bags, _, _ = synthetic
    folder = tmp_path / mission.name
    for sub in ("data", "images", "metadata"):
        (folder / sub).mkdir(parents=True)
        for p in (mission.zarr_dir / sub).iterdir():
            if p.is_file():
                shutil.copy(p, folder / sub / p.name)
    assert sorted(p.suffix for p in (folder / "data").iterdir()) == [".tar"] * 4
    _, from_zarr = _convert(GrandTourZarrMission(folder), tmp_path / "ds_zarr")
    np.testing.assert_allclose(from_zarr["t"], from_bags["t"], atol=1e-6)
    np.testing.assert_allclose(from_zarr["observation.state"], from_bags["observation.state"], atol=2e-3)
    np.testing.assert_array_equal(from_zarr["observation.goal_source"], from_bags["observation.goal_source"])
    np.testing.assert_allclose(from_zarr["observation.goal"], from_bags["observation.goal"], atol=0.01)
    np.testing.assert_allclose(from_zarr["action"], from_bags["action"], atol=0.01)
    ez, eb = from_zarr["observation.elevation"], from_bags["observation.elevation"]
    both = np.isfinite(ez) & np.isfinite(eb)
    assert both.mean() > 0.1
    assert np.mean(np.abs(ez[both] - eb[both]) < 0.02) > 0.97
