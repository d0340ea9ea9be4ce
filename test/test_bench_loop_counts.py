"""pbvs_ros.bench.loop's counts of frames from the images' write times, on made-up streams: a
steady 100 Hz, and the same with images lost to the reader, whose frames the sim still ran."""
import os

import pytest

from pbvs_ros.bench.loop import frames_written, lockstep_rate

PERIOD = 10_000_000  # [ns] of sim time: 100 frames per second of sim time
T0 = 1_700_000_000_000_000_000  # a wall-clock write time [ns]


def stream(frames: range, wall_period_ns: int, lost: set[int] = frozenset()) -> dict[int, int]:
    """stamp -> write time of frames written every wall_period_ns, without those lost to the reader."""
    return {k * PERIOD: T0 + k * wall_period_ns for k in frames if k not in lost}


def test_the_rate_is_the_periods_between_the_first_and_last_image_over_their_write_times():
    images = stream(range(0, 60), 8_000_000)  # 125 Hz of wall time
    assert lockstep_rate(images, 10 * PERIOD, 40 * PERIOD, PERIOD) == pytest.approx(125.0)


@pytest.mark.parametrize("lost", [{10}, {40}, {10, 11, 40, 41}, {25}, set(range(12, 39))])
def test_images_lost_to_the_reader_do_not_change_the_rate(lost):
    # a frame lost at either end moves that end to the next image received, inside the span it changes nothing
    images = stream(range(0, 60), 8_000_000, lost)
    assert lockstep_rate(images, 10 * PERIOD, 40 * PERIOD, PERIOD) == pytest.approx(125.0)


def test_no_rate_without_two_images_in_the_span():
    assert lockstep_rate(stream(range(0, 10), 8_000_000), 10 * PERIOD, 40 * PERIOD, PERIOD) is None
    assert lockstep_rate(stream(range(0, 60), 8_000_000, set(range(10, 60))), 10 * PERIOD, 40 * PERIOD, PERIOD) is None
    # every image from frame 10 on lost but frame 45's: one image is no span
    only = stream(range(0, 60), 8_000_000, set(range(10, 60)) - {45})
    assert lockstep_rate(only, 10 * PERIOD, 40 * PERIOD, PERIOD) is None


def test_the_frames_written_between_two_readings_count_lost_images_too():
    images = stream(range(0, 100), 8_000_000)
    start, stop = T0 + 20 * 8_000_000, T0 + 70 * 8_000_000  # frames 20 to 69 written in [start, stop)
    assert frames_written(images, start, stop, PERIOD) == 50
    lossy = stream(range(0, 100), 8_000_000, {30, 31, 32, 50})
    assert frames_written(lossy, start, stop, PERIOD) == 50
    assert frames_written(images, stop, stop, PERIOD) == 0  # nothing written in an empty window


BUSY = """
import threading, time
def burn(seconds):
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass
worker = threading.Thread(target=burn, args=(0.3,))
worker.start(); worker.join()  # a thread that has exited by the reading
burn(0.2)
print("ready", flush=True)
time.sleep(30)
"""


def test_cpu_seconds_reads_every_thread_to_well_under_a_clock_tick():
    import subprocess
    import sys

    from pbvs_ros.bench.loop import cpu_seconds, proc_stat

    child = subprocess.Popen([sys.executable, "-c", BUSY], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        seconds, fields = cpu_seconds(child.pid), proc_stat(child.pid)
        # 0.5 s burnt on the threads' own CPU clocks, the exited thread's included, plus the start-up
        assert 0.5 <= seconds < 0.5 + 2.0
        # /proc's user + system time, in ticks, agrees to a tick or two; the clock is read in ns
        assert abs(seconds - (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")) < 0.025
        assert round(seconds * 1e9) % 10_000_000 != 0
        assert cpu_seconds(child.pid) - seconds < 0.005  # asleep: the clock stands still
    finally:
        child.kill()
        child.wait()
