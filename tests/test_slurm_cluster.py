"""limo-convert --executor.type=slurm on a real one-node Slurm cluster (tests/slurm_testing.py): a windowed
conversion with geometric labelling runs as job arrays and merges into the one-process dataset.

Skips, naming the install command, where Debian's Slurm and munge are not installed.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest
from convert_testing import Recording, write_ros1_mission
from slurm_testing import INSTALL_HINT, MISSING, OneNodeCluster
from test_scaleout import EPISODES_OF_10, FAST_PLANNER, _assert_same_frames, convert_args

from lerobot_limo.cli import convert as cli
from lerobot_limo.scaleout.shards import LABEL, ShardLayout

pytestmark = [
    pytest.mark.skipif(
        bool(MISSING), reason=f"no {', '.join(MISSING)}: install Slurm and munge with `{INSTALL_HINT}`"
    ),
    pytest.mark.skipif(
        os.geteuid() != 0, reason="slurmd starts jobs as their user: the one-node cluster runs as root"
    ),
]

MISSION = "2024-11-02-17-18-32"
REPO = Path(__file__).resolve().parents[1]


def _args(missions, out, *extra):
    return convert_args(
        missions, out, *EPISODES_OF_10, "--geometric.goals_per_frame=1", *FAST_PLANNER, *extra
    )


def test_windowed_conversion_on_a_real_slurm_cluster(tmp_path, monkeypatch):
    rec = Recording(duration_s=5.0, map_hz=2.0, t0=1_700_000_000.4)
    write_ros1_mission(tmp_path / "missions" / MISSION, rec, mission=MISSION)
    serial, out = tmp_path / "serial", tmp_path / "slurm"
    assert cli.main(_args(tmp_path / "missions", serial)) == 0
    with OneNodeCluster() as cluster:
        try:
            # The jobs inherit the submitting environment (sbatch --export=ALL): this cluster's config, this
            # Python's scripts (datatrove's launch_pickled_pipeline) and this checkout.
            monkeypatch.setenv("SLURM_CONF", cluster.env["SLURM_CONF"])
            monkeypatch.setenv("PATH", f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
            monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
            flags = [
                "--executor.type=slurm",
                f"--executor.partition={cluster.partition}",
                "--executor.shard_s=2",
                "--executor.tasks=2",  # 3 windows in arrays of 2 tasks: one wave on the node's 2 CPUs
                "--executor.cpus_per_task=1",
                "--executor.mem_per_cpu_gb=1",
                "--executor.time=00:10:00",
            ]
            start = time.monotonic()
            assert cli.main(_args(tmp_path / "missions", out, *flags)) == 0
            assert cluster.jobs(), "nothing was submitted"
            cluster.wait_idle(timeout_s=240)
            waited = time.monotonic() - start
            assert out.is_dir(), f"no merged dataset after the jobs ({waited:.0f} s)\n{cluster.logs()}"
        except BaseException:
            print(cluster.logs())
            raise
    cluster.remove()
    layout = ShardLayout(tmp_path / ".slurm.scaleout")
    keys = [m.key for m in layout.read_plan()]
    assert len(keys) == 3 and all(layout.read_marker(LABEL, k) for k in keys)
    _assert_same_frames(serial, out)
    # Resubmitting a complete conversion submits nothing and leaves the dataset as it is.
    info = (out / "meta/info.json").stat().st_mtime_ns
    assert cli.main(_args(tmp_path / "missions", out, *flags)) == 0
    assert (out / "meta/info.json").stat().st_mtime_ns == info
