"""index.html of a report: self-contained (the PNGs embedded as data: URIs, no script, no network),
linking each figure's SVG and CSV beside it."""
from __future__ import annotations

import base64
import html
import json

STYLE = """body{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:.2em .6em;text-align:left;vertical-align:top}
figure{margin:2em 0}img{max-width:100%}figcaption{color:#444}.omitted{color:#a00}"""


def _value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (dict, list)):
        return json.dumps(value)
    return "" if value is None else str(value)


def summary_rows(summary: dict) -> str:
    rows = []
    for key, value in summary.items():
        if isinstance(value, dict):
            for inner, item in value.items():
                rows.append(f"<tr><th>{html.escape(key)}.{html.escape(str(inner))}</th><td>{html.escape(_value(item))}</td></tr>")
        else:
            rows.append(f"<tr><th>{html.escape(key)}</th><td>{html.escape(_value(value))}</td></tr>")
    return "\n".join(rows)


def figure_block(name: str, title: str, caption: str, png: bytes) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure id="{name}"><h2>{html.escape(title)}</h2>'
            f'<img src="data:image/png;base64,{data}" alt="{html.escape(title)}">'
            f"<figcaption>{html.escape(caption)} "
            f'<a href="{name}.svg">SVG</a> · <a href="{name}.csv">CSV</a></figcaption></figure>')


def page(bag: str, summary: dict, blocks: list[str], omitted: dict[str, str]) -> str:
    """The whole page: summary table, figures, the figures left out and the topic each needs."""
    notes = "".join(f"<li><b>{html.escape(name)}</b>: needs {html.escape(topic)}</li>" for name, topic in omitted.items())
    left_out = f'<h2>Left out</h2><ul class="omitted">{notes}</ul>' if omitted else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>pbvs report: {html.escape(bag)}</title>
<style>{STYLE}</style></head>
<body><h1>pbvs report</h1><p>Bag: <code>{html.escape(bag)}</code> · <a href="summary.json">summary.json</a></p>
<h2>Summary</h2><table>
{summary_rows(summary)}
</table>
{left_out}
{"".join(blocks)}
</body></html>
"""
