"""quietframe command line: parse, check, call the library, print (DESIGN.md "Command line").

People get tables and progress bars (on stderr); ``--json`` prints one object on stdout for
machines. Every error is one line on stderr and exit status 2 (130 after Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from rich.console import Console
from rich.table import Table

from agent.config import Config, ConfigError, load_config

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


# --- main ------------------------------------------------------------------------------------

_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_profile]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        raise CliError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="quietframe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in _COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``quietframe`` console script."""
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except (CliError, ConfigError, ValueError, OSError) as exc:
        _err.print(f"quietframe: error: {exc}", markup=False, soft_wrap=True)
        return EXIT_USAGE
    except KeyboardInterrupt:
        _err.print("quietframe: interrupted", markup=False)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())

