"""The report's single HTML page: the campaign's numbers, the figures and the ledger.

The page is self-contained: inline CSS, the figures as ``<img>`` with paths relative to the
page (so the folder can be moved or zipped), no network. A small inline script checks, once
the page has loaded, that every image decoded, and writes the result into the element
``#image-check`` (attributes ``data-status``, ``data-loaded``, ``data-total``, ``data-failed``)
so that a headless browser's ``--dump-dom`` can read it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from html import escape
from typing import Any

from agent.ledger import cell_summary
from agent.report.data import ReportData
from agent.state import Trial

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2rem auto;
       max-width: 1200px; padding: 0 1rem; color: #1d1d1f; line-height: 1.45; }
h1 { font-size: 1.6rem; margin-bottom: 0.2rem; } h2 { margin-top: 2.2rem; font-size: 1.25rem; }
.sub { color: #666; margin-top: 0; }
table { border-collapse: collapse; font-size: 0.88rem; margin: 0.6rem 0; }
th, td { border: 1px solid #ddd; padding: 0.25rem 0.55rem; text-align: right; }
th { background: #f3f3f5; } td.l, th.l { text-align: left; }
tr.bad td { color: #9a1c1c; } tr.chosen td { background: #fff7d6; font-weight: 600; }
figure { margin: 1.6rem 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9rem; color: #333; max-width: 70rem; }
.skipped { border: 1px dashed #c99; background: #fff6f6; padding: 0.8rem 1rem; margin: 1.2rem 0; }
.warn { background: #fff4e0; border-left: 4px solid #e0a030; padding: 0.5rem 1rem; }
.ledger { max-height: 36rem; overflow: auto; display: inline-block; }
#image-check { color: #888; font-size: 0.8rem; }
"""

IMAGE_CHECK_JS = """
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var failed = images.filter(function (im) { return !(im.complete && im.naturalWidth > 0); });
  var el = document.getElementById("image-check");
  el.setAttribute("data-total", String(images.length));
  el.setAttribute("data-loaded", String(images.length - failed.length));
  el.setAttribute("data-failed", failed.map(function (im) { return im.getAttribute("src"); }).join(" "));
  el.setAttribute("data-status", failed.length ? "failed" : "ok");
  el.textContent = (images.length - failed.length) + " of " + images.length + " figures loaded";
});
"""


LEFT = ' class="l"'


def _num(value: Any, fmt: str = ".4g", unit: str = "") -> str:
    """A number for the page; ``—`` for missing or non-finite values."""
    if value is None or not isinstance(value, int | float) or not math.isfinite(value):
        return "—"
    return f"{value:{fmt}}{unit}"


def _table(header: Sequence[str] | None, rows: Sequence[Sequence[str]], left: int = 1,
           row_classes: Sequence[str] | None = None) -> str:
    """An HTML table (no head row when ``header`` is None); the first ``left`` columns are
    left-aligned. Cells are already escaped."""
    def cells(tag: str, values: Sequence[str]) -> str:
        return "".join(f"<{tag}{LEFT if k < left else ''}>{v}</{tag}>" for k, v in enumerate(values))

    classes = row_classes or [""] * len(rows)
    body = "".join(f"<tr class=\"{c}\">{cells('td', r)}</tr>" for r, c in zip(rows, classes, strict=True))
    head = "" if header is None else f"<thead><tr>{cells('th', header)}</tr></thead>"
    return f"<table>{head}<tbody>{body}</tbody></table>"


def _summary(data: ReportData) -> str:
    cfg, state = data.config, data.state
    counts = {s: sum(t.status == s for t in state.trials)
              for s in ("completed", "failed", "abandoned", "running")}
    rows = [
        ("required cycle time Td", _num(data.td_s, "g", " s")),
        ("trials", f"{counts['completed']} completed of a budget of {data.budget}"
                   + "".join(f", {n} {s}" for s, n in counts.items() if s != "completed" and n)),
        ("feasible trials (mean T ≤ Td)", str(sum(data.feasible(t) for t in data.completed))),
        ("repeats per trial", f"{cfg.campaign.repeats} (confirmation: {cfg.campaign.confirm_repeats})"),
        ("adapter", escape(cfg.adapter.kind + (f" ({cfg.adapter.target})" if cfg.adapter.target else ""))),
        ("search box", escape(f"v {cfg.search.v[0]:g}–{cfg.search.v[1]:g} mm/s, a {cfg.search.a[0]:g}–"
                              f"{cfg.search.a[1]:g} mm/s², j {cfg.search.j[0]:g}–{cfg.search.j[1]:g} mm/s³")),
        ("started / last written", escape(f"{state.created_at} / {state.updated_at}")),
    ]
    if state.cell:  # what the trials measured against [cell] (physics campaigns)
        rows.append(("cell", escape(cell_summary(state.cell).removeprefix("cell, "))))
    return _table(None, [(escape(k), v) for k, v in rows], left=2)


