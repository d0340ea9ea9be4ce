"""A study's results.csv (one row per run) and index.html comparing the laws (matplotlib, Agg).

The page is self-contained: its plots are PNGs embedded as data URLs, no script, no network. It
links each run's own report (runs/RUN_ID/report/index.html) when there is one, and its logs.
"""
from __future__ import annotations

import base64
import csv
import html
import io
from pathlib import Path
from typing import Any
from urllib.parse import quote

from pbvs_ros.study.results import ResultsDir, write_atomically
from pbvs_ros.study.spec import Study

OUTCOME_COLUMNS = ("status", "exit_status", "converged", "iterations", "final_translation_error_m",
                   "final_rotation_error_rad", "max_linear_speed", "max_angular_speed", "path_length_m",
                   "wall_time_s", "graph_wall_time_s", "log_dir", "ros_domain_id")


def rows(study: Study, results: ResultsDir) -> list[dict[str, Any]]:
    """One row per run of the study that has a result, in the study's order: parameters then outcome."""
    found = []
    for run in study.runs:
        result = results.result(run.run_id, run.parameters())
        if result is not None:
            found.append({**result["parameters"], **{key: result["outcome"].get(key) for key in OUTCOME_COLUMNS}})
    return found


def columns(table: list[dict[str, Any]]) -> list[str]:
    """Every parameter column (in first-seen order), then the outcome's."""
    names: list[str] = []
    for row in table:
        names += [key for key in row if key not in names and key not in OUTCOME_COLUMNS]
    return names + list(OUTCOME_COLUMNS)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return " ".join(_cell(v) for v in value)
    return str(value)


