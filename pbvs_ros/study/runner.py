"""Running a study's runs: graph runs as `pbvs launch` subprocesses in parallel, kinematic ones in-process.

Each graph run is `python -m pbvs_ros.cli launch ... --json --log-dir RUN_DIR/logs --report
RUN_DIR/report` (launch_argv: the run's bag and its `pbvs report` page; not with `reports=False`)
in a DDS domain of its own: a ROS_DOMAIN_ID in 1..232 whose ports are not ephemeral ones
(usable_domains: 1..100 and 215..232 by default), that no run going at the same time has,
that is not the caller's, and on whose ports (Fast DDS: 7400 + 250 * domain and the 250 after)
no socket of this machine is bound; a lock file per domain (free_domain) keeps two studies apart.
ROS_AUTOMATIC_DISCOVERY_RANGE is the caller's.

A run's process is in a session of its own (a Ctrl-C at the terminal reaches the study only,
which then stops each run in order with SIGTERM) and has PR_SET_PDEATHSIG = SIGTERM: killed by
any signal, SIGKILL included, the study takes its runs with it, and `pbvs launch` on SIGTERM
stops its nodes (which also watch it, pbvs_ros.stopping). The death signal fires when the thread
that started the child ends, so runs are started from the thread that runs the study and waits
for them, which lives as long as it does.

Outcome of a run (result.json's "outcome"): status is converged, not_converged (the iteration
limit), timeout (the wall-time limit `timeout`, or the study's own limit of timeout + 60 s on the
process) or failed (any other exit: a node died, a crash); exit_status is the process's.
"""
from __future__ import annotations

import ctypes
import fcntl
import json
import math
import os
import select
import signal
import stat
import subprocess
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pbvs_ros import exit_status
from pbvs_ros.study.results import ResultsDir
from pbvs_ros.study.spec import Run

DOMAINS = range(1, 233)  # ROS_DOMAIN_ID that Fast DDS can open ports for (7400 + 250 * d + ...)
PORT_BASE, PORTS_PER_DOMAIN = 7400, 250
EPHEMERAL_PORTS = (32768, 60999)  # Linux's default net.ipv4.ip_local_port_range
GRACE = 60.0  # [s] beyond a run's own timeout before the study stops the process itself
STOP_TIMEOUT = 30.0  # [s] for a run to stop its nodes after SIGTERM before it is killed
PR_SET_PDEATHSIG = 1
OUTCOME_KEYS = ("iterations", "converged", "final_translation_error_m", "final_rotation_error_rad",
                "max_linear_speed", "max_angular_speed", "path_length_m")
FAILED = ("failed", "timeout")


class NoFreeDomain(RuntimeError):
    """Every usable ROS_DOMAIN_ID is held by other studies' runs, and none of this study's is going."""


def launch_argv(run: Run, run_dir: Path, report: bool = True) -> list[str]:
    """The command line of a graph run; with `report`, recorded into RUN_DIR/report/bag and its
    report written there (`pbvs launch --report`)."""
    return [sys.executable, "-m", "pbvs_ros.cli", "launch", *run.launch_args(), "--json",
            "--log-dir", str(run_dir / "logs"), *(["--report", str(run_dir / "report")] if report else [])]


