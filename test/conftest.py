"""Test-run isolation (DDS on this host, on a domain of its own), the run's DDS profile, and the order
in which `make test` hands the files to its workers."""
import os
import signal
import sys
from pathlib import Path

TEST_PROFILE = Path(__file__).with_name("fastdds_tests.xml")
# Files of few but long tests (graph runs), the longest first: `make test` hands them to its
# workers before the others (--dist loadfile --no-loadscope-reorder), so that none of them starts
# last and keeps one worker busy while the other is idle. xdist's own order (most tests first)
# gave them last. By `make test`'s durations per file (20 s and more); the others come after them,
# short ones that fill the end.
LONG_FILES = ("test_hosts.py", "test_loop.py", "test_following_target.py", "test_study.py", "test_following_plant.py",
              "test_stopping.py", "test_recorder_faults.py", "test_bag_loop.py", "test_sim_node.py", "test_params.py",
              "test_report_figures.py", "test_recorder_player.py", "test_controller_safety.py", "test_node_runtime.py",
              "test_fuzz_nodes.py", "test_package.py", "test_bag_damage.py", "test_exit_status.py", "test_namespaces.py",
              "test_bench_loop.py", "test_sim_scene.py", "test_closed_loop.py", "test_report_inputs.py", "test_soak.py")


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
    # a background job of a non-interactive shell (a CI runner's script, `cmd &`) starts with SIGINT
    # ignored, and every process the tests start inherits that, unless some rclpy context of the
    # worker happens to have its handler installed: the tests that Ctrl-C a child (test_stopping)
    # then failed by the order of the files in the worker. The tests run with SIGINT at its default.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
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
    # the long files first, then the others as xdist orders them (most tests first); a file's
    # tests keep their order (a stable sort)
    counts: dict[str, int] = {}
    for item in items:
        counts[item.path.name] = counts.get(item.path.name, 0) + 1
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: (rank.get(item.path.name, len(rank)), -counts[item.path.name], item.path.name))
