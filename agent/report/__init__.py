"""``quietframe report``: the pictures an engineer judges a tuning campaign by.

:func:`write_report` reads a campaign's state file and writes, into one folder, six PNG
figures (matplotlib, headless) and one self-contained ``index.html`` that shows them with
the campaign's numbers: Td, the trials, the recommendation predicted against measured, and
the ledger. The figures follow the paper's:

==================== ====================================================== ==============
name                 what it shows                                          paper
==================== ====================================================== ==============
cycle_vibration      cycle time vs vibration of every trial, Td, the pick   Fig. 12
surrogate            predicted vibration and its std over (a, j) at the     Fig. 13
                     recommended v, trials overlaid
convergence          best feasible vibration and fused fitness vs trials    Fig. 14
frequency_response   frame FRF from the recordings, resonance band, the     Figs. 15, 17
                     harmonics of the baseline and recommended motions
waveforms            platform and frame acceleration, baseline vs pick      Fig. 18
tradeoff             least predicted vibration vs required cycle time       (Table 2)
==================== ====================================================== ==============

The report works on any campaign, simulated or hardware, from a handful of trials to
hundreds. A figure the campaign cannot support (fewer than
:data:`~agent.report.data.MIN_TRIALS_FOR_SURROGATE` completed trials for the surrogate
figures, no usable recordings, no completed trial) is not drawn; the page and the returned
entry (``status = "skipped"``) say why. A figure that fails while drawing is reported the
same way, with the error, so one odd trial never costs the rest of the report.

Example::

    from agent.report import write_report
    result = write_report("S.json", "report/")
    result["index"]                       # 'report/index.html'
    [f["status"] for f in result["figures"]]
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.report.data import FigureSkipped, ReportData

try:
    from agent.report import figures as _figs
except ModuleNotFoundError as exc:  # matplotlib is the optional "report" extra
    if exc.name is None or not exc.name.startswith("matplotlib"):
        raise
    _figs = None  # type: ignore[assignment]

INDEX_NAME = "index.html"


@dataclass(frozen=True)
class FigureSpec:
    """One figure of the report: file stem, title, and the function that draws it."""

    name: str
    title: str
    draw: Callable[[ReportData, Path], str]


def figure_specs() -> tuple[FigureSpec, ...]:
    """The report's figures, in page order.

    Raises
    ------
    ModuleNotFoundError
        matplotlib is not installed (``pip install 'quietframe[report]'``).
    """
    if _figs is None:
        raise ModuleNotFoundError("quietframe report needs matplotlib: pip install 'quietframe[report]'",
                                  name="matplotlib")
    return (
        FigureSpec("cycle_vibration", "Cycle time vs vibration of every trial (cf. paper Fig. 12)",
                   _figs.fig_cycle_vibration),
        FigureSpec("surrogate", "Surrogate slices over (a, j) at the recommended v (cf. paper Fig. 13)",
                   _figs.fig_surrogate),
        FigureSpec("convergence", "Convergence: best feasible vibration and fitness (cf. paper Fig. 14)",
                   _figs.fig_convergence),
        FigureSpec("frequency_response",
                   "Frame frequency response and motion harmonics (cf. paper Figs. 15, 17)",
                   _figs.fig_frequency_response),
        FigureSpec("waveforms",
                   "Platform and frame acceleration, baseline vs recommended (cf. paper Fig. 18)",
                   _figs.fig_waveforms),
        FigureSpec("tradeoff", "Trade-off: least predicted vibration vs required cycle time",
                   _figs.fig_tradeoff),
    )


def _draw(spec: FigureSpec, data: ReportData, out_dir: Path) -> dict[str, Any]:
    """Draw one figure; a skip or a drawing error becomes a ``"skipped"`` entry with the reason."""
    png = out_dir / f"{spec.name}.png"
    png.unlink(missing_ok=True)  # never leave a stale figure from an earlier report
    entry: dict[str, Any] = {"name": spec.name, "path": None, "title": spec.title, "status": "skipped",
                             "reason": "", "file": None, "caption": ""}
    try:
        caption = spec.draw(data, png)
    except FigureSkipped as why:
        entry["reason"] = str(why)
    except Exception as exc:  # one odd trial must not cost the whole report
        entry["reason"] = f"drawing failed ({type(exc).__name__}: {exc})"
    else:
        entry.update(path=str(png), status="ok", file=png.name, caption=caption)
    if entry["status"] != "ok":
        png.unlink(missing_ok=True)
    return entry


def write_report(state_path: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """Write the campaign report: six PNG figures and ``index.html`` in ``out_dir``.

    Parameters
    ----------
    state_path : str or Path
        The campaign's JSON state file (its recordings beside it, as the campaign wrote them).
    out_dir : str or Path
        Folder for the report; created if needed. Files of an earlier report are replaced.

    Returns
    -------
    dict
        ``{"index": path of index.html, "figures": [{"name", "path", "title", "status",
        "reason"}, ...]}`` in page order: ``status`` is ``"ok"`` (``path`` is the PNG,
        ``reason`` empty) or ``"skipped"`` (``path`` is None, ``reason`` says why).

    Raises
    ------
    agent.state.StateError
        The state file is unreadable, truncated, of a newer schema or malformed.
    ModuleNotFoundError
        matplotlib is not installed.
    """
    specs = figure_specs()
    from agent.report.html import render_html

    data = ReportData.load(state_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries = [_draw(spec, data, out) for spec in specs]
    index = out / INDEX_NAME
    index.write_text(render_html(data, entries), encoding="utf-8")
    keys = ("name", "path", "title", "status", "reason")
    return {"index": str(index), "figures": [{k: e[k] for k in keys} for e in entries]}
