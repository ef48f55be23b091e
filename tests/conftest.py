import os

# Tests never touch the network: anything that would download must fail loudly instead.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")


def _preload_in_the_forkserver() -> None:
    """datatrove's local executor starts its workers from a forkserver (``multiprocess``); each worker would
    import torch, LeRobot and the converter again (seconds per worker, several workers per stage and
    test). Loaded once in the forkserver, every worker forks with them. The workers still unpickle the
    pipeline and run it in their own processes; a module missing here is skipped by the forkserver."""
    import multiprocess

    multiprocess.set_forkserver_preload(
        [
            "__main__",  # the default
            "torch",
            "lerobot.datasets.lerobot_dataset",
            "lerobot_limo.pipeline.convert",
            "lerobot_limo.scaleout.steps",
            "lerobot_limo.scaleout.pipeline",
            "lerobot_limo.planning.labeller",
        ]
    )


_preload_in_the_forkserver()
