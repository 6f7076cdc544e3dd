"""quietframe command line: parse, check, call the library, print (DESIGN.md "Command line").

People get tables and progress bars (on stderr); ``--json`` prints one object on stdout for
machines. Every error is one line on stderr and exit status 2 (130 after Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any

from rich.console import Console
from rich.table import Table

from adapters import AdapterError
from agent.config import Config, ConfigError, load_config
from agent.state import CampaignError, StateError

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

_out = Console(highlight=False)
_err = Console(stderr=True, highlight=False)


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status 2."""


def _emit_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")


def _table(title: str, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> Table:
    table = Table(title=title, title_justify="left")
    for col in columns:
        table.add_column(col, justify="right")
    for row in rows:
        table.add_row(*(_fmt(x) for x in row))
    return table


def _fmt(x: Any) -> str:
    if not isinstance(x, float):
        return str(x)
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.4g}"


# --- profile ---------------------------------------------------------------------------------


def _cmd_profile(args: argparse.Namespace) -> int:
    from agent.profile import profile_report

    config = load_config(args.config) if args.config else Config()
    report = profile_report(config, args.v, args.a, args.j, n_harmonics=args.harmonics)
    if args.json:
        _emit_json(report)
        return 0
    _out.print(
        f"v={args.v:g} mm/s  a={args.a:g} mm/s²  j={args.j:g} mm/s³  on a "
        f"{report['stroke_mm']:.1f} mm path, dwell {report['dwell_s']:g} s"
    )
    _out.print(
        f"reached: v_p = {report['peak_velocity']:.1f} mm/s, a_p = {report['peak_acceleration']:.0f} "
        f"mm/s²;  cycle time {report['cycle_time_s']:.4f} s (f0 = {report['base_freq_hz']:.3f} Hz)"
    )
    has_lambda = "proximity" in report["harmonics"][0]
    columns = ["order", "freq Hz", "amplitude mm/s²"] + (["λ to fn"] if has_lambda else [])
    rows = [
        [h["order"], h["freq_hz"], h["amplitude"]] + ([h["proximity"]] if has_lambda else [])
        for h in report["harmonics"]
    ]
    _out.print(_table("odd harmonics of the platform acceleration (METHOD.md §2)", columns, rows))
    if "safe_cycle_time_windows_s" in report:
        windows = ", ".join(f"{lo:.3f}–{hi:.3f} s" for lo, hi in report["safe_cycle_time_windows_s"])
        band = report["resonance_band_hz"]
        _out.print(f"cycle times with no harmonic ≤ {report['max_order']} in {band[0]:g}–{band[1]:g} Hz: "
                   f"{windows or 'none'}")
    return 0


