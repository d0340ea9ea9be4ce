"""A study's results directory, resumable: what is there is done, what is missing is still to run.

    DIR/study.yaml                 the spec the study ran (a resumed study must match it)
    DIR/.lock                      flock'ed by the study running into DIR (one at a time)
    DIR/runs/RUN_ID/attempts.log   one line per start of the run (time, study PID)
    DIR/runs/RUN_ID/logs/          its `pbvs launch --log-dir` (every node's log, launch.json/.log)
    DIR/runs/RUN_ID/result.json    {"parameters": ..., "outcome": ...}, written once the run ended
    DIR/results.csv, DIR/index.html  (page.py)

Every file is written to a temporary name beside it and renamed: a study killed at any moment
leaves whole files or none.
"""
from __future__ import annotations

import fcntl
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from pbvs_ros.study.spec import Study

RESULT = "result.json"

# settings a study's results did not record before they were added, with the value those runs had
ADDED_SETTINGS = {"composed": False}


def write_atomically(path: Path, text: str) -> None:
    """`text` to `path` through a temporary file in the same folder, flushed to disk, then renamed.
    Its mode is that of a file `open` makes (mkstemp's is 0600: a page nobody else could read)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "w") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


class ResultsDir:
    """DIR of a study: its recorded spec and one folder per run."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def run_dir(self, run_id: str) -> Path:
        return self.path / "runs" / run_id

    def claim(self, study: Study, replace_spec: bool = False) -> None:
        """Make DIR the study's for this process's life (DIR/.lock), record its spec or check it is the one recorded.

        ValueError when another study runs into DIR, DIR records another spec (unless
        `replace_spec`), holds files and no study (`-o .` would overwrite its index.html), or
        cannot be written."""
        recorded = self.path / "study.yaml"
        text = yaml.safe_dump(study.spec, sort_keys=True)
        try:
            if self.path.is_dir() and not recorded.is_file():
                # a study killed before its study.yaml was written leaves only its lock and temporary file
                others = [p.name for p in self.path.iterdir() if p.name != ".lock" and not p.name.startswith(".study.yaml.")]
                if others:
                    raise ValueError(f"-o {self.path}: it holds files ({', '.join(sorted(others)[:3])}, ...) and no study "
                                     "(study.yaml): give a new or empty DIR")
            self.path.mkdir(parents=True, exist_ok=True)
            self._take_lock()
            if recorded.is_file() and not replace_spec:
                try:
                    before = yaml.safe_load(recorded.read_text())
                except (yaml.YAMLError, UnicodeDecodeError):
                    before = None
                if not isinstance(before, dict):  # edited by hand, or not ours
                    raise ValueError(f"-o {self.path}: its study.yaml is not a study's spec: give another -o DIR, "
                                     "or --replace-spec to run this one into it")
                if before != study.spec:
                    changed = sorted(k for k in set(before) | set(study.spec) if before.get(k) != study.spec.get(k))
                    raise ValueError(f"{self.path} holds another study ({recorded} differs in {', '.join(changed)}): "
                                     "give another -o DIR, or --replace-spec to run this one into it")
                return
            write_atomically(recorded, text)
        except OSError as error:
            self.release()
            raise ValueError(f"-o {self.path}: {error.strerror or error}") from None
        except ValueError:
            self.release()
            raise

    def _take_lock(self) -> None:
        """flock DIR/.lock (not inherited by the runs; freed when this process ends, SIGKILL included).
        Two studies into one DIR would run the same runs and remove each other's logs."""
        fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise ValueError(f"-o {self.path}: another study (pid {holder}) is running into it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)  # fd left open: the lock lasts until release() or this process's end
        self._lock_fd = fd

    def release(self) -> None:
        """Give DIR up (the study is over): close the lock's descriptor, if this process holds it."""
        fd, self._lock_fd = getattr(self, "_lock_fd", None), None
        if fd is not None:
            os.close(fd)

    def result(self, run_id: str, parameters: dict[str, Any] | None = None) -> dict[str, Any] | None:
        """The run's result.json, or None when it has none (never ran, or stopped before it ended), a damaged one, or,
        given the run's `parameters`, when it was made with others (a spec replaced by --replace-spec
        whose base changed: same run id, other settings)."""
        path = self.run_dir(run_id) / RESULT
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        if not (isinstance(result, dict) and isinstance(result.get("parameters"), dict)
                and isinstance(result.get("outcome"), dict) and "status" in result["outcome"]):
            return None  # not one that record() wrote (edited by hand): the run is run again
        if parameters is not None:
            # a setting added since (composed) is missing from an older result: it ran at the default
            recorded = {**ADDED_SETTINGS, **result["parameters"]}
            if recorded != json.loads(json.dumps({**ADDED_SETTINGS, **parameters})):
                return None
        # an older result's row in results.csv shows the setting it ran with, not an empty cell
        result["parameters"] = {**ADDED_SETTINGS, **result["parameters"]}
        return result

    def begin(self, run_id: str) -> Path:
        """A fresh attempt of the run: its old result (--retry-failed), logs and report (the bag of a
        killed attempt) gone, one more line in attempts.log; the run's folder."""
        import shutil

        folder = self.run_dir(run_id)
        # first: a retry killed half-way must not leave the failed result beside the new attempt's logs
        (folder / RESULT).unlink(missing_ok=True)
        for old in ("logs", "report"):
            shutil.rmtree(folder / old, ignore_errors=True)
        (folder / "logs").mkdir(parents=True, exist_ok=True)
        with open(folder / "attempts.log", "a") as stream:
            stream.write(f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())} pid {os.getpid()}\n")
        return folder

    def attempts(self, run_id: str) -> int:
        try:
            return len((self.run_dir(run_id) / "attempts.log").read_text().splitlines())
        except OSError:
            return 0

    def record(self, run_id: str, parameters: dict[str, Any], outcome: dict[str, Any]) -> dict[str, Any]:
        """Write the run's result.json (atomically); the result."""
        result = {"parameters": parameters, "outcome": outcome}
        write_atomically(self.run_dir(run_id) / RESULT, json.dumps(result, indent=1, allow_nan=False) + "\n")
        return result
