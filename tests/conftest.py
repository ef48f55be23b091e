import os

# Tests never touch the network: anything that would download must fail loudly instead.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
# `make test` runs three xdist workers on two cores, each starting subprocesses: torch's default of one
# OpenMP thread per core would put several spinning threads on each core. One thread per process (also
# for the subprocesses, which inherit it); no test depends on the thread count.
os.environ.setdefault("OMP_NUM_THREADS", "1")


# The longest files first (`pytest -n 3 --dist loadfile --durations=0`, 2026-12-23 night, summed per file):
# `make test` hands whole files to its xdist workers in collection order, and a long file handed out last
# would run alone at the end. Only the order changes; a file missing from this list keeps its place after
# them.
LONGEST_FILES_FIRST = (
    "test_bad_input_convert.py",
    "test_ros_sim.py",
    "test_scaleout_windows.py",
    "test_slurm_cluster.py",
    "test_bad_input.py",
    "test_demo.py",
    "test_env_limo_nav.py",
    "test_scaleout.py",
    "test_scaleout_merge.py",
    "test_video_backend.py",
    "test_obstacle_probe.py",
    "test_scaleout_place.py",
    "test_ros_node.py",
    "test_env_difficulty.py",
    "test_policy_train.py",
    "test_scaleout_train.py",
    "test_layers.py",
    "test_synthetic.py",
    "test_label_dataset.py",
    "test_eval_cli.py",
    "test_bag_fuzz.py",
    "test_registration.py",
    "test_env_baselines.py",
    "test_convert_speed_paths.py",
    "test_policy_import.py",
    "test_convert_train.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