def write_csv(table: list[dict[str, Any]], path: Path) -> None:
    stream = io.StringIO()
    writer = csv.DictWriter(stream, fieldnames=columns(table), lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({key: _cell(row.get(key)) for key in writer.fieldnames})
    write_atomically(path, stream.getvalue())


def case_of(row: dict[str, Any]) -> str:
    """What a run is besides its law: its id without the law's prefix."""
    return row["run_id"].removeprefix(str(row["law"])).lstrip("_") or "-"


def _png(figure) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def plots(table: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """(title, PNG data URL) of each plot: iterations against theta_x per law, convergence rate per
    condition, path length and peak speeds per run."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot

    lawnames = list(dict.fromkeys(row["law"] for row in table))
    conditions = list(dict.fromkeys(row["condition"] for row in table))
    figures = []

    figure, axes = pyplot.subplots(figsize=(6.4, 3.6))
    for law in lawnames:
        for condition in conditions:
            points = sorted((row["theta_x_deg"], row["iterations"]) for row in table
                            if row["law"] == law and row["condition"] == condition and row["theta_x_deg"] is not None
                            and row["converged"])
            if points:
                label = law if len(conditions) == 1 else f"{law}, {condition}"
                axes.plot(*zip(*points), marker="o", label=label)
    axes.set_xlabel("theta_x [deg]")
    axes.set_ylabel("iterations to convergence")
    axes.grid(True, alpha=0.3)
    if axes.lines:
        axes.legend(fontsize="small")
    figures.append(("Iterations against theta_x (converged runs)", _png(figure)))
    pyplot.close(figure)

    def bars(title: str, ylabel: str, groups: list[str], value) -> None:
        figure, axes = pyplot.subplots(figsize=(max(6.4, 0.5 * len(groups) * len(lawnames)), 3.6))
        width = 0.8 / max(len(lawnames), 1)
        for index, law in enumerate(lawnames):
            heights = [value(law, group) for group in groups]
            axes.bar([g + (index - (len(lawnames) - 1) / 2) * width for g in range(len(groups))],
                     [h if h is not None else 0.0 for h in heights], width, label=law)
        axes.set_xticks(range(len(groups)), groups, rotation=30, ha="right", fontsize="small")
        axes.set_ylabel(ylabel)
        axes.grid(True, axis="y", alpha=0.3)
        axes.legend(fontsize="small")
        figures.append((title, _png(figure)))
        pyplot.close(figure)

    def of(law: str, key: str, group: str) -> list[dict[str, Any]]:
        return [row for row in table if row["law"] == law and (case_of(row) if key == "case" else row[key]) == group]

    def rate(law: str, condition: str) -> float | None:
        runs = of(law, "condition", condition)
        return sum(bool(row["converged"]) for row in runs) / len(runs) if runs else None

    def value(column: str):
        def one(law: str, case: str) -> float | None:
            found = [row[column] for row in of(law, "case", case) if row[column] is not None]
            return found[0] if found else None
        return one

    cases = list(dict.fromkeys(case_of(row) for row in table))
    bars("Convergence rate per condition", "converged runs [fraction]", conditions, rate)
    bars("Path length of the optical centre", "path length [m]", cases, value("path_length_m"))
    bars("Peak linear speed", "max |V| [m/s]", cases, value("max_linear_speed"))
    bars("Peak angular speed", "max |Omega| [rad/s]", cases, value("max_angular_speed"))
    return figures


def _table(header: list[str], body: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    lines = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in body)
    return f"<table><tr>{head}</tr>{lines}</table>"


def iterations_cell(row: dict[str, Any] | None) -> str:
    if row is None:
        return ""
    if row["status"] in ("failed", "timeout"):
        return f"{row['status']} (exit {row['exit_status']})"
    if row["converged"]:
        return f"{row['iterations']}"
    return (f"{row['iterations']} (not converged: |dX| {_number(row['final_translation_error_m'], 1e3)} mm, "
            f"{_number(row['final_rotation_error_rad'], 57.29577951308232)} deg)")


def write_html(study: Study, table: list[dict[str, Any]], results: ResultsDir, path: Path) -> None:
    """DIR/index.html: the comparison tables, the plots and every run with its links."""
    lawnames = list(dict.fromkeys(row["law"] for row in table))
    cases = list(dict.fromkeys(case_of(row) for row in table))
    by = {(row["law"], case_of(row)): row for row in table}
    iterations = _table(["run"] + lawnames, [[html.escape(case)] + [iterations_cell(by.get((law, case))) for law in lawnames]
                                              for case in cases])
    conditions = list(dict.fromkeys(row["condition"] for row in table))
    rates = []
    for condition in conditions:
        cells = []
        for law in lawnames:
            runs = [row for row in table if row["law"] == law and row["condition"] == condition]
            cells.append(f"{sum(bool(r['converged']) for r in runs)}/{len(runs)}" if runs else "")
        rates.append([html.escape(condition)] + cells)
    every = []
    for row in table:
        run_dir = results.run_dir(row["run_id"])
        link = quote(f"runs/{row['run_id']}")
        report = f'<a href="{link}/report/index.html">report</a>' if (run_dir / "report" / "index.html").is_file() else ""
        logs = f'<a href="{link}/logs/">logs</a>' if row.get("log_dir") else ""
        every.append([html.escape(row["run_id"]), html.escape(row["condition"]), html.escape(row["status"]),
                      _cell(row["iterations"]), _number(row["final_translation_error_m"], 1e3),
                      _number(row["final_rotation_error_rad"], 57.29577951308232), _number(row["path_length_m"]),
                      _number(row["max_linear_speed"]), _number(row["max_angular_speed"]), _number(row["wall_time_s"]),
                      " ".join(filter(None, (report, logs)))])
    figures = "".join(f"<figure><img src=\"{url}\" alt=\"{html.escape(title)}\"><figcaption>{html.escape(title)}"
                      "</figcaption></figure>" for title, url in plots(table)) if table else "<p>No run has ended yet.</p>"
    missing = len(study.runs) - len(table)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>pbvs study {html.escape(study.name)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:80em}}table{{border-collapse:collapse;margin:1em 0}}
td,th{{border:1px solid #bbb;padding:0.2em 0.6em;text-align:right}}td:first-child{{text-align:left}}
figure{{display:inline-block;margin:0.5em}}img{{max-width:100%}}</style></head>
<body><h1>Study {html.escape(study.name)}</h1>
<p>{len(table)} of {len(study.runs)} runs ended{f", {missing} still to run (resume the study)" if missing else ""};
{sum(bool(r['converged']) for r in table)} converged, {sum(r['status'] in ('failed', 'timeout') for r in table)} failed.
Data: <a href="results.csv">results.csv</a>, spec: <a href="study.yaml">study.yaml</a>.</p>
<h2>Iterations to convergence per law</h2>{iterations}
<h2>Convergence per condition (converged / runs)</h2>{_table(["condition"] + lawnames, rates)}
<h2>Plots</h2>{figures}
<h2>Every run</h2>{_table(["run", "condition", "status", "iterations", "final |dX| [mm]", "final rotation [deg]",
                           "path [m]", "max |V| [m/s]", "max |Omega| [rad/s]", "wall time [s]", ""], every)}
</body></html>
"""
    write_atomically(path, page)


def _number(value: Any, scale: float = 1.0) -> str:
    return "" if value is None else f"{value * scale:.4g}"


def write_page(study: Study, results: ResultsDir) -> tuple[Path, Path]:
    """DIR/results.csv and DIR/index.html from the runs' result.json files; their paths."""
    table = rows(study, results)
    csv_path, html_path = results.path / "results.csv", results.path / "index.html"
    write_csv(table, csv_path)
    write_html(study, table, results, html_path)
    return csv_path, html_path