def _add_profile(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="cycle time, harmonics and proximity to resonance of (v, a, j)")
    p.add_argument("--v", type=float, required=True, help="max velocity, mm/s")
    p.add_argument("--a", type=float, required=True, help="max acceleration, mm/s²")
    p.add_argument("--j", type=float, required=True, help="max jerk, mm/s³")
    p.add_argument("--config", help="campaign TOML (path, dwell, resonance); default: the paper's cell")
    p.add_argument("--harmonics", type=int, default=9, help="highest harmonic order shown (default 9)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_cmd_profile)


# --- trial ---------------------------------------------------------------------------------


def _cmd_trial(args: argparse.Namespace) -> int:
    from adapters import MotionParams, load_adapter
    from adapters.envelope import SafetyEnvelope
    from agent.measure import trial_features
    from agent.state import write_recordings

    config = load_config(args.config)
    params = MotionParams(args.v, args.a, args.j)
    SafetyEnvelope.from_config(config.as_plain()).check(params)  # before any adapter exists
    repeats = args.repeats or config.campaign.repeats
    adapter = load_adapter(config.as_plain())
    try:
        with _err.status(f"running {repeats} repeat(s) of v={args.v:g} a={args.a:g} j={args.j:g}"):
            recordings = adapter.run_trial(params, repeats=repeats)
    finally:
        adapter.close()
    features = trial_features(recordings)
    if args.save:
        write_recordings(args.save, recordings)
    result = {
        "params": params.as_dict(),
        "cycle_time_s": features.mean["cycle_time_s"],
        "vibration": features.mean["vibration"],
        "per_repeat": features.per_repeat,
        "sem": features.sem,
        "flags": features.flags,
    }
    if args.json:
        _emit_json(result)
        return 0
    rows = [[k + 1, ct, vib] for k, (ct, vib) in enumerate(
        zip(features.per_repeat["cycle_time_s"], features.per_repeat["vibration"], strict=True))]
    _out.print(_table(f"trial on the {config.adapter.kind} adapter", ["repeat", "cycle time s",
                                                                    "vibration m/s²"], rows))
    _out.print(f"mean: cycle time {result['cycle_time_s']:.4f} ± {features.sem['cycle_time_s']:.4f} s, "
               f"vibration {result['vibration']:.4f} ± {features.sem['vibration']:.4f} m/s²"
               + (f"  flags: {', '.join(features.flags)}" if features.flags else ""))
    return 0


def _add_trial(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trial", help="run one trial on the config's adapter and print its features")
    p.add_argument("config", help="campaign TOML naming the adapter")
    p.add_argument("--v", type=float, required=True, help="max velocity, mm/s")
    p.add_argument("--a", type=float, required=True, help="max acceleration, mm/s²")
    p.add_argument("--j", type=float, required=True, help="max jerk, mm/s³")
    p.add_argument("--repeats", type=int, help="repeats (default: campaign.repeats)")
    p.add_argument("--save", help="write the raw recordings to this .npz file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_cmd_trial)


# --- run / status ----------------------------------------------------------------------------


def _trial_summary(trial: Any) -> str:
    if trial.status != "completed":
        return f"trial {trial.index} {trial.status}"
    return (f"trial {trial.index}: T={trial.mean['cycle_time_s']:.3f} s "
            f"A={trial.mean['vibration']:.3f} m/s²")


def _run_with_progress(campaign: Any, budget: int, quiet: bool) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = [TextColumn("trials"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.description}")]
    with Progress(*columns, console=_err, disable=quiet, transient=False) as progress:
        task = progress.add_task("", total=budget, completed=len(campaign.state.counted()))

        def notify(event: Any) -> None:
            best = event.incumbent
            best_text = (f"best A={best.mean['vibration']:.3f} (trial {best.index})"
                         if best is not None else "no incumbent yet")
            progress.update(task, completed=event.completed,
                            description=f"last {_trial_summary(event.trial)} | {best_text}")

        return campaign.run(budget, notify=notify)


def _cmd_run(args: argparse.Namespace) -> int:
    from agent.campaign import Campaign

    config = load_config(args.config)
    campaign = Campaign(config, args.state)
    budget = args.budget or config.campaign.budget
    state = _run_with_progress(campaign, budget, quiet=args.json or not _err.is_terminal)
    rec = state.recommendation
    if args.json:
        _emit_json({"trials": len(state.counted()), "recommendation": rec, "state": str(args.state)})
        return 0
    if rec is None:
        _out.print("no completed trial: no recommendation")
        return 0
    feasible = "meets" if rec["feasible"] else "does NOT meet"
    _out.print(f"recommendation after {len(state.counted())} trials (trial {rec['trial']}): "
               f"v={rec['v']:.1f} mm/s  a={rec['a']:.0f} mm/s²  j={rec['j']:.0f} mm/s³")
    _out.print(f"  measured: cycle time {rec['measured']['cycle_time']:.4f} s ({feasible} Td = "
               f"{config.objective.cycle_time_max_s:g} s), vibration {rec['measured']['vibration']:.4f} m/s²")
    if rec.get("predicted"):
        pred = rec["predicted"]
        _out.print(f"  predicted: cycle time {pred['cycle_time']:.4f} s, "
                   f"vibration {pred['vibration']:.4f} m/s²")
    _out.print(f"  state: {args.state}")
    return 0


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="start or resume an active-learning campaign")
    p.add_argument("config", help="campaign TOML")
    p.add_argument("--state", required=True, help="campaign state JSON (created or resumed)")
    p.add_argument("--budget", type=int, help="total trials (overrides campaign.budget; raise to continue)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout at the end")
    p.set_defaults(func=_cmd_run)


def _cmd_status(args: argparse.Namespace) -> int:
    from agent.status import campaign_status

    report = campaign_status(args.state)
    if args.json:
        _emit_json(report)
        return 0
    rows = []
    for t in report["trials"]:
        mean, sem, p = t["mean"], t["sem"], t["params"]
        measured = ([mean["cycle_time_s"], mean["vibration"], sem["vibration"]] if mean else ["", "", ""])
        note = t["error"] or " ".join(t["flags"])
        rows.append([t["index"], t["kind"], t["status"], f"{p['v']:.0f}", f"{p['a'] / 1e3:.1f}",
                     f"{p['j'] / 1e6:.3f}", *measured, len(t["attempts"]), note])
    columns = ["#", "kind", "status", "v mm/s", "a 1e3mm/s²", "j 1e6mm/s³", "T s", "A m/s²", "±A",
               "runs", "note"]
    _out.print(_table(f"campaign {args.state}", columns, rows))
    counts = report["counts"]
    _out.print(f"completed {counts['completed']}, failed {counts['failed']}, abandoned "
               f"{counts['abandoned']}, running {counts['running']}, re-run {counts['rerun']}")
    best = report["incumbent"]
    if best is not None:
        p, m = best["params"], best["mean"]
        verdict = "feasible" if best["feasible"] else "infeasible"
        _out.print(f"incumbent: trial {best['index']} v={p['v']:.1f} a={p['a']:.0f} j={p['j']:.0f}: "
                   f"T={m['cycle_time_s']:.4f} s, A={m['vibration']:.4f} m/s² ({verdict})")
    model = report.get("model")
    if model:
        loo = ", ".join(f"{name}: RMSE {m['rmse']:.4g}, {100 * m['relative']:.1f} % of spread"
                        for name, m in model["loo"].items())
        _out.print(f"model fit (leave-one-out): {loo}")
    else:
        _out.print(f"model: {report.get('model_note', 'not enough data yet')}")
    return 0


def _add_status(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="trials, incumbent and model fit of a campaign")
    p.add_argument("state", help="campaign state JSON")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_cmd_status)


# --- main ------------------------------------------------------------------------------------

_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_profile, _add_trial, _add_run, _add_status,
]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        raise CliError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="quietframe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in _COMMANDS:
        add(sub)
    return parser


def _quiet_libraries() -> None:
    """Ax logs every trial at INFO and BoTorch warns about routine numerics; the campaign's
    own progress and ledger say what matters, so keep the terminal for those."""
    logging.getLogger("ax").setLevel(logging.WARNING)
    # quietframe's own warnings (e.g. a refused candidate) reach people as the one-line error
    # or the ledger row; no second copy on stderr.
    logging.getLogger("quietframe").addHandler(logging.NullHandler())
    for module in ("ax", "botorch", "gpytorch", "linear_operator"):
        warnings.filterwarnings("ignore", module=module)
    if "ax" in sys.modules:
        from ax.utils.common.logger import set_ax_logger_levels

        set_ax_logger_levels(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``quietframe`` console script."""
    try:
        args = build_parser().parse_args(argv)
        if args.command in {"run", "status", "polish", "grid", "report"}:
            import ax  # noqa: F401  (loaded here so its loggers exist before they are quietened)
        _quiet_libraries()
        return int(args.func(args))
    except (CliError, ConfigError, StateError, CampaignError, AdapterError, ValueError, OSError) as exc:
        _err.print(f"quietframe: error: {exc}", markup=False, soft_wrap=True)
        return EXIT_USAGE
    except KeyboardInterrupt:
        _err.print("quietframe: interrupted", markup=False)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())