def bound_ports() -> set[int]:
    """Local UDP and TCP ports with a socket bound on this machine (from /proc/net)."""
    ports = set()
    for table in ("udp", "udp6", "tcp", "tcp6"):
        try:
            lines = Path("/proc/net", table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local = line.split()[1]
            ports.add(int(local.rsplit(":", 1)[1], 16))
    return ports


def usable_domains() -> list[int]:
    """The DOMAINS whose ports lie outside this machine's ephemeral port range (1..100 and 215..232
    by default; ROS 2's "About Domain ID": 0..101 is safe): the kernel gives those ports to any
    outgoing socket, and a graph whose DDS port was taken so lost its discovery."""
    try:
        low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    except (OSError, ValueError):
        low, high = EPHEMERAL_PORTS
    return [domain for domain in DOMAINS
            if PORT_BASE + PORTS_PER_DOMAIN * (domain + 1) <= low or PORT_BASE + PORTS_PER_DOMAIN * domain > high]


def domain_locks() -> Path:
    """This user's folder of one lock file per ROS_DOMAIN_ID in use by a study's run (in the temp dir)."""
    folder = Path(tempfile.gettempdir(), f"pbvs_ros-domains-{os.getuid()}")
    folder.mkdir(mode=0o700, exist_ok=True)
    status = folder.lstat()
    if not stat.S_ISDIR(status.st_mode) or status.st_uid != os.getuid():
        raise RuntimeError(f"{folder} is not a folder of this user's: remove it")
    return folder


def free_domain(taken: set[int], start: int) -> tuple[int, int] | None:
    """A ROS_DOMAIN_ID not in `taken`, not the caller's, with no port of its range bound, from `start`
    on; and the fd of its lock file, flock'ed (domain_locks). None when every domain is held.

    The lock is what keeps two studies started together apart: their runs' graphs bind their ports
    a second or so after the choice, so the port check alone gave both the same domain."""
    caller = os.environ.get("ROS_DOMAIN_ID", "0")
    taken = taken | ({int(caller)} if caller.isdigit() else set())
    ports = bound_ports()
    usable = usable_domains()
    candidates = [usable[(start + i) % len(usable)] for i in range(len(usable))]
    folder = domain_locks()

    def unbound(domain: int) -> bool:
        low = PORT_BASE + PORTS_PER_DOMAIN * domain
        return not any(low <= port < low + PORTS_PER_DOMAIN for port in ports)

    # every domain has a socket bound: at least one no run of a study holds
    for domain in [d for d in candidates if unbound(d)] + [d for d in candidates if not unbound(d)]:
        if domain in taken:
            continue
        fd = os.open(folder / f"{domain}.lock", os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return domain, fd
    return None


def _die_with_parent(parent: int) -> Callable[[], None]:
    """preexec_fn of a run: SIGTERM when the study dies; exit at once if it already did."""
    libc = ctypes.CDLL(None, use_errno=True)

    def preexec() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(exit_status.SIGTERM)

    return preexec


def _finite(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def kinematic_outcome(run: Run) -> dict[str, Any]:
    """Run a kinematic run on control.closed_loop.run_loop; its outcome."""
    from pbvs_ros.control import se3
    from pbvs_ros.control.closed_loop import run_loop
    from pbvs_ros.study.spec import kinematic_loop_args

    started = time.monotonic()
    result = run_loop(**kinematic_loop_args(run))
    summary = result.summary()
    centres = np.array([se3.inverse(c_M_o)[:3, 3] for c_M_o in result.poses])
    summary["path_length_m"] = float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum())
    return {"status": "converged" if summary["converged"] else "not_converged",
            "exit_status": exit_status.OK if summary["converged"] else exit_status.NOT_CONVERGED,
            **{key: _finite(summary[key]) for key in OUTCOME_KEYS},
            "wall_time_s": time.monotonic() - started, "graph_wall_time_s": None, "log_dir": None, "ros_domain_id": None}


def graph_outcome(run: Run, run_dir: Path, code: int, wall_time: float, timed_out: bool, domain: int) -> dict[str, Any]:
    """The outcome of a finished `pbvs launch` process, from its exit status and its --json summary."""
    try:
        summary = json.loads((run_dir / "logs" / "launch.json").read_text().strip().splitlines()[-1])
    except (OSError, ValueError, IndexError):
        summary = {}
    if timed_out:
        status = "timeout"
    elif code == exit_status.OK:
        status = "converged"
    elif code == exit_status.NOT_CONVERGED:
        # stopped before the iteration limit: by the wall-time limit
        status = "not_converged" if summary.get("iterations", 0) >= run.max_iterations else "timeout"
    else:
        status = "failed"
    return {"status": status, "exit_status": code, **{key: _finite(summary.get(key)) for key in OUTCOME_KEYS},
            "wall_time_s": wall_time, "graph_wall_time_s": summary.get("wall_time_s"),
            "log_dir": str(run_dir / "logs"), "ros_domain_id": domain}


@dataclass
class Job:
    """A graph run going on."""

    run: Run
    run_dir: Path
    domain: int
    process: subprocess.Popen
    pidfd: int
    started: float = field(default_factory=time.monotonic)
    stopping_since: float | None = None
    timed_out: bool = False


class Runner:
    """Runs a study's runs that have no result, up to `jobs` graph runs at once, recording each as it ends.

    `on_start(run)` and `on_end(run, result)` are called as runs start and end (the progress bar);
    `stopped()` is asked between steps (a SIGINT or SIGTERM of the study): the runs going on are
    then stopped and recorded as nothing, so a resumed study runs them again.
    """

    def __init__(self, results: ResultsDir, jobs: int, on_start: Callable[[Run], None] = lambda run: None,
                 on_end: Callable[[Run, dict], None] = lambda run, result: None,
                 stopped: Callable[[], bool] = lambda: False, reports: bool = True) -> None:
        self.results = results
        self.jobs = jobs
        self.reports = reports
        self.on_start, self.on_end, self.stopped = on_start, on_end, stopped
        self.running: dict[int, Job] = {}

    def run_all(self, runs: list[Run]) -> None:
        graph_runs = deque(run for run in runs if not run.kinematic)
        try:
            for run in runs:
                if run.kinematic and not self.stopped():
                    self.on_start(run)
                    self.results.begin(run.run_id)
                    self._record(run, kinematic_outcome(run))
            while (graph_runs or self.running) and not self.stopped():
                while graph_runs and len(self.running) < self.jobs and not self.stopped() and self._start(graph_runs[0]):
                    graph_runs.popleft()
                ready, _, _ = select.select(list(self.running), [], [], 0.5)
                for pidfd in ready:
                    self._reap(pidfd)
                self._enforce_deadlines()
        finally:
            self.stop_all()

    def _record(self, run: Run, outcome: dict[str, Any]) -> None:
        self.on_end(run, self.results.record(run.run_id, run.parameters(), outcome))

    def _start(self, run: Run) -> bool:
        """Start the run; False when every ROS_DOMAIN_ID is held (-j beyond them, other studies) and a
        run of ours is going, whose end frees one. NoFreeDomain when none of ours is."""
        chosen = free_domain({job.domain for job in self.running.values()}, start=os.getpid() + len(self.running))
        if chosen is None:
            if self.running:
                return False
            raise NoFreeDomain("no ROS_DOMAIN_ID is free: every usable one is held by another study's runs")
        domain, lock = chosen
        run_dir = self.results.begin(run.run_id)
        env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
        # the run's process inherits the domain's lock: it holds it for as long as it lives
        with open(run_dir / "logs" / "launch.json", "w") as out, open(run_dir / "logs" / "launch.log", "w") as err:
            try:
                process = subprocess.Popen(launch_argv(run, run_dir, self.reports), stdin=subprocess.DEVNULL, stdout=out,
                                           stderr=err, env=env, start_new_session=True, pass_fds=(lock,),
                                           preexec_fn=_die_with_parent(os.getpid()))
            finally:
                os.close(lock)
        pidfd = os.pidfd_open(process.pid)
        self.running[pidfd] = Job(run, run_dir, domain, process, pidfd)
        self.on_start(run)
        return True

    def _reap(self, pidfd: int) -> None:
        job = self.running.pop(pidfd)
        os.close(pidfd)
        code = job.process.wait()
        if job.stopping_since is not None and not job.timed_out:
            return  # stopped by the study: no result, run again on resume
        self._record(job.run, graph_outcome(job.run, job.run_dir, code, time.monotonic() - job.started, job.timed_out,
                                                job.domain))

    def _enforce_deadlines(self) -> None:
        now = time.monotonic()
        for job in self.running.values():
            if job.stopping_since is None and now - job.started > job.run.timeout + GRACE:
                job.timed_out = True
                job.stopping_since = now
                job.process.send_signal(signal.SIGTERM)
            elif job.stopping_since is not None and now - job.stopping_since > STOP_TIMEOUT:
                job.process.kill()

    def stop_all(self) -> None:
        """Stop every run going on (SIGTERM: each stops its nodes; SIGKILL after STOP_TIMEOUT) and wait for it."""
        for job in self.running.values():
            if job.stopping_since is None:
                job.stopping_since = time.monotonic()
                job.process.send_signal(signal.SIGTERM)
        while self.running:
            ready, _, _ = select.select(list(self.running), [], [], 0.5)
            for pidfd in ready:
                job = self.running.pop(pidfd)
                os.close(pidfd)
                job.process.wait()
            self._enforce_deadlines()
