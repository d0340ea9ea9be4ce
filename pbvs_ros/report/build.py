"""A report written into a folder: DIR/index.html, summary.json and per figure NAME.png/.svg/.csv."""
from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pbvs_ros.report import figures, page, summary as summaries
from pbvs_ros.report.decay import fit_decay
from pbvs_ros.report.series import Series


FIGURE_SUFFIXES = (".png", ".svg", ".csv")  # the files of one figure


@dataclass
class Report:
    """What `write_series_report` wrote."""

    html: Path
    summary_path: Path
    figures: list[str]
    omitted: dict[str, str]
    summary: dict


def _cell(value: object) -> str:
    if isinstance(value, (int, np.integer)):
        return repr(int(value))
    return repr(float(value))


def table_csv(table: dict[str, np.ndarray]) -> str:
    """The table as CSV: a header row, one row per sample, every float as repr (full precision)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(table)
    for row in zip(*table.values()):
        writer.writerow([_cell(v) for v in row])
    return out.getvalue()


def default_directory(bag: str | os.PathLike) -> Path:
    """BAG_report beside the bag (`run.mcap` -> `run_report`; `.` or `..` by the folder's real name)."""
    path = Path(bag)
    if path.name in ("", ".."):  # `pbvs report .` inside the bag: '.' has no name to put beside
        path = path.resolve()
    stem = path.stem if path.suffix == ".mcap" else path.name
    return path.with_name(stem + "_report")


def write_series_report(series: Series, directory: Path, translation_tolerance: float, rotation_tolerance: float,
                        max_iterations: int) -> Report:
    """The report of `series` into `directory`; a bag's overflowing or NaN values are computed and
    drawn as inf and NaN without numpy's warnings on stderr (its message is the report's line)."""
    with np.errstate(all="ignore"):
        return _write(series, directory, translation_tolerance, rotation_tolerance, max_iterations)


def _write(series: Series, directory: Path, translation_tolerance: float, rotation_tolerance: float,
           max_iterations: int) -> Report:
    directory.mkdir(parents=True, exist_ok=True)
    fit = fit_decay(series.status, series.commands) if series.status is not None else "needs /controller/status"
    table = summaries.summary(series, fit, translation_tolerance, rotation_tolerance, max_iterations)
    drawn, omitted, blocks = [], {}, []
    for function in figures.FIGURES:
        name = function.__name__
        try:
            figure = function(series, fit)
            figure.figure.suptitle(figure.title)  # the PNG and SVG stand alone too
            png = io.BytesIO()
            figure.figure.savefig(png, format="png", dpi=100)
            figure.figure.savefig(directory / f"{name}.svg", format="svg")
        except figures.Missing as missing:
            omitted[name] = missing.needs
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as error:  # a series matplotlib cannot draw
            omitted[name] = f"a drawable series ({error})"
        if name in omitted:  # an older report's files of it in this folder would pass for this bag's
            for suffix in FIGURE_SUFFIXES:
                (directory / f"{name}{suffix}").unlink(missing_ok=True)
            continue
        (directory / f"{name}.png").write_bytes(png.getvalue())
        (directory / f"{name}.csv").write_text(table_csv(figure.table))
        blocks.append(page.figure_block(name, figure.title, figure.caption, png.getvalue()))
        drawn.append(name)
    table["figures"] = drawn
    table["omitted"] = omitted
    summary_path = directory / "summary.json"
    summary_path.write_text(json.dumps(summaries.json_value(table), indent=1, allow_nan=False) + "\n")
    html_path = directory / "index.html"
    html_path.write_text(page.page(series.path, table, blocks, omitted))
    return Report(html_path, summary_path, drawn, omitted, table)
