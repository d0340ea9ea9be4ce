"""Whether this host can build C extensions: setup.py builds POSIT's (optional) only where it can."""
import os
import shlex
import subprocess
import sysconfig


def c_compiler_works() -> bool:
    """True if the compiler setuptools would use ($CC, else Python's own CC) compiles a C file."""
    command = shlex.split(os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc")
    try:
        done = subprocess.run([*command, "-x", "c", "-c", "-o", os.devnull, "-"], input="int f(void) { return 0; }\n",
                              capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0
