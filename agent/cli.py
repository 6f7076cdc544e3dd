"""quietframe command line: parse, check, call the library, print (docs/design.md "Command line").

People get tables and progress bars (on stderr); ``--json`` prints one object on stdout for
machines. Every error is one line on stderr and exit status 2 (130 after Ctrl-C); ``--debug``
adds the traceback. ``run``, ``grid``, ``check`` and ``polish --confirm`` hold the state file's lock
(:class:`agent.state.StateLock`) while they run; a second one on the same file is refused.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from adapters import AdapterError
from agent.allocator import keep_freed_memory
from agent.config import Config, ConfigError, load_config
from agent.logs import quiet_libraries
from agent.state import CampaignError, StateError, StateLock

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

# Ours: tables of a campaign need ~110 columns; rich assumes 80 when output is not a terminal.
_out = Console(highlight=False, width=None if sys.stdout.isatty() or "COLUMNS" in os.environ else 120)
_err = Console(stderr=True, highlight=False)


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status 2."""


def _warn(line: str) -> None:
    """One warning line on stderr, never wrapped (rich would fold it at the terminal width)."""
    print(f"quietframe: warning: {line}", file=sys.stderr, flush=True)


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
    _out.print(_table("odd harmonics of the platform acceleration (docs/method.md §2)", columns, rows))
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
    with StateLock(args.state):
        campaign = Campaign(config, args.state, warn=_warn, sources=args.sources or ())
        budget = args.budget or config.campaign.budget
        state = _run_with_progress(campaign, budget, quiet=args.json or not _err.is_terminal)
    return _report_run(args, config, state)


def _report_run(args: argparse.Namespace, config: Config, state: Any) -> int:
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
    p.add_argument("--from", dest="sources", action="append", metavar="OLD.json",
                   help="start from an earlier campaign's model and frame (repeatable; a new campaign only)")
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
                     f"{p['j'] / 1e6:.3f}", *measured, len(t["attempts"]), _model_used(t), note])
    columns = ["#", "kind", "status", "v mm/s", "a 1e3mm/s²", "j 1e6mm/s³", "T s", "A m/s²", "±A",
               "runs", "model T/A", "note"]
    _out.print(_table(f"campaign {args.state}", columns, rows))
    counts = report["counts"]
    _out.print(f"completed {counts['completed']}, failed {counts['failed']}, abandoned "
               f"{counts['abandoned']}, running {counts['running']}, re-run {counts['rerun']}, "
               f"check trials {counts['check']}")
    best = report["incumbent"]
    if best is not None:
        p, m = best["params"], best["mean"]
        verdict = "feasible" if best["feasible"] else "infeasible"
        _out.print(f"incumbent: trial {best['index']} v={p['v']:.1f} a={p['a']:.0f} j={p['j']:.0f}: "
                   f"T={m['cycle_time_s']:.4f} s, A={m['vibration']:.4f} m/s² ({verdict})")
    cell = report.get("cell")
    if cell:
        _out.print(_cell_line(cell))
    for source in report.get("provenance") or []:
        _out.print(escape(_provenance_line(source)))
    if report.get("checks"):
        _out.print(escape(f"last {report['checks'][-1]['line']} ({report['checks'][-1]['at']})"))
    model = report.get("model")
    if model:
        loo = ", ".join(f"{name}: RMSE {m['rmse']:.4g}, {100 * m['relative']:.1f} % of spread"
                        for name, m in model["loo"].items())
        _out.print(f"model fit (leave-one-out): {loo}")
    else:
        _out.print(f"model: {report.get('model_note', 'not enough data yet')}")
    return 0


def _model_used(trial: dict[str, Any]) -> str:
    """``phys/plain``: the surrogate that chose a model trial, cycle time / vibration
    (``expl``: the vibration prior left out on purpose, ``[campaign] explore_every``)."""
    choice = trial.get("surrogate")
    if not choice:
        return ""
    short = {"physics": "phys", "plain": "plain", "transfer": "from"}

    def label(name: str) -> str:
        entry = choice.get(name, {})
        return "expl" if entry.get("explore") else short.get(entry.get("used"), "?")

    return "/".join(label(name) for name in ("cycle_time", "vibration"))


def _provenance_line(source: dict[str, Any]) -> str:
    """One earlier campaign this one started from, one line."""
    return (f"started from {source['path']} (sha256 {source['sha256'][:12]}…, {source['trials']} trials, "
            f"Td {source['td_s']:g} s)")


