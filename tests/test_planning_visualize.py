"""The frame picture: a PNG with the three panels, written where asked."""

import numpy as np
import pytest
import torch

from lerobot_limo.planning import PlannerConfig, render_plan
from lerobot_limo.planning.scenes import add_wall, flat_map


def test_render_plan_writes_a_png(tmp_path, monkeypatch):
    import matplotlib

    def no_backend_switch(*args, **kwargs):
        raise AssertionError("render_plan chose a process-wide matplotlib backend")

    monkeypatch.setattr(matplotlib, "use", no_backend_switch)  # a library call leaves the caller's backend
    z = add_wall(flat_map(), 1.5, doors=[(-0.5, 0.5)])
    z[:20, :20] = np.nan
    goals = torch.tensor([[3.0, 0.0, 0.0], [1.0, 2.0, 1.0]])
    t = torch.linspace(0, 1, 50)[:, None]
    paths = torch.stack([t * torch.tensor([3.0, 0.0, 0.0]), t * torch.tensor([1.0, 2.0, 1.0])])
    out = tmp_path / "viz" / "frame.png"
    png = render_plan(z, goals, paths, reached=torch.tensor([True, False]), title="frame 0", out_path=out)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and out.read_bytes() == png
    import matplotlib.image

    image = matplotlib.image.imread(out)
    assert image.shape[1] > 2 * image.shape[0]  # three panels side by side
    assert image[..., :3].std() > 0.1  # not blank
    with pytest.raises(ValueError, match="one"):
        render_plan(np.zeros((2, 200, 200)), goals, config=PlannerConfig())
