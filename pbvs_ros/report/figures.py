"""The report's figures (matplotlib, Agg, no display), each with the exact series it plots.

Every figure function takes the bag's Series (and the decay fit) and returns a `Drawn`: the
figure and its table (columns named with their units, SI and radians; degrees appear only in the
plots). A figure whose topics are missing raises `Missing(topic)`. Times in the tables are the
header stamps [s]; the plots draw them from the first stamp of the bag.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from matplotlib.figure import Figure

from pbvs_ros import names
from pbvs_ros.control import se3
from pbvs_ros.control.screw import screw_from_transform
from pbvs_ros.report.decay import DecayFit, error_norm
from pbvs_ros.report.series import TOPIC_TYPES, Poses, Series, first_by_stamp, seconds

SIZE = (7.0, 4.2)  # [in]
XYZ = ("x", "y", "z")


@dataclass
class Drawn:
    """One figure and the table of what it plots: {header: column (N,)}, in order."""

    name: str
    title: str
    caption: str
    table: dict[str, np.ndarray]
    figure: Figure


class Missing(Exception):
    """A figure cannot be drawn: the bag lacks the topic (or the content) it names."""

    def __init__(self, needs: str) -> None:
        super().__init__(needs)
        self.needs = needs


def _need(series: Series, value: object, relative: str, what: str = "") -> None:
    """Missing(the topic) when `value` is None; a topic the bag has says why it gave nothing."""
    if value is None:
        dropped, recorded = series.dropped.get(relative), series.types.get(relative)
        # the topic is there, but of another type, empty, or none of its messages could be used (a
        # controller's status of before the gain, limits and goal were in it, or non-rigid poses)
        if recorded is not None and recorded != TOPIC_TYPES[relative]:
            why = f" (the bag's is {recorded}, a report reads {TOPIC_TYPES[relative]})"
        elif dropped:
            why = f" (the bag's {dropped} messages on it could not be used: see docs/design.md, Reports)"
        elif recorded is not None and not series.counts.get(relative):
            why = " (the bag has it, with no message)"
        else:
            why = ""
        raise Missing(series.topic(relative) + what + why)


def time_origin(series: Series) -> float:
    """The first stamp [s] of the bag's series: the plots' time zero."""
    firsts = [p.t[0] for p in (series.estimate, series.truth, series.commands, series.status) if p is not None and len(p.stamp_ns)]
    return float(min(firsts)) if firsts else 0.0


def _joined(a: Poses, b: Poses | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps [ns], a's poses, b's poses) on the union of their stamps, the first pose of each
    stamp, NaN where one has none."""
    stamps = np.unique(np.concatenate([a.stamp_ns, b.stamp_ns if b is not None else a.stamp_ns[:0]]))
    out = []
    for poses in (a, b):
        M = np.full((len(stamps), 4, 4), np.nan)
        if poses is not None:
            first = first_by_stamp(poses.stamp_ns)
            for row, stamp in enumerate(stamps):
                if int(stamp) in first:
                    M[row] = poses.c_M_o[first[int(stamp)]]
        out.append(M)
    return stamps, out[0], out[1]


def _camera_in_target(c_M_o: np.ndarray) -> np.ndarray:
    """o_t_c = -R^T t, (N, 3): the optical centre in the target frame."""
    return -np.einsum("nji,nj->ni", c_M_o[:, :3, :3], c_M_o[:, :3, 3])