def _cell_line(cell: dict[str, Any]) -> str:
    """``[cell]`` against the cell the trials measure, one line (:func:`agent.ledger.cell_summary`)."""
    from agent.ledger import cell_summary

    return escape(cell_summary(cell))


def _add_status(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="trials, incumbent and model fit of a campaign")
    p.add_argument("state", help="campaign state JSON")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_cmd_status)


# --- polish / grid ---------------------------------------------------------------------------


def _cmd_polish(args: argparse.Namespace) -> int:
    from agent.campaign import Campaign
    from agent.ledger import load_campaign_config
    from agent.state import load_state

    # Only --confirm writes (its trials); without it this reads the last saved snapshot.
    with StateLock(args.state) if args.confirm else contextlib.nullcontext():
        state = load_state(args.state)
        campaign = Campaign(load_campaign_config(state, str(args.state)), args.state, mode=state.mode)
        with _err.status("GA polish on the final surrogate"):
            report = campaign.polish_targets(args.target, confirm=args.confirm, curve_points=args.points)
    if args.json:
        _emit_json({"state": str(args.state), **report})
        return 0
    rows = []
    for r in report["targets"]:
        p, pred, meas = r["params"], r["predicted"], r.get("measured") or {}
        rows.append([f"{r['td_s']:g}", f"{p['v']:.0f}", f"{p['a']:.0f}", f"{p['j']:.0f}",
                     f"{pred['cycle_time']:.4f} ± {pred['cycle_time_std']:.4f}",
                     f"{pred['vibration']:.3f} ± {pred['vibration_std']:.3f}", f"{r['fitness']:.4f}",
                     f"{meas['cycle_time']:.4f}" if meas else "", f"{meas['vibration']:.3f}" if meas else ""])
    _out.print(_table("GA optimum per required cycle time (the paper's Table 2)",
                      ["Td s", "v mm/s", "a mm/s²", "j mm/s³", "T pred s", "A pred m/s²", "fitness",
                       "T meas s", "A meas m/s²"], rows))
    for r in report["targets"]:
        if r["message"]:
            _out.print(f"Td = {r['td_s']:g} s: {r['message']}")
        check = r["cross_check"]
        if check and check["chosen"] == "lbfgsb":
            _out.print(f"Td = {r['td_s']:g} s: the L-BFGS-B cross-check reached fitness "
                       f"{check['lbfgsb_fitness']:.5f} < the GA's {check['ga_fitness']:.5f}; "
                       "its point is shown")
    _out.print(_table("trade-off: least predicted vibration per required cycle time",
                      ["Td s", "A pred m/s²", "T pred s", "feasible"],
                      [[f"{c['td_s']:.3f}", f"{c['vibration']:.3f}", f"{c['cycle_time']:.4f}",
                        "yes" if c["feasible"] else "no"] for c in report["tradeoff"]]))
    return 0


