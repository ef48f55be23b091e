# `make test` and `make demo` create .venv with Python 3.12 on first use and install the project into it.
PYTHON ?= $(shell for p in python3.12 $(wildcard /root/.pyenv/versions/3.12*/bin/python3.12) /usr/bin/python3.12; do \
            $$p -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1 && { echo $$p; break; }; done)
VENV := .venv
STAMP := $(VENV)/.installed-stamp

.PHONY: test demo lint install clean ros slurm

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: Python 3.12 not found; set PYTHON=/path/to/python3.12" >&2; exit 1; }
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q -U pip
	$(VENV)/bin/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

# Three pytest-xdist workers, one test file at a time each (module fixtures stay per file): on two cores the
# third uses the time others spend waiting on real-time ROS episodes, Slurm jobs and subprocesses.
test: $(STAMP)
	HF_HUB_OFFLINE=1 $(VENV)/bin/python -m pytest -q -n 3 --dist loadfile tests

# The zero-download demo (about 7 minutes on a quiet 2-core CPU); pass flags with DEMO_ARGS="--device=cuda ...".
demo: $(STAMP)
	HF_HUB_OFFLINE=1 $(VENV)/bin/limo-demo --overwrite=true $(DEMO_ARGS)

# Debian's ROS 1 (rosmaster, rospy, rosbag, the common messages) for limo-ros, limo-sim-ros and their tests
# (the same line is in .ci/run; lerobot_limo/ros/rospy_env.py names the same packages). Run as root.
ros:
	apt-get update && apt-get install -y ros-core python3-rospy python3-rosbag python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-tf2-msgs python3-std-msgs python3-diagnostic-msgs

# Debian's Slurm and munge for tests/test_slurm_cluster.py (it starts its own one-node cluster; the same
# packages are in .ci/run). Run as root.
slurm:
	apt-get update && apt-get install -y slurmctld slurmd munge

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
