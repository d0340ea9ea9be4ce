"""Test-run isolation: DDS traffic stays on this host and on a domain of its own."""
import os
import sys


def pytest_configure(config):
    # One domain per test run (pytest process), so parallel runs on one machine never cross-talk;
    # 1..200 stays within the ports Fast DDS can open for a domain.
    os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)


def pytest_collection_modifyitems(config, items):
    # Tests of real processes over DDS depend on scheduling on a shared 2-core machine: they get
    # two reruns, and pytest's summary still reports every rerun (R), so flakiness stays visible.
    import pytest

    for item in items:
        if item.get_closest_marker("dds") is not None:
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
