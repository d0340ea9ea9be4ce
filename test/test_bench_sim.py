"""`pbvs bench sim`'s supersampling figures (pbvs_ros/bench/sim.py): what each level buys, against the truth."""
import math
import time

from pbvs_ros.bench.sim import SUPERSAMPLING_LEVELS, _supersampling_figures


def test_finer_supersampling_brings_the_barycenters_and_the_goal_pose_nearer_the_truth():
    figures = _supersampling_figures(8, time.thread_time)
    keys = ("render_ms_median", "barycenter_error_px_p95", "barycenter_error_px_max",
            "goal_pose_error_mm_max", "goal_pose_error_deg_max")
    assert set(figures) == {f"{key}_supersampling_{level}" for key in keys for level in SUPERSAMPLING_LEVELS}
    assert all(math.isfinite(value) and value > 0 for value in figures.values())
    coarse, default, fine = (f"_supersampling_{level}" for level in (1, 4, 6))
    for key in ("barycenter_error_px_p95", "goal_pose_error_mm_max"):
        assert figures[key + fine] < figures[key + default] < figures[key + coarse]
    # the default's images put the paper's goal well inside the convergence criterion (1 mm, 0.1 deg)
    assert figures["barycenter_error_px_max" + default] < 0.1
    assert figures["goal_pose_error_mm_max" + default] < 0.5 and figures["goal_pose_error_deg_max" + default] < 0.05
