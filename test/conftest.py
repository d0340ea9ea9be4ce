"""Test-run isolation: DDS traffic stays on this host and on a domain of its own."""
import os
import sys


def pytest_configure(config):
    # One domain per test run (pytest process), so parallel runs on one machine never cross-talk;
    # 1..200 stays within the ports Fast DDS can open for a domain.
    os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
