"""Processors of `limo_planner`: LeRobot's defaults (nothing to normalise)."""

from lerobot_limo.baselines._common import make_baseline_pre_post_processors


def make_limo_planner_pre_post_processors(config, dataset_stats=None):
    return make_baseline_pre_post_processors(config, dataset_stats)
