"""A one-node Slurm cluster started by a test in a folder of its own: munged, slurmctld and slurmd on free
local ports, with their own key, config, state, spool and logs; every daemon is stopped on leaving.

Debian's packages (``apt-get install slurmctld slurmd munge``) provide the daemons; without them
:data:`MISSING` names what is missing and the tests skip. The cluster runs as the current user (root in CI
containers); process tracking is ``proctrack/linuxproc`` and tasks are not confined (``task/none``), which
works without cgroups.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

DAEMONS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scontrol")
INSTALL_HINT = "apt-get install slurmctld slurmd munge"


def _which(name: str) -> str | None:
    return shutil.which(name) or next(
        (str(p) for d in ("/usr/sbin", "/sbin") if (p := Path(d) / name).is_file()), None
    )


MISSING = [name for name in DAEMONS if _which(name) is None]


def _free_ports(n: int) -> list[int]:
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class OneNodeCluster:
    """``with OneNodeCluster() as cluster:`` a running cluster; ``cluster.env`` is the environment of a
    client (``SLURM_CONF`` pointing at its config), ``cluster.partition`` its one partition."""

    partition = "limo"

    def __init__(self, cpus: int = 8, memory_mb: int = 16000):
        self.cpus, self.memory_mb = cpus, memory_mb
        self.folder = Path(tempfile.mkdtemp(prefix="limo-slurm-", dir="/tmp"))  # short: socket paths
        self.procs: list[subprocess.Popen] = []
        self.env = dict(os.environ)

    # ---- start

    def __enter__(self) -> OneNodeCluster:
        try:
            self._start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _start(self) -> None:
        d = self.folder
        for sub in ("state", "spool", "logs"):
            (d / sub).mkdir()
        key = d / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o400)
        self.munge_socket = d / "munge.socket"
        self._spawn(
            [
                _which("munged"),
                "--foreground",
                "--force",
                f"--socket={self.munge_socket}",
                f"--key-file={key}",
                f"--pid-file={d / 'munged.pid'}",
                f"--log-file={d / 'logs/munged.log'}",
                f"--seed-file={d / 'munged.seed'}",
            ]
        )
        self._wait(lambda: self.munge_socket.exists(), "munged", d / "logs/munged.log")
        host = socket.gethostname().split(".")[0]
        ctld_port, slurmd_port = _free_ports(2)
        conf = d / "slurm.conf"
        conf.write_text(
            "\n".join(
                [
                    "ClusterName=limotest",
                    f"SlurmctldHost={host}(127.0.0.1)",
                    f"SlurmctldPort={ctld_port}",
                    f"SlurmdPort={slurmd_port}",
                    f"SlurmUser={os.environ.get('USER') or 'root'}",
                    "AuthType=auth/munge",
                    "CredType=cred/munge",
                    f"AuthInfo=socket={self.munge_socket}",
                    f"StateSaveLocation={d / 'state'}",
                    f"SlurmdSpoolDir={d / 'spool'}",
                    f"SlurmctldPidFile={d / 'slurmctld.pid'}",
                    f"SlurmdPidFile={d / 'slurmd.pid'}",
                    f"SlurmctldLogFile={d / 'logs/slurmctld.log'}",
                    f"SlurmdLogFile={d / 'logs/slurmd.log'}",
                    "ProctrackType=proctrack/linuxproc",
                    "TaskPlugin=task/none",
                    "JobAcctGatherType=jobacct_gather/none",
                    "AccountingStorageType=accounting_storage/none",
                    "JobCompType=jobcomp/none",
                    "MpiDefault=none",
                    "SchedulerType=sched/builtin",
                    "SelectType=select/cons_tres",
                    "SelectTypeParameters=CR_Core",
                    "SlurmdParameters=config_overrides",
                    "ReturnToService=2",
                    "SlurmctldTimeout=30",
                    "SlurmdTimeout=30",
                    "InactiveLimit=0",
                    "KillWait=5",
                    "MinJobAge=300",
                    "Waittime=0",
                    f"NodeName={host} NodeAddr=127.0.0.1 CPUs={self.cpus} RealMemory={self.memory_mb} State=UNKNOWN",
                    f"PartitionName={self.partition} Nodes={host} Default=YES MaxTime=INFINITE State=UP",
                    "",
                ]
            )
        )
        self.env["SLURM_CONF"] = str(conf)
        self._spawn([_which("slurmctld"), "-D", "-i", "-f", str(conf)])
        self._wait(self._controller_up, "slurmctld", d / "logs/slurmctld.log")
        self._spawn([_which("slurmd"), "-D", "-f", str(conf), "-N", host])
        self._wait(self._node_idle, "slurmd", d / "logs/slurmd.log")

    def _spawn(self, cmd: list[str]) -> None:
        log = (self.folder / "logs" / f"{Path(cmd[0]).name}.out").open("ab")
        self.procs.append(subprocess.Popen(cmd, stdout=log, stderr=log, env=self.env, start_new_session=True))

    def _wait(self, ready, name: str, log: Path, timeout_s: float = 30.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(p.poll() is not None for p in self.procs):
                break
            with contextlib.suppress(subprocess.SubprocessError, OSError):
                if ready():
                    return
            time.sleep(0.3)
        tail = log.read_text(errors="replace")[-1500:] if log.is_file() else "(no log)"
        out = self.folder / "logs" / f"{name}.out"
        tail += "\n" + (out.read_text(errors="replace")[-1500:] if out.is_file() else "")
        raise RuntimeError(f"{name} did not come up within {timeout_s:.0f} s; its log ends:\n{tail}")

    def run(self, *cmd: str, timeout: float = 20.0) -> str:
        """A client command against this cluster; its stdout."""
        done = subprocess.run(
            [_which(cmd[0]), *cmd[1:]], env=self.env, capture_output=True, text=True, timeout=timeout
        )
        if done.returncode != 0:
            raise subprocess.CalledProcessError(done.returncode, cmd, done.stdout, done.stderr)
        return done.stdout

    def _controller_up(self) -> bool:
        return "UP" in self.run("scontrol", "ping", timeout=5)

    def _node_idle(self) -> bool:
        return "idle" in self.run("sinfo", "-h", "-o", "%t", timeout=5)

    def jobs(self) -> list[str]:
        """``jobid state`` of the jobs the controller still lists as pending or running."""
        out = self.run("squeue", "-h", "-o", "%i %T")
        return [line for line in out.splitlines() if line.strip()]

    def wait_idle(self, timeout_s: float) -> None:
        """Until no job is pending or running (a job held by a failed dependency is an error)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            jobs = self.jobs()
            if not jobs:
                return
            if any(
                "DependencyNeverSatisfied" in line
                for line in self.run("squeue", "-h", "-o", "%i %r").splitlines()
            ):
                raise RuntimeError(
                    f"a job's dependency failed: {self.run('squeue', '-h', '-o', '%i %j %T %r')}"
                )
            time.sleep(1.0)
        raise TimeoutError(f"jobs still queued after {timeout_s:.0f} s: {jobs}")

    # ---- stop

    def stop(self) -> None:
        """Stop slurmd, slurmctld and munged (those this cluster started; their sessions' processes too)."""
        for proc in reversed(self.procs):
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        self.procs = []

    def logs(self) -> str:
        """The daemons' logs (for a failing test's message)."""
        parts = []
        for path in sorted((self.folder / "logs").glob("*")):
            parts.append(f"==> {path.name}\n{path.read_text(errors='replace')[-2000:]}")
        return "\n".join(parts)

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
