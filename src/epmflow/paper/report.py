"""The report: one self-contained HTML page (images embedded) and the same in markdown.

Each figure is shown with the paper's caption and its verdict rows (:mod:`.figures`); a table
at the top lists every verdict. Both files are written atomically (:func:`epmflow.io.write_bytes`).
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

__all__ = ["write_report"]

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;max-width:1100px;margin:0 auto;
padding:1em 1.5em;line-height:1.45;color:#222}
h1{font-size:1.6em}h2{font-size:1.25em;margin-top:2em;border-bottom:1px solid #ccc}
img{max-width:100%;height:auto;display:block;margin:0.5em auto}
figure{margin:0}figcaption{font-size:0.9em;color:#444;background:#f6f6f6;padding:0.5em 0.8em;
border-left:3px solid #999}
table{border-collapse:collapse;width:100%;font-size:0.85em;margin:0.8em 0;table-layout:auto}
th,td{border:1px solid #ccc;padding:0.3em 0.5em;vertical-align:top;text-align:left;
overflow-wrap:break-word}
td.fig{white-space:nowrap}
th{background:#eee}.agrees{color:#176317;font-weight:600}.differs{color:#a33;font-weight:600}
.notcomparable{color:#666;font-weight:600}.note{font-size:0.9em;color:#555}
.dependsonthediscretisation,.notresolved{color:#8a5a00;font-weight:600}
"""


_BEYOND = ("Not in the paper: the wide-gap Couette cell of a rheometer (the paper closes on "
           "experiments in Taylor-Couette cells), in the planar approximation "
           "(epmflow.protocols.couette_cell; docs/couette_cell.md), at the paper's parameters. "
           "Its numbers are this package's only; there is nothing of the paper's to compare "
           "them with, hence no verdicts.")


_SKETCH = ("Fig. 2 of the paper is a sketch of the duplicated system (the image construction "
           "of the walls), not a result, and is not reproduced.")


