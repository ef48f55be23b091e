"""Finding Debian's ROS 1 Python packages from the project's own Python.

Debian installs rospy, rosbag and the message packages as pure Python for the system interpreter, under
``/usr/lib/python3/dist-packages``. They run under any Python 3, so the ROS modules of this package append
that folder to the *end* of ``sys.path`` (the project's own packages keep priority) before importing ROS.
Nothing outside ``lerobot_limo.ros`` does this.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import socket
import subprocess
import sys
import time
import warnings
import xmlrpc.client
from collections.abc import Iterator
from pathlib import Path

DEBIAN_DIST_PACKAGES = "/usr/lib/python3/dist-packages"
DEBIAN_PACKAGES = (
    "ros-core python3-rospy python3-rosbag python3-sensor-msgs python3-nav-msgs python3-geometry-msgs "
    "python3-tf2-msgs python3-std-msgs python3-diagnostic-msgs"
)
INSTALL_COMMAND = f"apt-get update && apt-get install -y {DEBIAN_PACKAGES} (as root; or: make ros)"


class RosUnavailable(RuntimeError):
    """ROS 1 (rospy and the messages) cannot be imported; the message names the install command."""


def import_rospy():
    """The ``rospy`` module, with the message packages importable; RosUnavailable naming the install line."""
    if DEBIAN_DIST_PACKAGES not in sys.path and os.path.isdir(DEBIAN_DIST_PACKAGES):
        sys.path.append(DEBIAN_DIST_PACKAGES)
    try:
        with warnings.catch_warnings():  # Debian's rosbag still has Python 2 era escape sequences
            warnings.simplefilter("ignore", SyntaxWarning)
            # rosbag logs a line about the optional LZ4 extension at import; it is not ours to show
            logging.getLogger("rosout").addHandler(logging.NullHandler())
            import diagnostic_msgs.msg  # noqa: F401
            import geometry_msgs.msg  # noqa: F401
            import nav_msgs.msg  # noqa: F401
            import rospy
            import sensor_msgs.msg  # noqa: F401
            import std_msgs.msg  # noqa: F401
            import tf2_msgs.msg  # noqa: F401
    except ImportError as err:
        raise RosUnavailable(
            f"ROS 1 is not installed ({err}); install Debian's ROS 1 packages with: {INSTALL_COMMAND}"
        ) from None
    return rospy


def rosmaster_executable() -> str | None:
    """The ``rosmaster`` program (Debian's ros-core), or None."""
    return shutil.which("rosmaster")


ROS_MODULES = (
    "rospy",
    "rosbag",
    "genpy",
    "sensor_msgs",
    "nav_msgs",
    "geometry_msgs",
    "std_msgs",
    "tf2_msgs",
    "diagnostic_msgs",
)


def ros_available() -> str | None:
    """None when rospy, the messages and rosmaster are all there, else why not (with the install line).

    Only looks (nothing is imported and ``sys.path`` is left alone), so a test module can ask at collection."""
    import importlib.machinery
    import importlib.util

    for module in ROS_MODULES:
        found = importlib.util.find_spec(module) if module in sys.modules else None
        if (
            found is None
            and importlib.machinery.PathFinder.find_spec(module, [*sys.path, DEBIAN_DIST_PACKAGES]) is None
        ):
            return f"ROS 1 is not installed (no {module}); install Debian's ROS 1 packages with: {INSTALL_COMMAND}"
    if rosmaster_executable() is None:
        return f"rosmaster is not installed; install Debian's ROS 1 packages with: {INSTALL_COMMAND}"
    return None


def free_port() -> int:
    """A TCP port on the loopback interface that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def ros_environment(master_uri: str, ros_home: str | Path) -> dict[str, str]:
    """Environment variables of a ROS process on the loopback interface with its logs under ``ros_home``."""
    ros_home = Path(ros_home)
    return {
        "ROS_MASTER_URI": master_uri,
        "ROS_HOME": str(ros_home),
        "ROS_LOG_DIR": str(ros_home / "log"),
        "ROS_IP": "127.0.0.1",
        "ROS_HOSTNAME": "127.0.0.1",
    }


@contextlib.contextmanager
def local_master(ros_home: str | Path, timeout_s: float = 20.0) -> Iterator[dict[str, str]]:
    """A ``rosmaster --core`` on a free loopback port for the duration of the block (tests, benchmarks).

    Yields the environment (ROS_MASTER_URI, ROS_HOME, ROS_LOG_DIR, ROS_IP) for the processes that use it;
    the master is stopped afterwards."""
    program = rosmaster_executable()
    if program is None:
        raise RosUnavailable(
            f"rosmaster is not installed; install Debian's ROS 1 packages with: {INSTALL_COMMAND}"
        )
    port = free_port()
    env = ros_environment(f"http://127.0.0.1:{port}", ros_home)
    Path(env["ROS_LOG_DIR"]).mkdir(parents=True, exist_ok=True)
    log = open(Path(env["ROS_LOG_DIR"]) / "rosmaster.out", "wb")  # noqa: SIM115  (closed below)
    process = subprocess.Popen(
        [program, "--core", "-p", str(port)], env={**os.environ, **env}, stdout=log, stderr=subprocess.STDOUT
    )
    try:
        master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                master.getPid("/limo_probe")
                break
            except OSError:
                if process.poll() is not None or time.monotonic() > deadline:
                    raise RosUnavailable(f"rosmaster on port {port} did not start (see {log.name})") from None
                time.sleep(0.1)
        yield env
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()
