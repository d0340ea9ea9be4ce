"""When a pose is fresh enough to act on: the controller's rules on a pose's stamp and frame.

A controller that acts on an old pose drives the camera towards where the target *was*: a bag
replayed on `/target/pose`, or a stalled estimator, then moves the robot away from the goal at
full speed. A pose is acted on only if

1. its frame is camera_optical_frame (the frame the law's c_M_o is in);
2. its stamp is within `max_age` of the node clock, behind it (stale) or ahead of it (from the
   future: a clock the pose's source does not share);
3. its stamp is not older than the last pose acted on (out of order).

The clock is the node's: sim time under `use_sim_time`. In lockstep the sim holds its clock at
frame k's stamp until the command answering frame k is applied, so a pose of frame k is exactly
0 s old there; in free-run it is as old as the pipeline's latency. If the clock itself goes back
beyond `max_age` before the last pose acted on (a restarted sim), the order of the earlier poses
is forgotten: they belong to another run. Times are integer nanoseconds, so lockstep's age is
exactly 0.
"""
from __future__ import annotations

NS_PER_S = 1_000_000_000


class Freshness:
    """The three rules above, with the stamp of the last pose acted on."""

    def __init__(self, max_age: float, frame: str) -> None:
        self.max_age_ns = round(max_age * NS_PER_S)
        self.frame = frame
        self.last_ns: int | None = None

    def refusal(self, stamp_ns: int, frame_id: str, now_ns: int) -> str | None:
        """None if a pose stamped `stamp_ns` in `frame_id` may be acted on at `now_ns`, else the rule it breaks."""
        if frame_id != self.frame:
            return f"wrong frame: {frame_id!r}, not {self.frame!r}"
        age_ns = now_ns - stamp_ns
        max_age = self.max_age_ns / NS_PER_S
        if age_ns > self.max_age_ns:
            return f"stale: stamped {age_ns / NS_PER_S:.3f} s before the clock (pose_max_age {max_age:g} s)"
        if -age_ns > self.max_age_ns:
            return f"from the future: stamped {-age_ns / NS_PER_S:.3f} s after the clock (pose_max_age {max_age:g} s)"
        if self.last_ns is not None and now_ns < self.last_ns - self.max_age_ns:
            self.last_ns = None  # the clock went back: a new run
        if self.last_ns is not None and stamp_ns < self.last_ns:
            return f"out of order: stamped {(self.last_ns - stamp_ns) / NS_PER_S:.3f} s before the last pose acted on"
        return None

    def acted_on(self, stamp_ns: int) -> None:
        """Record the stamp of a pose the controller acted on: older ones are refused from now on."""
        self.last_ns = stamp_ns if self.last_ns is None else max(self.last_ns, stamp_ns)
