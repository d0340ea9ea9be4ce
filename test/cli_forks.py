"""Many short `python -m pbvs_ros.cli ARGV` processes without a Python start-up and import each.

A server process imports the command modules, the nodes' and rclpy once (what each `pbvs` process
imports to check its command line, 0.5-1 s of CPU), then forks one child per command line:
the child runs the module as `python -m` does (runpy, as __main__, sys.argv set), with stdout and
stderr in files of its own and stdin from /dev/null, and its exit status is the process's. A
`pbvs run NODE` child execs the node as from a shell. At most `workers` children run at once.

Usage: python test/cli_forks.py WORKERS < requests: one JSON line each ({"id", "argv", "stdout",
"stderr"}); one line {"id", "status"} on stdout per child as it ends.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence


def run_cli(argvs: Sequence[Sequence[str]], cwd: str, workers: int = 3, timeout: float = 300.0) -> list[subprocess.CompletedProcess]:
    """Each argv's `python -m pbvs_ros.cli ARGV` (exit status, stdout, stderr, as subprocess.run
    gives them with capture_output and text), run in forks of one server, `workers` at a time."""
    with tempfile.TemporaryDirectory() as tmp:
        requests = [{"id": i, "argv": list(argv), "stdout": f"{tmp}/{i}.out", "stderr": f"{tmp}/{i}.err"}
                    for i, argv in enumerate(argvs)]
        server = subprocess.run([sys.executable, __file__, str(workers)], cwd=cwd, text=True, capture_output=True,
                                input="".join(json.dumps(r) + "\n" for r in requests), timeout=timeout)
        assert server.returncode == 0, server.stderr
        status = {line["id"]: line["status"] for line in map(json.loads, server.stdout.splitlines())}
        assert set(status) == set(range(len(requests))), server.stderr
        return [subprocess.CompletedProcess([sys.executable, "-m", "pbvs_ros.cli", *r["argv"]], status[r["id"]],
                                            Path(r["stdout"]).read_text(), Path(r["stderr"]).read_text())
                for r in requests]


def _child(request: dict) -> None:
    """In the fork: the request's files as fds 0-2, then the module as `python -m pbvs_ros.cli ARGV` runs it."""
    import runpy

    for fd, path, flags in ((0, os.devnull, os.O_RDONLY), (1, request["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                            (2, request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
        opened = os.open(path, flags, 0o644)
        os.dup2(opened, fd)
        os.close(opened)
    sys.argv = ["-m", *request["argv"]]  # runpy puts the module's path first, as -m does
    runpy.run_module("pbvs_ros.cli", run_name="__main__", alter_sys=True)
    sys.exit(0)  # the module returned without sys.exit: a process that ends normally


def serve(workers: int) -> None:
    import warnings

    import importlib
    import pkgutil

    sys.path[0] = os.getcwd()  # as under `python -m`, not this file's folder
    from pbvs_ros import commands, nodes

    # what main() imports first (cli.build_parser: every command module), and what the commands
    # import to check a command line (the nodes' parameters, rclpy); not pbvs_ros.cli itself,
    # which `python -m` runs as __main__ only
    for package in (commands, nodes):
        for module in pkgutil.iter_modules(package.__path__):
            if not module.name.startswith("_"):
                importlib.import_module(f"{package.__name__}.{module.name}")
    importlib.import_module("pbvs_ros.run")
    # Python 3.12 warns of fork() in a process with threads: numpy's BLAS pool, which handles fork
    warnings.filterwarnings("ignore", message=".*use of fork\\(\\) may lead to deadlocks", category=DeprecationWarning)
    pending = [json.loads(line) for line in sys.stdin]
    running: dict[int, int] = {}  # pid -> request id
    while pending or running:
        while pending and len(running) < workers:
            request = pending.pop(0)
            sys.stdout.flush()
            pid = os.fork()
            if pid == 0:
                _child(request)
            running[pid] = request["id"]
        pid, wait_status = os.waitpid(-1, 0)
        print(json.dumps({"id": running.pop(pid), "status": os.waitstatus_to_exitcode(wait_status)}), flush=True)


if __name__ == "__main__":
    serve(int(sys.argv[1]))
