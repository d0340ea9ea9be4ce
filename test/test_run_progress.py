"""Progress, the ground-truth bookkeeping of a run: its outcome stops where the run stops."""
from __future__ import annotations

import numpy as np
import pytest

from pbvs_ros.control import se3
from pbvs_ros.run import Progress

GOAL = se3.transform(np.eye(3), [0.0, 0.0, 0.75])


def pose_at(offset_m: float) -> np.ndarray:
    return se3.transform(np.eye(3), [offset_m, 0.0, 0.75])


def fed(offsets: list[float], max_iterations: int | None = None) -> Progress:
    progress = Progress(GOAL, 1e-3, np.deg2rad(0.2), hold=5, max_iterations=max_iterations)
    for k, offset in enumerate(offsets):
        progress.add(0.04 * k, pose_at(offset))
    return progress


def test_converged_counts_from_the_first_of_five_frames_in_a_row_within_tolerance():
    # frame 3 passes through the goal and leaves it: not converged there; frames 6.. stay
    offsets = [0.1, 0.05, 0.01, 0.0, 0.004, 0.002, 0.0009, 0.0008, 0.0007, 0.0006, 0.0005]
    progress = fed(offsets)
    assert progress.outcome()["iterations"] == 6 and progress.converged_at == 6


def test_frames_after_convergence_or_the_limit_change_nothing_of_the_outcome():
    offsets = [0.1 * 0.5 ** k for k in range(20)]  # within 1 mm from frame 7 (0.78 mm), converged at 11
    run = fed(offsets[:12])
    assert run.converged_at == 7 and run.done
    # a bag holds a few frames more than the live run saw, and a large one beyond them
    bag = fed(offsets + [0.5])
    assert bag.outcome() == run.outcome()
    assert bag.outcome()["final_translation_error_m"] == offsets[11]  # the frame that made it converged
    # the speed of the frame after the outcome's last one (0.5 m in 40 ms) is not a peak of the run
    assert bag.max_linear == run.max_linear == (0.1 - 0.05) / 0.04
    # the optical centre moves by the offsets' differences (no rotation): 0.1 - offsets[11]
    assert bag.path_length == run.path_length == pytest.approx(0.1 - offsets[11], abs=1e-15)
    assert bag.errors[0] == 0.5 and bag.frames == 21  # live values and history go on
    # the iteration limit: 3 iterations are 4 frames, then nothing counts
    limited = fed(offsets, max_iterations=3)
    assert limited.outcome()["iterations"] == 3 and not limited.outcome()["converged"]
    assert limited.outcome()["final_translation_error_m"] == offsets[3]