def _cls(verdict: str) -> str:
    return verdict.replace(" ", "")


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _rows_html(verdicts, with_figure: bool) -> str:
    cells = []
    for item in verdicts:
        key, v = item if with_figure else (None, item)
        fig = (f"<td class='fig'><a href='#{key}'>Fig. {int(key[3:5])}</a></td>"
               if with_figure else "")
        cells.append(
            f"<tr>{fig}<td>{html.escape(v.quantity)}</td><td>{html.escape(v.paper)}</td>"
            f"<td>{html.escape(v.source)}</td><td>{html.escape(v.ours)}</td>"
            f"<td><span class='{_cls(v.verdict)}'>{html.escape(v.verdict)}</span>"
            f"{': ' + html.escape(v.reason) if v.reason else ''}</td></tr>")
    head = ("<tr>" + ("<th>figure</th>" if with_figure else "") + "<th>quantity</th>"
            "<th>paper</th><th>source</th><th>this package</th><th>verdict</th></tr>")
    return f"<table>{head}{''.join(cells)}</table>"


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _rows_md(verdicts, with_figure: bool) -> list[str]:
    head = (["figure"] if with_figure else []) + ["quantity", "paper", "source",
                                                  "this package", "verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for item in verdicts:
        key, v = item if with_figure else (None, item)
        cells = ([f"[Fig. {int(key[3:5])}](#{key})"] if with_figure else []) + [
            v.quantity, v.paper, v.source, v.ours, v.line()]
        lines.append("| " + " | ".join(_md_cell(c) for c in cells) + " |")
    return lines


def write_report(directory: str | Path, entries: list[dict], meta: dict,
                 movie: Path | None = None, beyond: list[dict] | None = None
                 ) -> tuple[Path, Path]:
    """Write ``report.html`` and ``report.md`` in ``directory``.

    ``entries``: one dict per figure with ``key``, ``title``, ``caption``, ``png`` (path),
    ``pdf``, ``data`` (paths), ``verdicts`` and ``note``; ``meta``: ``size``, ``command``,
    ``wall_seconds``, ``versions``, ``runs_new``, ``runs_reused``; ``movie``: a GIF to embed;
    ``beyond``: the entries of the section beyond the paper (``key``, ``title``, ``caption``,
    ``png``, ``numbers``: lines of text), after the paper's figures and apart from them.
    """
    from ..io import write_bytes
    from .figures import VERDICTS
    from .figures import __doc__ as rule_doc

    directory = Path(directory)
    rule = rule_doc.split("Tolerance rule", 1)[1].split("\n\n")[0]
    rule = "Tolerance rule" + " ".join(rule.split())
    rule = re.sub(r"\s*\(:func:`\w+`\)", "", rule)
    rule = re.sub(r", :func:`\w+`", "", rule).replace("``", "")
    every = [(e["key"], v) for e in entries for v in e["verdicts"]]
    counts = {k: sum(v.verdict == k for _, v in every) for k in VERDICTS}
    summary = ", ".join(f"{n} {k}" for k, n in counts.items())
    intro = (f"Size <b>{html.escape(meta['size'])}</b>, built by <code>"
             f"{html.escape(meta['command'])}</code> in {meta['wall_seconds']:.0f} s "
             f"({meta['runs_new']} runs made, {meta['runs_reused']} reused); "
             f"{html.escape(meta['versions'])}.")
    parts = ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
             "<meta name='viewport' content='width=device-width, initial-scale=1'>",
             "<title>epmflow: reproduction of Nicolas &amp; Barrat (2013)</title>",
             f"<style>{_CSS}</style></head><body>",
             "<h1>Reproduction of Nicolas &amp; Barrat, Soft Matter 2013</h1>",
             f"<p>{intro}</p><p>Verdicts: {html.escape(summary)}.</p>",
             f"<p class='note'>{html.escape(rule)}</p>",
             f"<p class='note'>{html.escape(_SKETCH)}</p>",
             "<h2 id='summary'>All verdicts</h2>", _rows_html(every, True)]
    md = ["# Reproduction of Nicolas & Barrat, Soft Matter 2013", "",
          f"Size **{meta['size']}**, built by `{meta['command']}` in "
          f"{meta['wall_seconds']:.0f} s ({meta['runs_new']} runs made, "
          f"{meta['runs_reused']} reused); {meta['versions']}.", "",
          f"Verdicts: {summary}.", "", rule, "", _SKETCH, "", "## All verdicts", ""]
    md += _rows_md(every, True)
    if movie is not None and Path(movie).exists():
        rel = Path(movie).relative_to(directory).as_posix()
        parts += ["<h2 id='movie'>Movie: a channel run</h2>",
                  f"<img src='{_data_uri(movie, 'image/gif')}' alt='channel movie' "
                  "style='max-width:900px'>",
                  "<p class='note'>Block stress sigma_xy, plastic blocks and the streamline "
                  f"velocity profile over time (<code>epmflow animate</code>; {rel}).</p>"]
        md += ["", "## Movie: a channel run", "", f"![channel movie]({rel})", ""]
    for e in entries:
        num = int(e["key"][3:5])
        png = Path(e["png"])
        rel_png = png.relative_to(directory).as_posix()
        links = ", ".join(f"<a href='{Path(p).relative_to(directory).as_posix()}'>"
                          f"{Path(p).name}</a>" for p in [e["pdf"], *e["data"]])
        parts += [f"<h2 id='{e['key']}'>Fig. {num}: {html.escape(e['title'])}</h2>",
                  "<figure>", f"<img src='{_data_uri(png, 'image/png')}' alt='Fig. {num}'>",
                  f"<figcaption><b>Paper, Fig. {num}:</b> {html.escape(e['caption'])}"
                  "</figcaption></figure>"]
        if e.get("note"):
            parts.append(f"<p><b>{html.escape(e['note'])}</b></p>")
        parts += [_rows_html(e["verdicts"], False), f"<p class='note'>Files: {links}</p>"]
        md += ["", f"## Fig. {num}: {e['title']} <a id='{e['key']}'></a>", "",
               f"![Fig. {num}]({rel_png})", "", f"> **Paper, Fig. {num}:** {e['caption']}", ""]
        if e.get("note"):
            md += [f"**{e['note']}**", ""]
        md += _rows_md(e["verdicts"], False)
    if beyond:
        parts += ["<h2 id='beyond'>Beyond the paper: the wide-gap Couette cell</h2>",
                  f"<p class='note'>{html.escape(_BEYOND)}</p>"]
        md += ["", "## Beyond the paper: the wide-gap Couette cell <a id='beyond'></a>", "",
               _BEYOND, ""]
        for e in beyond:
            png = Path(e["png"])
            rel_png = png.relative_to(directory).as_posix()
            items = "".join(f"<li>{html.escape(line)}</li>" for line in e["numbers"])
            parts += [f"<h3 id='{e['key']}'>{html.escape(e['title'])}</h3>", "<figure>",
                      f"<img src='{_data_uri(png, 'image/png')}' alt='{e['key']}'>",
                      f"<figcaption>{html.escape(e['caption'])}</figcaption></figure>",
                      f"<ul class='note'>{items}</ul>"]
            md += [f"### {e['title']} <a id='{e['key']}'></a>", "",
                   f"![{e['key']}]({rel_png})", "", f"> {e['caption']}", ""]
            md += [f"- {line}" for line in e["numbers"]] + [""]
    parts.append("</body></html>")
    html_path = write_bytes("\n".join(parts).encode("utf-8"), directory / "report.html")
    md_path = write_bytes(("\n".join(md) + "\n").encode("utf-8"), directory / "report.md")
    return html_path, md_path
