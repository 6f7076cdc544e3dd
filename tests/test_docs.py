"""The repository explains itself: no pointer outside it, section references that resolve,
and README benchmark numbers that match the results files they quote."""

from __future__ import annotations

import json
import re
import statistics
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
METHOD = ROOT / "docs" / "method.md"
DESIGN = ROOT / "docs" / "design.md"
README = ROOT / "README.md"
RESULTS = ROOT / "benchmarks" / "results" / "trials_to_target.md"

TEXT_SUFFIXES = (".py", ".md", ".toml")
# Places outside the repository that a clone does not have.
OUTSIDE = ("../shared", "../seed", "shared/docs")
# "docs/method.md §3", "docs/method.md §2-3", "docs/method.md §1, §3, §8": every number must be a section.
METHOD_REF = re.compile(r"(?:docs/method\.md|METHOD\.md)((?:\s*(?:,|and)?\s*§\s?\d+(?:\s*[-–]\s*\d+)?)+)")
# 'docs/design.md "Contracts"' or 'docs/design.md "Contracts"': the name must start a heading.
DESIGN_REF = re.compile(r"(?:docs/design\.md|DESIGN\.md)\s+\"([^\"]+)\"")


def _tracked_text_files() -> list[Path]:
    try:
        listing = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True,
                                 text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    return [ROOT / name for name in listing.split("\0") if name.endswith(TEXT_SUFFIXES)]


def _headings(path: Path, level: str) -> list[str]:
    return [line[len(level) + 1:].strip() for line in path.read_text(encoding="utf-8").splitlines()
            if line.startswith(level + " ")]


def _method_sections() -> set[int]:
    return {int(m.group(1)) for h in _headings(METHOD, "##") if (m := re.match(r"(\d+)\.\s", h))}


def test_no_tracked_file_points_outside_the_repository():
    this = Path(__file__).resolve()
    found = []
    for path in _tracked_text_files():
        if path.resolve() == this or not path.is_file():
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            found += [f"{path.relative_to(ROOT)}:{n}: {ref}" for ref in OUTSIDE if ref in line]
    assert not found, "\n".join(found)


def test_method_sections_are_numbered_one_to_nine_at_least():
    # Code cites docs/method.md §1–§8 of the restated method; §9 holds the physics priors.
    assert set(range(1, 10)) <= _method_sections()


def test_every_method_reference_names_a_section_of_docs_method():
    sections = _method_sections()
    refs = 0
    bad = []
    for path in _tracked_text_files():
        if not path.is_file():
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for match in METHOD_REF.finditer(line):
                refs += 1
                numbers = {int(x) for x in re.findall(r"\d+", match.group(1))}
                if not numbers <= sections:
                    bad.append(f"{path.relative_to(ROOT)}:{n}: {match.group(0)}")
    assert refs > 0, "no 'docs/method.md §N' or 'docs/method.md §N' reference found: the pattern is stale"
    assert not bad, f"sections of docs/method.md are {sorted(sections)}:\n" + "\n".join(bad)


def test_every_design_reference_names_a_heading_of_docs_design():
    headings = [h.lower() for level in ("##", "###") for h in _headings(DESIGN, level)]
    bad = []
    for path in _tracked_text_files():
        if not path.is_file():
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for match in DESIGN_REF.finditer(line):
                if not any(h.startswith(match.group(1).lower()) for h in headings):
                    bad.append(f"{path.relative_to(ROOT)}:{n}: {match.group(0)}")
    assert not bad, "\n".join(bad)


def _markdown_table(text: str, header_start: str) -> list[list[str]]:
    """The rows (header first, separator dropped) of the first table whose header starts so."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not all(set(c) <= set("-: ") for c in cells):
            rows.append(cells)
    return rows


def _readme_headline() -> dict[tuple[str, str], str]:
    """README's trials-to-target table as {(problem / Td, method): median}."""
    rows = _markdown_table(README.read_text(encoding="utf-8"), "| problem / Td |")
    methods = [re.sub(r"\*|\(.*?\)", "", c).strip() for c in rows[0][1:]]
    return {(row[0], m): row[k + 1].replace("*", "") for row in rows[1:] for k, m in enumerate(methods)}


