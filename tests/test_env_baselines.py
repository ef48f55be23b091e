"""The two weight-free baselines closed loop on `cluttered` worlds: the oracle planner, which sees the true
elevation map, succeeds more often and collides less than the straight line (paper IV-C's ordering)."""

from __future__ import annotations

from lerobot_limo.baselines.configuration_limo_planner import LimoPlannerConfig
from lerobot_limo.baselines.configuration_limo_straight_line import LimoStraightLineConfig
from lerobot_limo.baselines.modeling_limo_planner import LimoPlannerPolicy
from lerobot_limo.baselines.modeling_limo_straight_line import LimoStraightLinePolicy
from lerobot_limo.envs import LimoNavConfig, rollout
from lerobot_limo.planning import PlannerConfig

# Small images (the baselines do not look at them) and replanning at 2 Hz keep the planner's cost in
# seconds; the worlds are the real `cluttered` preset.
CLUTTERED = LimoNavConfig(
    image_height=32, image_width=48, world_size_m=16.0, episode_time_s=20.0, difficulty="cluttered", fps=2
)
# Seeds 3-5 (a rollout's episode i uses seed + i): the straight line collides on one of these worlds. Seeds 0-5
# give the same ordering (success 67 % vs 50 %, collision 0 % vs 50 %), but on seeds 1 and 2 neither succeeds
# (line: collision, oracle: time limit) and they cost 80 of the oracle's 133 replans.
SEED, EPISODES = 3, 3


def test_planner_beats_the_straight_line_on_cluttered_worlds():
    line = rollout(
        LimoStraightLinePolicy(LimoStraightLineConfig(device="cpu")), CLUTTERED, EPISODES, seed=SEED
    )
    planner_cfg = PlannerConfig(population_size=128, num_iterations=6)
    oracle = rollout(
        LimoPlannerPolicy(LimoPlannerConfig(device="cpu", planner=planner_cfg)),
        CLUTTERED,
        EPISODES,
        seed=SEED,
    )
    line_m, oracle_m = line["limo_nav"], oracle["limo_nav"]
    assert [e["seed"] for e in oracle_m["per_episode"]] == [e["seed"] for e in line_m["per_episode"]]
    # The straight line meets obstacles on these worlds; the oracle drives around them.
    assert line_m["collision_pct"] > 0
    assert oracle_m["success_pct"] > line_m["success_pct"]
    assert oracle_m["collision_pct"] < line_m["collision_pct"]
