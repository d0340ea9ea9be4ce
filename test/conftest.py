"""Test-run isolation: DDS traffic stays on this host and on a domain of its own."""
import os
import sys
from pathlib import Path

TEST_PROFILE = Path(__file__).with_name("fastdds_tests.xml")


def domain_id() -> int:
    """A DDS domain of this pytest process's own, in 1..200 (the ports Fast DDS can open for a domain).

    One per test run, so that parallel runs on one machine never cross-talk; under pytest-xdist
    (`-n N`) the run is keyed by the controlling process and each worker takes its own slot of
    it, so two workers of one run never share a domain."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers <= 1:
        return 1 + os.getpid() % 200
    worker = int(os.environ["PYTEST_XDIST_WORKER"].removeprefix("gw"))
    return 1 + (os.getppid() % (200 // workers)) * workers + worker


def pytest_configure(config):
    os.environ["ROS_DOMAIN_ID"] = str(domain_id())
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    # writers' heartbeats every 100 ms, not 3 s: a stopping node's wait for its readers'
    # acknowledgements ends at once (fastdds_tests.xml); a profile of the caller's own wins
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(TEST_PROFILE))
    # Hypothesis's per-example deadline (200 ms) is a timing assert: on a loaded 2-core machine a
    # pure test failed by it ("Unreliable test timings!"). Tests assert behaviour, not speed.
    from hypothesis import settings

    settings.register_profile("pbvs", deadline=None)
    settings.load_profile("pbvs")


def pytest_collection_modifyitems(config, items):
    # Tests of real processes over DDS depend on scheduling on a shared 2-core machine: they get
    # two reruns, and pytest's summary still reports every rerun (R), so flakiness stays visible.
    import pytest

    for item in items:
        if item.get_closest_marker("dds") is not None:
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
