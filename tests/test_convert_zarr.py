"""GrandTour zarr layout -> dataset; the zarr route and the bag route give the same samples."""

from __future__ import annotations

import numpy as np
import pytest
from convert_testing import Recording, write_ros1_mission, write_zarr_mission

from converters.grandtour_bags import GrandTourBagMission
from converters.grandtour_zarr import GrandTourZarrMission
from converters.mission import MissionError
from converters.to_lerobot import LimoDatasetWriter, WriterConfig

MISSION = "2024-11-03-07-57-34"


def _convert(mission, root):
    small = WriterConfig(image_height=32, image_width=48)
    with LimoDatasetWriter("test/z", root, small, show_progress=False) as writer:
        writer.add_mission(mission)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/z", root=root)
    hf = ds.hf_dataset.with_format("numpy")
    return {
        k: np.asarray(hf[k])
        for k in (
            "observation.state",
            "observation.goal",
            "action",
            "observation.elevation",
            "observation.goal_source",
        )
    }


def test_zarr_route_equals_bag_route(tmp_path):
    """Extracted folders here; the hub's tar-only layout is covered in test_convert_synthetic.py."""
    tarred = False
    rec = Recording(duration_s=6.0, lever_arm=0.0)
    write_ros1_mission(tmp_path / "bags" / MISSION, rec, mission=MISSION)
    write_zarr_mission(tmp_path / "zarr" / MISSION, rec, tar_data=tarred, tar_images=tarred)
    from_bags = _convert(GrandTourBagMission(tmp_path / "bags" / MISSION), tmp_path / "ds_bags")
    zarr_mission = GrandTourZarrMission(tmp_path / "zarr" / MISSION)
    assert zarr_mission.name == MISSION and zarr_mission.cameras == ("front",)
    from_zarr = _convert(zarr_mission, tmp_path / "ds_zarr")
    assert (
        len(from_zarr["observation.state"]) == len(from_bags["observation.state"]) == len(rec.frame_times())
    )
    np.testing.assert_allclose(from_zarr["observation.state"], from_bags["observation.state"], atol=1e-3)
    np.testing.assert_array_equal(from_zarr["observation.goal_source"], from_bags["observation.goal_source"])
    np.testing.assert_allclose(from_zarr["observation.goal"], from_bags["observation.goal"], atol=1e-3)
    np.testing.assert_allclose(from_zarr["action"], from_bags["action"], atol=1e-3)
    ez, eb = from_zarr["observation.elevation"], from_bags["observation.elevation"]
    both = np.isfinite(ez) & np.isfinite(eb)
    assert both.mean() > 0.3
    # Heights agree except on cells straddling a box edge (the bag map is resampled bilinearly).
    assert np.mean(np.abs(ez[both] - eb[both]) < 0.02) > 0.99


def test_zarr_missing_group_lists_present(tmp_path):
    rec = Recording(duration_s=2.0, with_maps=False)
    folder = write_zarr_mission(tmp_path / MISSION, rec)
    mission = GrandTourZarrMission(folder, pose_topic="anymal_state_odometry")
    with pytest.raises(
        MissionError,
        match=r"data/anymal_state_odometry \(pose\) is missing; topics present .*dlio_map_odometry",
    ):
        mission.pose_track()