def _add_polish(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("polish", help="GA on the final surrogate for each required cycle time")
    p.add_argument("state", help="campaign state JSON")
    p.add_argument("--target", type=float, nargs="+", help="required cycle times Td, s (default: config's)")
    p.add_argument("--confirm", action="store_true", help="run each feasible optimum on the adapter")
    p.add_argument("--points", type=int, default=10, help="points of the trade-off curve (default 10)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_cmd_polish)


def _cmd_grid(args: argparse.Namespace) -> int:
    from agent.campaign import Campaign

    config = load_config(args.config)
    with StateLock(args.state):
        campaign = Campaign(config, args.state, mode="grid")
        state = _run_with_progress(campaign, campaign.budget(), quiet=args.json or not _err.is_terminal)
    return _report_run(args, config, state)


def _add_grid(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grid", help="the paper's baseline: every grid point, GPR, GA, confirmation")
    p.add_argument("config", help="campaign TOML with a [grid] table (e.g. configs/paper_grid.toml)")
    p.add_argument("--state", required=True, help="campaign state JSON (created or resumed)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout at the end")
    p.set_defaults(func=_cmd_grid)


# --- check -----------------------------------------------------------------------------------


def _cmd_check(args: argparse.Namespace) -> int:
    from adapters import load_adapter
    from agent.campaign import Campaign
    from agent.check import adapter_elsewhere, run_check
    from agent.ledger import load_campaign_config
    from agent.state import load_state

    if args.points < 0:
        raise CliError(f"--points must be >= 0, got {args.points}")
    # The cell to check is the campaign's, unless --config names another adapter to reach it.
    adapter_config = load_config(args.config).as_plain() if args.config else None
    with StateLock(args.state):
        state = load_state(args.state)
        campaign = Campaign(load_campaign_config(state, str(args.state)), args.state, mode=state.mode,
                            adapter_factory=adapter_elsewhere(adapter_config["adapter"]) if adapter_config
                            else load_adapter)
        with _err.status("re-measuring the recommendation"):
            result = run_check(campaign, extra_points=args.points)
    if args.json:
        _emit_json({"state": str(args.state), **result.as_record()})
        return 0
    _out.print(escape(result.line()), soft_wrap=True)
    return 0


def _add_check(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="re-measure the recommendation: does the cell still match the model?")
    p.add_argument("state", help="campaign state JSON (a finished campaign)")
    p.add_argument("--points", type=int, default=1,
                   help="informative points near the recommendation, besides it (default 1)")
    p.add_argument("--config", help="campaign TOML whose [adapter] reaches the cell (default: the state's)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_cmd_check)


# --- report ----------------------------------------------------------------------------------


def _cmd_report(args: argparse.Namespace) -> int:
    from agent.report import write_report

    with _err.status(f"drawing the report of {args.state}"):
        result = write_report(args.state, args.out)
    if args.json:
        _emit_json(result)
        return 0
    for fig in result["figures"]:
        where = fig["path"] if fig["status"] == "ok" else f"skipped: {fig['reason']}"
        _out.print(f"{fig['name']:<20} {where}")
    _out.print(f"open {result['index']}")
    return 0


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="figures and one HTML page of a campaign")
    p.add_argument("state", help="campaign state JSON")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_cmd_report)


# --- imu -------------------------------------------------------------------------------------


def _cmd_imu_setup(args: argparse.Namespace) -> int:
    from adapters.imu_cli import imu_setup

    with _err.status(f"configuring the IMU on {args.port}"):
        result = imu_setup(args.port, args.baud, target_baud=args.target_baud, rate_hz=args.rate,
                           dry_run=args.dry_run)
    if args.json:
        _emit_json(result)
        return 0
    for name, data in result["commands"]:
        _out.print(f"{'would send' if args.dry_run else 'sent'} {name:<8} {data}")
    if "verified_rate_hz" in result:
        _out.print(f"verified: {result['frames']} frames at {result['verified_rate_hz']:.1f} Hz, "
                   f"{result['baud_after']} baud")
    return 0


def _cmd_imu_check(args: argparse.Namespace) -> int:
    from adapters.imu_cli import imu_check

    with _err.status(f"reading {args.port} for {args.seconds:g} s (push the platform along +Y)"):
        result = imu_check(args.port, args.seconds, baud=args.baud, mode=args.mode, range_g=args.range,
                           rate_hz=args.rate)
    if args.json:
        _emit_json(result)
        return 0
    _out.print(f"{result['samples']} samples at {result['rate_hz']:.1f} Hz (expected "
               f"{result['expected_rate_hz']:g}: {'ok' if result['rate_ok'] else 'OFF'}); "
               f"{result['corrupt']} corrupt, {result['dropped']} dropped")
    rows = [[axis, result["mean_g"][axis], result["noise_g"][axis], *result["excursion_g"][axis]]
            for axis in result["mean_g"]]
    _out.print(_table("per axis, g", ["axis", "mean", "noise (std)", "min − mean", "max − mean"], rows))
    gravity = result["gravity"]
    _out.print(f"gravity along {gravity['axis']} ({gravity['g']:.3f} g, tilt {gravity['tilt_deg']:.1f}°); "
               f"largest motion along {result['moved_axis']}")
    for warning in result["warnings"]:
        _out.print(f"warning: {warning}")
    return 0


def _add_imu(sub: argparse._SubParsersAction) -> None:
    imu = sub.add_parser("imu", help="configure a WitMotion IMU module or check its rate and mounting")
    verbs = imu.add_subparsers(dest="imu_command", required=True, parser_class=_Parser)
    setup = verbs.add_parser("setup", help="200 Hz output at 115200 baud, saved in the module")
    setup.add_argument("port", help="serial device, e.g. /dev/ttyUSB0")
    setup.add_argument("--baud", type=int, default=9600, help="the module's current baud (default 9600)")
    setup.add_argument("--target-baud", type=int, default=115200, help="baud to switch to (default 115200)")
    setup.add_argument("--rate", type=float, default=200.0, help="output rate, Hz (default 200)")
    setup.add_argument("--dry-run", action="store_true", help="print the commands, send nothing")
    setup.add_argument("--json", action="store_true", help="one JSON object on stdout")
    setup.set_defaults(func=_cmd_imu_setup)
    check = verbs.add_parser("check", help="live rate, noise and axis signs of a module")
    check.add_argument("port", help="serial device, e.g. /dev/ttyUSB0")
    check.add_argument("--seconds", type=float, default=3.0, help="how long to read (default 3)")
    check.add_argument("--baud", type=int, default=115200, help="baud (default 115200)")
    check.add_argument("--mode", choices=["witmotion", "text"], default="witmotion", help="stream format")
    check.add_argument("--range", type=float, default=16.0, help="accelerometer range, g (default 16)")
    check.add_argument("--rate", type=float, default=200.0, help="expected rate, Hz (default 200)")
    check.add_argument("--json", action="store_true", help="one JSON object on stdout")
    check.set_defaults(func=_cmd_imu_check)


# --- main ------------------------------------------------------------------------------------

_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_profile, _add_trial, _add_run, _add_status, _add_polish, _add_grid, _add_check, _add_report,
    _add_imu,
]


class _Parser(argparse.ArgumentParser):
    """Every parser, the top one and each verb's, takes ``--debug`` (``quietframe --debug run
    ...`` and ``quietframe run ... --debug``); SUPPRESS keeps a ``--debug`` given before the
    verb from being reset by the verb's parser."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                          help="print the traceback of an error")

    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        raise CliError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="quietframe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in _COMMANDS:
        add(sub)
    return parser


# Errors whose message is the whole story for the user.
_USER_ERRORS = (CliError, ConfigError, StateError, CampaignError, AdapterError, ValueError, OSError)


def _fitting_errors() -> tuple[type[BaseException], ...]:
    """Model-fitting and linear-algebra errors of the libraries loaded so far (numpy's is a
    ValueError already); a command that never imported torch cannot raise torch's."""
    found: list[type[BaseException]] = []
    if "torch" in sys.modules:
        found.append(sys.modules["torch"].linalg.LinAlgError)
    if "linear_operator" in sys.modules:
        from linear_operator.utils.errors import NanError, NotPSDError

        found += [NotPSDError, NanError]
    if "botorch" in sys.modules:
        from botorch.exceptions.errors import ModelFittingError

        found.append(ModelFittingError)
    return tuple(found)


def _one_line(exc: BaseException) -> str:
    """The error as the single line people get (``--debug`` adds the traceback)."""
    text = " ".join(str(exc).split())
    if isinstance(exc, _USER_ERRORS):
        return text
    if isinstance(exc, ImportError):
        return (f"Python module {exc.name or '?'} is missing ({text}): install it, or the quietframe "
                "extra that brings it (e.g. pip install 'quietframe[report]' for matplotlib)")
    if isinstance(exc, _fitting_errors()):
        return (f"the surrogate model could not be fitted ({type(exc).__name__}: {text}); more or "
                "more varied trials usually help")
    return f"internal error {type(exc).__name__}: {text} (rerun with --debug for the traceback)"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``quietframe`` console script."""
    debug = False
    keep_freed_memory()  # fewer page faults in φ and the GA; numbers unchanged (agent.allocator)
    try:
        args = build_parser().parse_args(argv)
        debug = getattr(args, "debug", False)
        # Only the verbs that run trials need Ax; reading a campaign must not pay its import.
        quiet_libraries(load_ax=args.command in {"run", "grid", "check"} or getattr(args, "confirm", False))
        return int(args.func(args))
    except KeyboardInterrupt:
        _err.print("quietframe: interrupted", markup=False)
        return EXIT_INTERRUPTED
    except Exception as exc:  # every failure is one line (docs/design.md "Command line"); --debug: traceback
        if debug:
            traceback.print_exc(file=sys.stderr)
        _err.print(f"quietframe: error: {_one_line(exc)}", markup=False, soft_wrap=True)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())