def _latest(status_stamps: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """Per stamp, the index of the last status row stamped at or before it (-1: none)."""
    return np.searchsorted(status_stamps, stamps, side="right") - 1


def _desired_at(series: Series, stamps: np.ndarray) -> np.ndarray:
    """S* (N, 6) of the latest status at each stamp, NaN before the first or without a status."""
    out = np.full((len(stamps), 6), np.nan)
    status = series.status
    if status is not None:
        order = np.argsort(status.stamp_ns, kind="stable")
        rows = _latest(status.stamp_ns[order], stamps)
        ok = rows >= 0
        out[ok] = status.desired_signal[order][rows[ok]]
    return out


def _axes3d(fig: Figure):
    return fig.add_subplot(projection="3d")


def camera_trajectory(series: Series, fit: DecayFit | str) -> Drawn:
    """The optical centre's path in the target frame (fig. 8 / 21): estimate, and truth if recorded."""
    _need(series, series.estimate, names.TARGET_POSE)
    stamps, estimate, truth = _joined(series.estimate, series.truth)
    est, tru = _camera_in_target(estimate), _camera_in_target(truth)
    table = {"time_s": seconds(stamps)}
    table.update({f"estimate_{a}_m": est[:, i] for i, a in enumerate(XYZ)})
    table.update({f"truth_{a}_m": tru[:, i] for i, a in enumerate(XYZ)})
    fig = Figure(figsize=(6.0, 5.5))
    ax = _axes3d(fig)
    ax.plot(est[:, 0], est[:, 1], est[:, 2], ".-", ms=3, label="estimate (/target/pose)")
    if series.truth is not None:
        ax.plot(tru[:, 0], tru[:, 1], tru[:, 2], "-", lw=1, label="truth")
    ax.scatter([0], [0], [0], marker="^", color="k", label="target origin")
    if series.status is not None:
        goal = _camera_in_target(se3.pose_from_signal(series.status.desired_signal[-1])[None])[0]
        ax.scatter(*goal, marker="*", s=80, color="tab:red", label="desired camera")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.legend(fontsize="small")
    return Drawn("camera_trajectory", "Camera trajectory around the target",
                 "The optical centre in the target frame, o_t_c = -R^T t of c_M_o (paper fig. 8, 21).", table, fig)


def _signal(series: Series, part: slice, name: str, unit: str, scale: float, plot_unit: str, title: str, caption: str) -> Drawn:
    _need(series, series.estimate, names.TARGET_POSE)
    poses = series.estimate
    S = np.array([se3.signal_from_pose(M) for M in poses.c_M_o])[:, part]
    desired = _desired_at(series, poses.stamp_ns)[:, part]
    table = {"time_s": poses.t}
    table.update({f"{name}_{a}_{unit}": S[:, i] for i, a in enumerate(XYZ)})
    table.update({f"desired_{name}_{a}_{unit}": desired[:, i] for i, a in enumerate(XYZ)})
    fig = Figure(figsize=SIZE)
    ax = fig.add_subplot()
    t = poses.t - time_origin(series)
    for i, a in enumerate(XYZ):
        line, = ax.plot(t, S[:, i] * scale, label=a)
        ax.plot(t, desired[:, i] * scale, "--", color=line.get_color(), lw=1)
    ax.set_xlabel("time [s]"), ax.set_ylabel(f"{name} [{plot_unit}]")
    ax.set_title("dashed: S* (/controller/status desired_signal)", fontsize="small")
    ax.legend(fontsize="small"), ax.grid(alpha=0.3)
    return Drawn(f"sensor_{'position' if name == 'X' else 'orientation'}", title, caption, table, fig)


def sensor_position(series: Series, fit: DecayFit | str) -> Drawn:
    return _signal(series, slice(0, 3), "X", "m", 1.0, "m", "Sensor signal: position X",
                   "X = c_t_o, the target's origin in the camera frame, against time; S* dashed (fig. 9, 18).")


def sensor_orientation(series: Series, fit: DecayFit | str) -> Drawn:
    return _signal(series, slice(3, 6), "theta", "rad", float(np.degrees(1.0)), "deg", "Sensor signal: orientation theta",
                   "theta = log(c_R_o), the rotation vector, against time; S* dashed; degrees in the plot, radians in the CSV (fig. 10, 19).")


def led_image_paths(series: Series, fit: DecayFit | str) -> Drawn:
    """The LED barycentres in the image (fig. 20), coloured by time."""
    _need(series, series.points, names.LED_POINTS)
    points = series.points
    if not len(points.stamp_ns):
        raise Missing(series.topic(names.LED_POINTS) + " with points")
    table = {"time_s": seconds(points.stamp_ns), "index_in_message": points.index, "u_px": points.uv[:, 0],
             "v_px": points.uv[:, 1], "area_px": points.area}
    fig = Figure(figsize=(6.4, 5.0))
    ax = fig.add_subplot()
    drawn = ax.scatter(points.uv[:, 0], points.uv[:, 1], c=table["time_s"] - time_origin(series), s=6, cmap="viridis")
    fig.colorbar(drawn, ax=ax, label="time [s]")
    ax.set_xlabel("u [px]"), ax.set_ylabel("v [px]")
    ax.invert_yaxis()  # image rows grow downwards
    ax.set_aspect("equal", adjustable="datalim")
    return Drawn("led_image_paths", "The four LEDs in the image",
                 "Barycentres of the blobs of /leds/points, u right, v down, coloured by time (fig. 20).", table, fig)


def target_in_camera(series: Series, fit: DecayFit | str) -> Drawn:
    """The target's origin in the camera frame (fig. 17): estimate, and truth if recorded."""
    _need(series, series.estimate, names.TARGET_POSE)
    stamps, estimate, truth = _joined(series.estimate, series.truth)
    table = {"time_s": seconds(stamps)}
    table.update({f"estimate_{a}_m": estimate[:, i, 3] for i, a in enumerate(XYZ)})
    table.update({f"truth_{a}_m": truth[:, i, 3] for i, a in enumerate(XYZ)})
    fig = Figure(figsize=(6.0, 5.5))
    ax = _axes3d(fig)
    ax.plot(estimate[:, 0, 3], estimate[:, 1, 3], estimate[:, 2, 3], ".-", ms=3, label="estimate")
    if series.truth is not None:
        ax.plot(truth[:, 0, 3], truth[:, 1, 3], truth[:, 2, 3], "-", lw=1, label="truth")
    ax.scatter([0], [0], [0], marker="o", color="k", label="camera")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.legend(fontsize="small")
    return Drawn("target_in_camera", "Target trajectory in the camera frame",
                 "c_t_o, the target's origin in camera_optical_frame (z forward, y down) (fig. 17).", table, fig)


def _screw_rows(series: Series) -> tuple[np.ndarray, np.ndarray]:
    """(status rows of the screw law, the correction C = M_t M_*^-1 of each), M_t from S* + e."""
    _need(series, series.status, names.CONTROLLER_STATUS)
    status = series.status
    rows = np.array([i for i, law in enumerate(status.law) if law == "screw"], dtype=np.int64)
    if not rows.size:
        raise Missing(series.topic(names.CONTROLLER_STATUS) + " with law screw")
    corrections = np.array([
        se3.pose_from_signal(status.desired_signal[i] + status.e[i]) @ se3.inverse(se3.pose_from_signal(status.desired_signal[i]))
        for i in rows])
    return rows, corrections


UNITS = {"rad", "s", "m", "px", "deg"}


def legend(header: str) -> str:
    """A CSV column's name without its unit (`omega_x_rad_s` -> `omega x`): the plot's axis has the unit it draws in."""
    return " ".join(token for token in header.split("_") if token not in UNITS)


def _per_iteration(series: Series, rows: np.ndarray, columns: dict[str, np.ndarray], scale: float, ylabel: str,
                   name: str, title: str, caption: str, limit: tuple[str, np.ndarray] | None = None) -> Drawn:
    """Each column against the iteration number; `limit` (its header, per row in the columns' unit)
    drawn as +-limit and written as a last column."""
    status = series.status
    table = {"iteration": status.iteration[rows], "time_s": status.t[rows], **columns}
    if limit is not None:
        table[limit[0]] = limit[1]
    fig = Figure(figsize=SIZE)
    ax = fig.add_subplot()
    for header, column in columns.items():
        ax.plot(table["iteration"], column * scale, ".-", ms=3, label=legend(header))
    if limit is not None:
        ax.plot(table["iteration"], limit[1] * scale, "--", color="tab:red", label=legend(limit[0]))
        ax.plot(table["iteration"], -limit[1] * scale, "--", color="tab:red")
    ax.set_xlabel("iteration"), ax.set_ylabel(ylabel), ax.grid(alpha=0.3)
    if len(columns) > 1:
        ax.legend(fontsize="small")
    return Drawn(name, title, caption, table, fig)


def screw_angle(series: Series, fit: DecayFit | str) -> Drawn:
    rows, C = _screw_rows(series)
    angle = np.array([screw_from_transform(M).theta for M in C])
    return _per_iteration(series, rows, {"angle_rad": angle}, float(np.degrees(1.0)), "screw angle theta [deg]", "screw_angle",
                          "Screw angle per iteration",
                          "theta of the screw of M_t M_*^-1 (M_t = the pose the law ran on, S* + e of the status), "
                          "iterations of the screw law (eq. 24, fig. 24).")


def screw_translation_norm(series: Series, fit: DecayFit | str) -> Drawn:
    rows, C = _screw_rows(series)
    norm = np.linalg.norm(C[:, :3, 3], axis=1)
    return _per_iteration(series, rows, {"translation_norm_m": norm}, 1.0, "|translation| [m]", "screw_translation_norm",
                          "Screw translation norm per iteration",
                          "|T_t|, the norm of the translation of M_t M_*^-1, iterations of the screw law (eq. 24-25, fig. 25).")


def _commanded(series: Series) -> tuple[np.ndarray, np.ndarray]:
    """(status rows answered by a /cmd_twist of the same stamp, the twist c_T (N, 6) answering each)."""
    _need(series, series.status, names.CONTROLLER_STATUS)
    _need(series, series.commands, names.CMD_TWIST)
    status, first = series.status, first_by_stamp(series.commands.stamp_ns)
    rows = np.array([i for i, stamp in enumerate(status.stamp_ns) if int(stamp) in first], dtype=np.int64)
    if not rows.size:
        raise Missing(series.topic(names.CMD_TWIST) + " answering the status's iterations")
    return rows, series.commands.c_T[[first[int(status.stamp_ns[i])] for i in rows]]


def commanded_rotation(series: Series, fit: DecayFit | str) -> Drawn:
    rows, c_T = _commanded(series)
    return _per_iteration(series, rows, {f"omega_{a}_rad_s": c_T[:, 3 + i] for i, a in enumerate(XYZ)},
                          float(np.degrees(1.0)), "Omega [deg/s]", "commanded_rotation", "Commanded rotation speed",
                          "Omega, the commanded angular velocity of each iteration, against the limit max_angular_speed "
                          "(114 deg/s in the paper) dashed; deg/s in the plot, rad/s in the CSV (fig. 26).",
                          ("max_angular_speed_rad_s", series.status.max_angular_speed[rows]))


def commanded_translation(series: Series, fit: DecayFit | str) -> Drawn:
    rows, c_T = _commanded(series)
    return _per_iteration(series, rows, {f"v_{a}_m_s": c_T[:, i] for i, a in enumerate(XYZ)},
                          1.0, "V [m/s]", "commanded_translation", "Commanded translation speed",
                          "V, the commanded velocity of the optical centre of each iteration, against the limit "
                          "max_linear_speed (1 m/s in the paper) dashed (fig. 27).",
                          ("max_linear_speed_m_s", series.status.max_linear_speed[rows]))


def commanded_speeds(series: Series, fit: DecayFit | str) -> Drawn:
    """|V| and |Omega| of /cmd_twist against time, with the status's speed limits."""
    _need(series, series.commands, names.CMD_TWIST)
    commands = series.commands
    linear, angular = np.linalg.norm(commands.c_T[:, :3], axis=1), np.linalg.norm(commands.c_T[:, 3:], axis=1)
    limits = np.full((len(linear), 2), np.nan)
    if series.status is not None:
        order = np.argsort(series.status.stamp_ns, kind="stable")
        rows = _latest(series.status.stamp_ns[order], commands.stamp_ns)
        ok = rows >= 0
        limits[ok, 0] = series.status.max_linear_speed[order][rows[ok]]
        limits[ok, 1] = series.status.max_angular_speed[order][rows[ok]]
    table = {"time_s": commands.t, "linear_speed_m_s": linear, "angular_speed_rad_s": angular,
             "max_linear_speed_m_s": limits[:, 0], "max_angular_speed_rad_s": limits[:, 1]}
    fig = Figure(figsize=(SIZE[0], SIZE[1] * 1.4))
    top, bottom = fig.subplots(2, 1, sharex=True)
    t = commands.t - time_origin(series)
    top.plot(t, linear, ".-", ms=3), top.plot(t, limits[:, 0], "--", color="tab:red", label="max_linear_speed")
    bottom.plot(t, np.degrees(angular), ".-", ms=3)
    bottom.plot(t, np.degrees(limits[:, 1]), "--", color="tab:red", label="max_angular_speed")
    top.set_ylabel("|V| [m/s]"), bottom.set_ylabel("|Omega| [deg/s]"), bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        if series.status is not None:
            ax.legend(fontsize="small")
    return Drawn("commanded_speeds", "Commanded speeds",
                 "|V| and |Omega| of /cmd_twist, with the limits of /controller/status dashed (1 m/s, 114 deg/s in the paper).",
                 table, fig)


def error_decay(series: Series, fit: DecayFit | str) -> Drawn:
    """|e| on a log scale, the fitted decay and the law's theory over the fit window."""
    _need(series, series.status, names.CONTROLLER_STATUS)
    status = series.status
    norms = error_norm(status)
    fitted, theory = np.full(len(status), np.nan), np.full(len(status), np.nan)
    caption = "|e| = |S - S*| of /controller/status (m and rad together, as the paper's e)."
    if isinstance(fit, DecayFit):
        window = slice(fit.first, fit.last + 1)
        t = status.t[window] - status.t[fit.first]
        fitted[window] = np.exp(fit.intercept - fit.rate_fitted * t)
        if fit.rate_theory is not None:
            theory[window] = norms[fit.first] * np.exp(-fit.rate_theory * t)
        form = "(1 - lambda)^k" if fit.law == "screw" else "(1 - lambda dt)^k, the sampled exp(-lambda t),"
        theory_text = f"{fit.rate_theory:.4g}" if fit.rate_theory is not None else "none"
        caption += (f" Fit over iterations {fit.iterations[0]}-{fit.iterations[1]}: rate {fit.rate_fitted:.4g} 1/s "
                    f"(factor {fit.factor_fitted:.4g} per iteration); theory {form} with {'the mean adaptive ' if fit.gain_schedule == 'adaptive' else ''}lambda = {fit.gain:g}: "
                    f"{theory_text} 1/s.")
    else:
        caption += f" No fit: {fit}."
    table = {"iteration": status.iteration, "time_s": status.t, "e_norm": norms, "fitted": fitted, "theory": theory}
    fig = Figure(figsize=SIZE)
    ax = fig.add_subplot()
    t = status.t - time_origin(series)
    shown = np.where(norms > 0, norms, np.nan)  # a log axis has no zero
    ax.semilogy(t, shown, ".-", ms=3, label="|e|")
    if isinstance(fit, DecayFit):
        ax.semilogy(t, fitted, "-", lw=2, alpha=0.6, label=f"fit: rate {fit.rate_fitted:.3g} 1/s")
        if fit.rate_theory is not None:
            ax.semilogy(t, theory, "--", color="k", label=f"theory: rate {fit.rate_theory:.3g} 1/s")
    ax.set_xlabel("time [s]"), ax.set_ylabel("|e|"), ax.grid(alpha=0.3, which="both"), ax.legend(fontsize="small")
    return Drawn("error_decay", "Decay of the task error", caption, table, fig)


def perception_error(series: Series, fit: DecayFit | str) -> Drawn:
    """Estimate against truth, at the stamps both have."""
    _need(series, series.estimate, names.TARGET_POSE)
    _need(series, series.truth, names.TRUE_POSE)
    truth = first_by_stamp(series.truth.stamp_ns)
    rows = [(i, truth[int(s)]) for i, s in enumerate(series.estimate.stamp_ns) if int(s) in truth]
    if not rows:
        raise Missing(series.topic(names.TRUE_POSE) + " at the stamps of " + series.topic(names.TARGET_POSE))
    errors = np.array([se3.pose_error(series.estimate.c_M_o[i], series.truth.c_M_o[j]) for i, j in rows]).reshape(-1, 2)
    stamps = series.estimate.stamp_ns[[i for i, _ in rows]]
    table = {"time_s": seconds(stamps), "translation_error_m": errors[:, 0], "rotation_error_rad": errors[:, 1]}
    fig = Figure(figsize=(SIZE[0], SIZE[1] * 1.4))
    top, bottom = fig.subplots(2, 1, sharex=True)
    t = table["time_s"] - time_origin(series)
    top.plot(t, errors[:, 0] * 1e3, ".-", ms=3), bottom.plot(t, np.degrees(errors[:, 1]), ".-", ms=3)
    top.set_ylabel("translation error [mm]"), bottom.set_ylabel("rotation error [deg]"), bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    return Drawn("perception_error", "Perception error",
                 "|t_est - t_true| and the angle of R_est^T R_true of /target/pose against /sim/target_pose_true, "
                 "at the stamps both have.", table, fig)


FIGURES: tuple[Callable[[Series, DecayFit | str], Drawn], ...] = (
    camera_trajectory, sensor_position, sensor_orientation, led_image_paths, target_in_camera, screw_angle,
    screw_translation_norm, commanded_rotation, commanded_translation, commanded_speeds, error_decay, perception_error,
)
