"""Open-loop evaluation of LiMo and other navigation methods (paper IV-C, docs/DESIGN.md section 5).

Example::

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot_limo.evaluation import EvalConfig, evaluate, write_results

    dataset = LeRobotDataset("me/limo_grandtour", root="data/limo")
    results = evaluate(
        dataset,
        ["policy", "straight_line", "recorded", "planner", my_policy_fn],  # my_policy_fn(batch) -> (F, G, 50, 3)
        EvalConfig(split="test", batch_size=8),
        policy_path="outputs/limo/checkpoints/last/pretrained_model",
    )
    results.goal_sets["d_aug"].methods["policy"].spl  # percent
    write_results(results, "outputs/eval")            # results.json, results.md, plots

Modules: `dataset` (evaluation set, streamed), `methods` (policy, baselines, plug-ins), `core`
(`evaluate`, typed results, how the ground-truth maps are made), `report` (results.json / results.md),
`plots` and `projection` (distance plots and the frame gallery).
"""

from lerobot_limo.lazy_exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "core": (
            "GOAL_SETS",
            "EvalConfig",
            "EvalResults",
            "GalleryFrame",
            "GoalRecords",
            "GoalScores",
            "GoalSetResult",
            "MethodScores",
            "MethodTiming",
            "evaluate",
            "ground_truth_maps",
        ),
        "dataset": ("EvaluationFrames", "EvaluationSetError", "FrameBatch"),
        "methods": (
            "BUILTIN_METHODS",
            "DEFAULT_METHODS",
            "CheckpointError",
            "Method",
            "UnknownMethodError",
            "load_policy",
            "policy_method",
            "straight_line_paths",
        ),
        "report": ("format_table", "results_json", "write_results"),
    },
)