def _recommendation(data: ReportData) -> str:
    rec = data.recommendation
    if rec is None:
        chosen, how = data.recommended()
        if chosen is None:
            return "<p>No completed trial yet: nothing to recommend.</p>"
        return (f"<p>The campaign has not made its recommendation yet; the figures mark the {escape(how)}, "
                f"trial {chosen.index}.</p>")
    pred, meas = rec.get("predicted") or {}, rec.get("measured") or {}
    feasible = "meets" if rec.get("feasible") else "<strong>misses</strong>"
    rows = []
    for key, unit, name in (("cycle_time", "s", "cycle time"), ("vibration", "m/s²", "vibration")):
        p, m = pred.get(key), meas.get(key)
        both = _num(p) != "—" and _num(m) != "—" and p != 0
        diff = _num(100.0 * (m - p) / p, "+.1f", " %") if both else "—"
        rows.append((f"{name} ({unit})", _num(p, ".4g"), _num(m, ".4g"), diff))
    return (f"<p><strong>v = {_num(rec.get('v'), '.1f')} mm/s, a = {_num(rec.get('a'), '.0f')} mm/s², "
            f"j = {_num(rec.get('j'), '.4g')} mm/s³</strong> — trial {escape(str(rec.get('trial')))}, "
            f"{feasible} Td ({escape(str(rec.get('note', '')))}).</p>"
            + _table(["", "predicted", "measured", "measured − predicted"], rows))


def _checks(data: ReportData) -> str:
    """``quietframe check`` verdicts, newest last (empty when the cell was never checked)."""
    checks = data.state.checks
    if not checks:
        return ""
    rows = [(escape(c["at"]), {True: "pass", False: "<strong>FLAG</strong>", None: "—"}[c["passed"]],
             escape(c["line"])) for c in checks]
    return "<h2>Checks of the cell</h2>" + _table(["when", "verdict", "what was measured"], rows, left=3)


def _provenance(data: ReportData) -> str:
    """The earlier campaigns this one started from (``run --from``), with their hashes."""
    sources = data.state.provenance
    if not sources:
        return ""
    rows = [(escape(p["path"]), f"<code>{escape(p['sha256'])}</code>", str(p["trials"]),
             _num(p["td_s"], "g", " s")) for p in sources]
    header = ["state file", "sha256", "trials", "Td"]
    return "<h2>Priors from earlier campaigns</h2>" + _table(header, rows, left=2)


def _figure_block(entry: dict[str, Any]) -> str:
    title = escape(entry["title"])
    if entry["status"] != "ok":
        return (f"<div class=\"skipped\" id=\"{entry['name']}\"><strong>{title}</strong> — not drawn: "
                f"{escape(entry['reason'])}.</div>")
    src = escape(entry["file"])
    return (f"<figure id=\"{entry['name']}\"><img src=\"{src}\" alt=\"{title}\" loading=\"eager\">"
            f"<figcaption><strong>{title}.</strong> {escape(entry['caption'])}</figcaption></figure>")


def _trial_row(data: ReportData, t: Trial) -> list[str]:
    done = t.status == "completed"
    mean, sem = t.mean, t.sem
    cycle = f"{_num(mean.get('cycle_time_s'), '.4f')} ± {_num(sem.get('cycle_time_s'), '.1g')}"
    vib = f"{_num(mean.get('vibration'), '.4g')} ± {_num(sem.get('vibration'), '.1g')}"
    if not done:
        cycle = vib = "—"
    remark = "; ".join(x for x in (t.note, t.error, ", ".join(t.flags)) if x)
    return [str(t.index), escape(t.kind), escape(t.status), _num(t.params.get("v"), ".1f"),
            _num(t.params.get("a"), ".0f"), _num(t.params.get("j"), ".4g"), cycle, vib,
            ("yes" if data.feasible(t) else "no") if done else "—", escape(remark)]


def _ledger(data: ReportData) -> str:
    trials = data.state.trials
    if not trials:
        return "<p>The ledger is empty.</p>"
    chosen, _ = data.recommended()
    classes = ["chosen" if chosen is not None and t.index == chosen.index
               else ("bad" if t.status != "completed" else "") for t in trials]
    header = ["#", "kind", "status", "v (mm/s)", "a (mm/s²)", "j (mm/s³)", "T (s) ± sem",
              "A (m/s²) ± sem", "meets Td", "note"]
    rows = [_trial_row(data, t) for t in trials]
    return f"<div class=\"ledger\">{_table(header, rows, left=0, row_classes=classes)}</div>"


def render_html(data: ReportData, figures: Sequence[dict[str, Any]]) -> str:
    """The whole page.

    Parameters
    ----------
    data : ReportData
        The campaign.
    figures : sequence of dict
        ``name``, ``title``, ``status`` ("ok" or "skipped"), ``reason``, ``caption`` and
        ``file`` (the PNG's name, relative to the page) of each figure, in page order.

    Returns
    -------
    str
        UTF-8 HTML5 document.
    """
    name = escape(data.state_path.name)
    warnings = "".join(f"<li>{escape(w)}</li>" for w in data.warnings)
    skipped = [f for f in figures if f["status"] != "ok"]
    note = (f"<p class=\"warn\">{len(skipped)} of {len(figures)} figures could not be drawn from this "
            "campaign; each says why below.</p>") if skipped else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>quietframe report — {name}</title>
<style>{CSS}</style>
<script>{IMAGE_CHECK_JS}</script>
</head><body>
<h1>quietframe campaign report</h1>
<p class="sub">{name} — motion parameters (v, a, j) that meet the required cycle time and shake
the frame least (docs/method.md).</p>
{f'<ul class="warn">{warnings}</ul>' if warnings else ''}
<h2>Campaign</h2>
{_summary(data)}
<h2>Recommendation</h2>
{_recommendation(data)}
{_checks(data)}
{_provenance(data)}
<h2>Figures</h2>
{note}
{''.join(_figure_block(f) for f in figures)}
<h2>Ledger</h2>
{_ledger(data)}
<p id="image-check" data-status="pending">figure check pending</p>
</body></html>
"""