def _results_overview(path: Path = RESULTS) -> tuple[dict[tuple[str, str], str], dict[str, set[int]]]:
    """A results file's overview table: medians and, per method, the seed counts."""
    text = path.read_text(encoding="utf-8")
    rows = _markdown_table(text[text.index("## Overview"):], "| problem / Td |")
    methods = rows[0][1:]
    medians, seeds = {}, {}
    for row in rows[1:]:
        for method, cell in zip(methods, row[1:], strict=True):
            value, n = re.fullmatch(r"(\S+) \((\d+)\)", cell).groups()
            medians[row[0], method] = value
            seeds.setdefault(method, set()).add(int(n))
    return medians, seeds


def test_readme_headline_table_matches_the_results_file():
    readme = _readme_headline()
    results, _ = _results_overview()
    assert readme, "README has no '| problem / Td |' table"
    missing = sorted(set(readme) - set(results))
    assert not missing, f"README cells with no counterpart in {RESULTS.name}: {missing}"
    differ = {key: (readme[key], results[key]) for key in readme if readme[key] != results[key]}
    assert not differ, f"README vs {RESULTS.name} (README, results): {differ}"


def test_readme_seed_counts_match_the_results_file():
    match = re.search(r"(\d+) seeds per cell, (\d+) for\s+`([\w-]+)`", README.read_text(encoding="utf-8"))
    assert match, "README no longer says how many seeds its table rests on"
    per_cell, fewer, method = int(match.group(1)), int(match.group(2)), match.group(3)
    _, seeds = _results_overview()
    assert seeds.pop(method) == {fewer}
    assert all(counts == {per_cell} for counts in seeds.values()), seeds


def test_readme_table_of_the_cells_outside_the_prior_matches_its_results_files():
    rows = _markdown_table(README.read_text(encoding="utf-8"), "| problem (Td) |")
    # The default's column from its latest run, the plain surrogate's from the run of its current
    # code, on one CPU (README's caption).
    default = _results_overview(RESULTS.parent / "trials_to_target_gate90.md")[0]
    plain = _results_overview(RESULTS.parent / "trials_to_target_ind_grad.md")[0]
    assert len(rows) > 2, "README has no '| problem (Td) |' table"
    for row in rows[1:]:
        for results, method, cell in ((default, "qf-physics", row[1]), (plain, "qf-fused", row[2])):
            assert results[row[0], method] == cell.replace("*", ""), (row[0], method)


def test_readme_check_table_matches_its_results_file():
    rows = _markdown_table(README.read_text(encoding="utf-8"), "| cell checked |")
    results = json.loads((RESULTS.parent / "check_drift.json").read_text(encoding="utf-8"))
    assert len(rows) == 4, "README has no '| cell checked |' table of the three cells"
    for row in rows[1:]:
        label = row[0].removeprefix("main ")
        verdicts = [r["checks"][label]["passed"] for r in results]
        assert (row[1], row[2]) == (str(verdicts.count(True)), str(verdicts.count(False))), row[0]


def test_readme_transfer_table_matches_its_results_file():
    from benchmarks.transfer import BUDGET

    def cell(values: list[float]) -> str:
        def fmt(v: float) -> str:
            return f">{BUDGET}" if v > BUDGET else f"{v:g}"

        return f"{fmt(statistics.median(values))} ({', '.join(map(fmt, values))})"

    rows = _markdown_table(README.read_text(encoding="utf-8"), "| target cell | source |")
    results = json.loads((RESULTS.parent / "transfer.json").read_text(encoding="utf-8"))
    assert len(rows) == len(results) + 1, "README's transfer table has not one row per case"
    for row, case in zip(rows[1:], results, strict=True):
        assert [c.replace("*", "") for c in row[2:4]] == [cell(case["transfer"]), cell(case["fresh"])], row[0]
