"""The campaign report: six figures and one HTML page, from campaigns large, small and odd."""

from __future__ import annotations

import re
import shutil
import subprocess
from html import escape
from pathlib import Path

import numpy as np
import pytest
from conftest import campaign_toml
from matplotlib import image as mpimg

from agent.campaign import Campaign
from agent.config import load_config
from agent.ledger import cell_summary
from agent.report import write_report
from agent.state import StateError, Trial, load_state, new_state, save_state

CHROMIUM = Path("/usr/bin/chromium")
FIGURES = ("cycle_vibration", "surrogate", "convergence", "frequency_response", "waveforms", "tradeoff")
# The paper's frame band (docs/method.md §3), so the report shades the configured band.
CELL = "[cell]\nresonance_hz = 7.6\nresonance_band_hz = [6.76, 9.2]\n"


def _campaign(root: Path, budget: int, extra: str = "") -> Path:
    """A simulated campaign of Sobol trials only (plus the GA confirmation from 4 trials on)."""
    root.mkdir(parents=True, exist_ok=True)
    config = root / "campaign.toml"
    config.write_text(campaign_toml(budget=budget, initial=budget, repeats=1, extra=extra))
    Campaign(load_config(config), root / "S.json").run()
    return root / "S.json"


@pytest.fixture(scope="module")
def short_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _campaign(tmp_path_factory.mktemp("short"), budget=5, extra=CELL)


@pytest.fixture(scope="module")
def short_report(short_campaign: Path) -> dict:
    return write_report(short_campaign, short_campaign.parent / "report")


def _by_name(result: dict) -> dict[str, dict]:
    return {f["name"]: f for f in result["figures"]}


def _image_sources(html: str) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', html)


def test_short_campaign_draws_every_figure_and_the_page_shows_them(short_report):
    figures = _by_name(short_report)
    assert tuple(figures) == FIGURES
    index = Path(short_report["index"])
    html = index.read_text(encoding="utf-8")
    assert sorted(_image_sources(html)) == sorted(f"{name}.png" for name in FIGURES)
    for name, fig in figures.items():
        assert fig["status"] == "ok", f"{name}: {fig['reason']}"
        assert set(fig) == {"name", "path", "title", "status", "reason"} and fig["reason"] == ""
        png = Path(fig["path"])
        assert png.is_file() and png.parent == index.parent
        pixels = mpimg.imread(png)
        assert pixels.ndim == 3 and pixels.shape[0] > 300 and pixels.shape[1] > 600
        assert float(np.std(pixels)) > 0.0, f"{name}.png is blank"
        assert fig["title"] in html


def test_page_carries_the_campaigns_numbers(short_campaign, short_report):
    state = load_state(short_campaign)
    html = Path(short_report["index"]).read_text(encoding="utf-8")
    rec = state.recommendation
    assert "0.8 s" in html  # Td
    assert f"{rec['measured']['cycle_time']:.4g}" in html
    assert f"{rec['predicted']['vibration']:.4g}" in html
    assert f"{rec['v']:.1f} mm/s" in html
    ledger = html[html.index("<h2>Ledger</h2>"):]
    assert ledger.count("<tr class=") == len(state.trials)
    assert state.cell and escape(cell_summary(state.cell).removeprefix("cell, ")) in html  # as status says it
    assert "http://" not in html and "https://" not in html  # self-contained: no network


def test_three_trial_campaign_explains_the_figures_it_cannot_draw(tmp_path):
    state = _campaign(tmp_path / "tiny", budget=3)
    result = write_report(state, tmp_path / "report")
    figures = _by_name(result)
    html = Path(result["index"]).read_text(encoding="utf-8")
    for name in ("surrogate", "tradeoff"):
        fig = figures[name]
        assert fig["status"] == "skipped" and fig["path"] is None
        assert "3 completed trial" in fig["reason"] and "at least 4" in fig["reason"]
        assert fig["reason"] in html and f"{name}.png" not in html
        assert not (tmp_path / "report" / f"{name}.png").exists()
    ok = [f for f in result["figures"] if f["status"] == "ok"]
    assert {f["name"] for f in ok} == {"cycle_vibration", "convergence", "frequency_response", "waveforms"}
    assert sorted(_image_sources(html)) == sorted(Path(f["path"]).name for f in ok)
    assert "2 of 6 figures could not be drawn" in html


def test_missing_recordings_cost_only_the_signal_figures(short_campaign, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(short_campaign.parent, copy, ignore=shutil.ignore_patterns("report"))
    for npz in (copy / "S.recordings").glob("*.npz"):
        npz.unlink()
    out = tmp_path / "report"
    out.mkdir()
    (out / "waveforms.png").write_bytes(b"stale figure of an earlier report")
    result = write_report(copy / "S.json", out)
    figures = _by_name(result)
    for name in ("frequency_response", "waveforms"):
        assert figures[name]["status"] == "skipped", name
        assert "recordings" in figures[name]["reason"]
    assert not (out / "waveforms.png").exists()  # no stale figure left beside the page
    assert all(figures[n]["status"] == "ok" for n in ("cycle_vibration", "surrogate", "convergence"))
    html = Path(result["index"]).read_text(encoding="utf-8")
    assert "recordings S.recordings/trial-0000.npz missing" in html


def test_campaign_with_no_completed_trial_still_gives_a_page(tmp_path, write_config):
    config = load_config(write_config(budget=3))
    state = new_state(config.as_plain())
    state.trials.append(Trial(index=0, kind="initial", params={"v": 2000.0, "a": 5e4, "j": 1e6},
                              status="failed", error="adapter: cable pulled"))
    save_state(tmp_path / "S.json", state)
    result = write_report(tmp_path / "S.json", tmp_path / "report")
    assert all(f["status"] == "skipped" and f["reason"] for f in result["figures"])
    html = Path(result["index"]).read_text(encoding="utf-8")
    assert "No completed trial yet" in html and "cable pulled" in html
    assert _image_sources(html) == []


def test_a_broken_state_file_is_a_one_line_error(tmp_path):
    bad = tmp_path / "S.json"
    bad.write_text('{"schema": 1, "trials": [')
    with pytest.raises(StateError, match="not valid JSON"):
        write_report(bad, tmp_path / "report")


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium "
                    "(apt-get install -y chromium)")
def test_every_image_loads_in_headless_chromium(short_report, tmp_path):
    index = Path(short_report["index"]).resolve()
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000",
           "--dump-dom", index.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True).stdout
    check = re.search(r'<p id="image-check"([^>]*)>', dom)
    assert check, "the page's image check did not run"
    attrs = dict(re.findall(r'(data-[a-z]+)="([^"]*)"', check.group(1)))
    assert attrs["data-status"] == "ok", f"images that failed to load: {attrs.get('data-failed')}"
    assert attrs["data-loaded"] == attrs["data-total"] == str(len(FIGURES))
