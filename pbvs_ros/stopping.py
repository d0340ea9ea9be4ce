"""How a pbvs process is told to stop: SIGINT or SIGTERM (exit 130 / 143), or its supervisor's end.

`StopSignals` records the first SIGINT or SIGTERM instead of raising, so that a process stops its
work in its own time and then exits with that signal's status (exit_status: 128 + the signal).
rclpy's own handlers, installed by `rclpy.init` after these, call them after shutting rclpy down.

A node started by a supervisor (`pbvs launch`, a test) stops when that supervisor is gone. The
supervisor puts its PID in the child's environment (`child_environment`); the node, once its
signal handlers are in place, calls `watch_parent`: a daemon thread waits on a pidfd of that PID
and sends the node SIGTERM when it exits, so the node stops as on any SIGTERM (bag finalized,
exit status 143), also after a SIGKILL of the supervisor. A pidfd, not PR_SET_PDEATHSIG: the
death signal fires when the parent's forking *thread* ends, which need not be the parent's end.
A node started without the variable (`ros2 run`, a shell, `ros2 launch`) is not watched. The ROS
wheels' bootstrapper re-executes the interpreter with execve, in place: same PID, same parent.

`held_signals` holds SIGINT and SIGTERM over a step that must not be cut mid-way (importing rclpy,
whose C extension's initialisation turns a KeyboardInterrupt into an ImportError and a traceback;
rclpy.init and create_node) and delivers the first one, to the handlers in place, when it is done.
"""
from __future__ import annotations

import os
import select
import signal
import threading
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

from pbvs_ros import exit_status

PARENT_PID_ENV = "PBVS_PARENT_PID"
SIGNAL_STOP_IS_SUCCESS_ENV = "PBVS_SIGNAL_STOP_IS_SUCCESS"
SIGNAL_STATUS = {signal.SIGINT: exit_status.SIGINT, signal.SIGTERM: exit_status.SIGTERM}


REPEAT_AFTER = 0.5  # [s] a signal this long after the first one is a second request


class StopSignals:
    """While installed, SIGINT and SIGTERM are recorded (the first one wins) and `then()` is called.

    Installed only from the main thread (Python's rule for signal handlers); elsewhere it records
    nothing. Use as a context manager: the previous handlers come back at the end.
    """

    def __init__(self, then: Callable[[], Any] | None = None) -> None:
        self.received: int | None = None
        self.count = 0  # signals received: a second one cuts a stop's waits short
        self.first_ns: int | None = None  # [ns, system time] when the first one came
        self.last_at: float | None = None  # [s, monotonic] when the last one came
        self.first_at: float | None = None  # [s, monotonic] when the first one came
        self._then = then
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for number in SIGNAL_STATUS:
                self._previous[number] = signal.signal(number, self._record)
        return self

    def __exit__(self, *exc: object) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()

    def _record(self, number: int, frame: object) -> None:
        self.count += 1
        self.last_at = time.monotonic()
        if self.received is None:
            self.received, self.first_ns, self.first_at = number, time.time_ns(), self.last_at
        if self._then is not None:
            self._then()

    def repeated(self, after: float = REPEAT_AFTER) -> bool:
        """Whether a second signal came at least `after` [s] after the first: Ctrl-C under `ros2
        launch` gives each process two SIGINTs at once (the terminal's, then launch's), which
        is one request to stop, not a second one to hurry."""
        return self.count >= 2 and self.last_at is not None and self.first_at is not None and self.last_at - self.first_at >= after

    def status(self, otherwise: int = exit_status.OK) -> int:
        """130 / 143 if SIGINT / SIGTERM came, else `otherwise`."""
        return SIGNAL_STATUS[self.received] if self.received is not None else otherwise

    def node_status(self, otherwise: int = exit_status.OK) -> int:
        """A node's exit status: `status`, but 0 for a signal when PBVS_SIGNAL_STOP_IS_SUCCESS=1.

        `ros2 launch` logs any non-zero exit as "process has died", also the SIGINT it sends every
        process at its own shutdown; the launch file sets the variable so that a node it stops
        exits 0 there, as rclcpp nodes do. Everywhere else a stop by a signal is 130 / 143.
        """
        if self.received is not None and os.environ.get(SIGNAL_STOP_IS_SUCCESS_ENV) == "1":
            return exit_status.OK
        return self.status(otherwise)


@contextmanager
def held_signals() -> Iterator[StopSignals]:
    """SIGINT and SIGTERM held during the block, the first one then raised with the previous handlers back.

    A block that raises delivers no held signal: its own exception goes on.
    """
    with StopSignals() as held:
        yield held
    if held.received is not None:
        signal.raise_signal(held.received)


def child_environment() -> dict[str, str]:
    """This process's environment plus its PID as the parent to watch."""
    return {**os.environ, PARENT_PID_ENV: str(os.getpid())}


def watched_parent() -> int | None:
    """The PID the environment names as the parent to watch; None when there is none."""
    text = os.environ.get(PARENT_PID_ENV, "")
    return int(text) if text.isdigit() else None


def watch_parent(stop_signal: int = signal.SIGTERM) -> threading.Thread | None:
    """Send this process `stop_signal` when the parent named by PBVS_PARENT_PID exits.

    Call it once the process's handler of `stop_signal` is installed. If that parent is already
    gone (this process was reparented before it got here), the signal is sent at once.
    """
    parent = watched_parent()
    if parent is None:
        return None
    if os.getppid() != parent:
        os.kill(os.getpid(), stop_signal)
        return None
    try:
        pidfd = os.pidfd_open(parent)
    except ProcessLookupError:  # exited since getppid()
        os.kill(os.getpid(), stop_signal)
        return None

    def wait_for_exit() -> None:
        select.select([pidfd], [], [])
        os.close(pidfd)
        os.kill(os.getpid(), stop_signal)

    thread = threading.Thread(target=wait_for_exit, name="parent_watch", daemon=True)
    thread.start()
    return thread
