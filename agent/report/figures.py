"""The six figures of the campaign report, one small function each.

Each ``fig_*`` function takes a :class:`~agent.report.data.ReportData` and a PNG path, draws
with matplotlib's object API (``matplotlib.figure.Figure``: no pyplot, no global state, the
Agg canvas, so it runs headless), writes the file and returns the caption the HTML page
prints under it. When the campaign is too small for a figure it raises
:class:`~agent.report.data.FigureSkipped` with the reason instead.

The figures follow the paper's (docs/method.md names it): cycle time against vibration of every
trial (its Fig. 12), surrogate slices (Fig. 13), convergence (Fig. 14), the frame's
frequency response with the motion harmonics (Figs. 15, 17), time waveforms (Fig. 18), and
the trade-off between required cycle time and least vibration (its Table 2, as a curve).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from numpy.typing import NDArray

from adapters import Recording
from agent.polish import tradeoff_curve
from agent.report.data import FigureSkipped, ReportData
from agent.state import Trial
from objectives.features import MIN_INPUT_FRACTION, FrequencyResponse, find_resonance, frequency_response
from objectives.fitness import fused_fitness
from objectives.path import DoorPath
from objectives.spectrum import harmonic_amplitudes

# Ours: pixels per inch of the PNGs (a 7.5 in wide figure is 900 px: sharp on a laptop).
DPI = 120
# Ours: (a, j) grid points per axis of the surrogate slices (45² = 2025 predictions).
SLICE_GRID = 45
# Ours: trials within this fraction of the v range of the slice's v are drawn as "near".
SLICE_NEAR_V_FRACTION = 0.1
# Ours: trial numbers are written beside the points up to this many trials.
MAX_LABELLED_TRIALS = 30
# Ours: above this many trials the markers shrink to SMALL_MARKER_SCALE, so crowds stay legible.
CROWD_TRIALS = 60
SMALL_MARKER_SCALE = 0.6
# Ours: the frequency response pools the recordings of at most this many trials (evenly
# spread over the campaign), which bounds the time a 300-trial report takes.
MAX_FRF_TRIALS = 40
# Ours: a single trial's motion spectrum has zeros (docs/method.md §2) where H1 shows false peaks;
# recordings of at least this many different parameter sets fill them in.
MIN_FRF_TRIALS = 2
# Ours: the frequency axis ends at max(FRF_MIN_SPAN_HZ, FRF_SPAN_FACTOR × resonance), or Nyquist.
FRF_MIN_SPAN_HZ = 25.0
FRF_SPAN_FACTOR = 2.5
# Ours: highest harmonic order computed for the harmonic stems (cut at the axis' end anyway).
MAX_HARMONIC_ORDER = 199
# Ours: required cycle times on the trade-off curve, one GA each (≈ 0.2 s without the hybrid).
TRADEOFF_POINTS = 16

MM_PER_M = 1000.0
FEASIBLE_COLOUR = "tab:blue"
INFEASIBLE_COLOUR = "tab:red"
BASELINE_COLOUR = "tab:orange"
RECOMMENDED_COLOUR = "tab:green"
# Every kind of a counted trial (agent.state.TrialKind but "check", which is not model data).
KIND_MARKERS = {"initial": "o", "transfer": "v", "model": "s", "grid": "D", "confirm": "^"}
KIND_LABELS = {"initial": "space-filling (Sobol)", "transfer": "from the earlier campaigns (--from)",
               "model": "model-chosen", "grid": "grid", "confirm": "GA optimum, confirmed"}


# --------------------------------------------------------------------------- shared helpers


def _figure(width_in: float, height_in: float) -> Figure:
    return Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")


def _save(fig: Figure, path: Path) -> None:
    fig.savefig(path, dpi=DPI, facecolor="white")


def _params_text(params: dict[str, float]) -> str:
    """``v = 2245 mm/s, a = 29874 mm/s², j = 2.21e+06 mm/s³``."""
    return f"v = {params['v']:.0f} mm/s, a = {params['a']:.0f} mm/s², j = {params['j']:.3g} mm/s³"


def _means(trials: Sequence[Trial], key: str, table: str = "mean") -> NDArray[np.float64]:
    return np.array([getattr(t, table).get(key, math.nan) for t in trials], dtype=float)


def _marker_scale(n_trials: int) -> float:
    return SMALL_MARKER_SCALE if n_trials > CROWD_TRIALS else 1.0


def _mark_recommended(ax: Axes, x: float, y: float, label: str) -> Line2D:
    (star,) = ax.plot([x], [y], marker="*", ms=17, mfc="gold", mec="black", mew=1.0, ls="none",
                      zorder=6, label=label)
    return star


def _chosen_or_skip(data: ReportData) -> tuple[Trial, str]:
    chosen, how = data.recommended()
    if chosen is None:
        raise FigureSkipped("no completed trial, so nothing is recommended yet")
    return chosen, how


# --------------------------------------------------------------------------- 1. (T, A) scatter


def _kind_legend(kinds: Sequence[str], feasible: set[bool]) -> list[Line2D]:
    """Legend proxies: marker shape = how the trial was chosen, colour = whether it met Td."""
    handles = [Line2D([], [], marker=KIND_MARKERS.get(k, "o"), color="0.3", mfc="white", ls="none",
                      label=KIND_LABELS.get(k, k)) for k in kinds]
    for ok, colour, label in ((True, FEASIBLE_COLOUR, "meets Td"), (False, INFEASIBLE_COLOUR, "misses Td")):
        if ok in feasible:
            handles.append(Line2D([], [], marker="o", color=colour, ls="none", label=label))
    return handles


def fig_cycle_vibration(data: ReportData, path: Path) -> str:
    """Cycle time against vibration of every completed trial, Td drawn (paper Fig. 12).

    Error bars are ±1 standard error of the mean over the trial's repeats (s, m/s²).
    """
    done = data.completed
    if not done:
        raise FigureSkipped("no completed trial yet")
    fig = _figure(7.5, 5.0)
    ax = fig.add_subplot()
    size = 6 * _marker_scale(len(done))
    for t in done:
        colour = FEASIBLE_COLOUR if data.feasible(t) else INFEASIBLE_COLOUR
        ax.errorbar(t.mean["cycle_time_s"], t.mean["vibration"], xerr=t.sem.get("cycle_time_s", 0.0),
                    yerr=t.sem.get("vibration", 0.0), fmt=KIND_MARKERS.get(t.kind, "o"), color=colour,
                    mfc=colour if t.kind != "confirm" else "white", ms=size, elinewidth=0.8, capsize=2)
        if len(done) <= MAX_LABELLED_TRIALS:
            ax.annotate(str(t.index), (t.mean["cycle_time_s"], t.mean["vibration"]), xytext=(4, 3),
                        textcoords="offset points", fontsize=7, color="0.35")
    td = data.td_s
    ax.axvline(td, color="black", ls="--", lw=1.2)
    lo, hi = ax.get_xlim()
    hi = max(hi, td + 0.02 * (hi - lo))
    ax.axvspan(td, hi, color=INFEASIBLE_COLOUR, alpha=0.07, lw=0)
    ax.set_xlim(min(lo, td - 0.02 * (hi - lo)), hi)
    kinds = sorted({t.kind for t in done}, key=list(KIND_MARKERS).index)
    handles = _kind_legend(kinds, {data.feasible(t) for t in done})
    handles.append(Line2D([], [], color="black", ls="--", label=f"Td = {td:g} s (feasible to the left)"))
    chosen, how = _chosen_or_skip(data)
    handles.append(_mark_recommended(ax, chosen.mean["cycle_time_s"], chosen.mean["vibration"],
                                     f"{how}: trial {chosen.index}"))
    ax.legend(handles=handles, fontsize=8, loc="best", framealpha=0.9)
    ax.set_xlabel("cycle time T (s)")
    ax.set_ylabel("vibration A = max |frame acceleration| (m/s²)")
    ax.set_title("Cycle time vs vibration of every trial (cf. paper Fig. 12)")
    ax.grid(alpha=0.3)
    _save(fig, path)
    n_ok = sum(data.feasible(t) for t in done)
    return (f"{len(done)} completed trials, {n_ok} of them meet Td = {td:g} s (dashed line; the "
            f"shaded side misses it). Error bars: ±1 standard error over the repeats. Star: the "
            f"{how} trial {chosen.index}.")


# --------------------------------------------------------------------------- 2. surrogate slices


def _slice_grid(data: ReportData, v_mm_s: float) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Surrogate over an (a, j) grid at fixed v: ``a``, ``j`` (mm/s², mm/s³), predicted
    cycle time (s), vibration mean and std (m/s²), each of shape (SLICE_GRID, SLICE_GRID)."""
    box = data.config.search
    a_grid, j_grid = np.meshgrid(np.linspace(*box.a, SLICE_GRID), np.linspace(*box.j, SLICE_GRID))
    X = np.column_stack([np.full(a_grid.size, v_mm_s), a_grid.ravel(), j_grid.ravel()])
    mean, std = data.gp().predict(X)
    shape = a_grid.shape
    return (a_grid, j_grid, mean[:, 0].reshape(shape), mean[:, 1].reshape(shape),
            std[:, 1].reshape(shape))


def _overlay_trials(ax: Axes, data: ReportData, v0: float, chosen: Trial) -> None:
    box = data.config.search
    near_v = SLICE_NEAR_V_FRACTION * (box.v[1] - box.v[0])
    done = data.completed
    a = _means(done, "a", "params") / 1e3
    j = _means(done, "j", "params") / 1e6
    near = np.abs(_means(done, "v", "params") - v0) <= near_v
    ax.scatter(a[~near], j[~near], s=18, c="0.6", edgecolors="white", linewidths=0.6,
               label="trials at other v")
    ax.scatter(a[near], j[near], s=30, c="white", edgecolors="black", linewidths=0.8,
               label=f"trials with |v − {v0:.0f}| ≤ {near_v:.0f} mm/s")
    _mark_recommended(ax, chosen.params["a"] / 1e3, chosen.params["j"] / 1e6, f"trial {chosen.index}")


def fig_surrogate(data: ReportData, path: Path) -> str:
    """Predicted vibration and its uncertainty over (a, j) at the recommended v (paper Fig. 13)."""
    chosen, how = _chosen_or_skip(data)
    v0 = chosen.params["v"]
    a_grid, j_grid, cycle, vib, vib_std = _slice_grid(data, v0)
    a_k, j_m = a_grid / 1e3, j_grid / 1e6
    td = data.td_s
    fig = _figure(11.5, 4.8)
    ax_mean, ax_std = fig.subplots(1, 2, sharex=True, sharey=True)
    filled = ax_mean.contourf(a_k, j_m, vib, levels=14, cmap="viridis")
    fig.colorbar(filled, ax=ax_mean, label="predicted vibration A (m/s²)")
    if cycle.min() < td < cycle.max():
        slow = ax_mean.contourf(a_k, j_m, cycle, levels=[td, cycle.max()], colors="none", hatches=["//"])
        slow.set_edgecolor("white")
        slow.set_linewidth(0)
        ax_mean.contour(a_k, j_m, cycle, levels=[td], colors="white", linewidths=1.5, linestyles="--")
    spread = ax_std.contourf(a_k, j_m, vib_std, levels=14, cmap="magma")
    fig.colorbar(spread, ax=ax_std, label="posterior std of A (m/s²)")
    for ax in (ax_mean, ax_std):
        _overlay_trials(ax, data, v0, chosen)
        ax.set_xlabel("acceleration a (10³ mm/s²)")
    ax_mean.set_ylabel("jerk j (10⁶ mm/s³)")
    ax_mean.set_title("predicted vibration (hatched: predicted T > Td)", fontsize=10)
    ax_std.set_title("its uncertainty (std)", fontsize=10)
    fig.legend(handles=ax_std.get_legend_handles_labels()[0], loc="outside lower center", ncols=3,
               fontsize=8, facecolor="0.6", framealpha=1.0)
    fig.suptitle(f"Surrogate over (a, j) at the {how} v = {v0:.0f} mm/s (cf. paper Fig. 13)")
    _save(fig, path)
    n = len(data.completed)
    return (f"The two-kernel GPR surrogate (docs/method.md §5) fitted to all {n} completed trials, cut at "
            f"v = {v0:.0f} mm/s (the {how} trial {chosen.index}). Left: predicted vibration, with "
            f"the predicted cycle time above Td = {td:g} s hatched (white dashed line: T = Td). "
            "Right: the model's standard deviation; it is small near trials and large far from them.")


# --------------------------------------------------------------------------- 3. convergence


def _running_best_feasible(vib: NDArray, feasible: NDArray) -> NDArray:
    """Least vibration among feasible trials so far (NaN before the first one)."""
    masked = np.where(feasible, vib, np.inf)
    best = np.minimum.accumulate(masked)
    return np.where(np.isfinite(best), best, np.nan)


def _mark_phases(ax: Axes, kinds: Sequence[str]) -> None:
    if "model" in kinds:
        first = kinds.index("model") + 1
        ax.axvline(first - 0.5, color="0.5", ls=":", lw=1.0)
        ax.text(first - 0.4, 0.97, "model-chosen →", transform=ax.get_xaxis_transform(), fontsize=7,
                color="0.4", va="top")


def fig_convergence(data: ReportData, path: Path) -> str:
    """Best feasible vibration and fused fitness against completed trials (paper Fig. 14)."""
    done = data.completed
    if not done:
        raise FigureSkipped("no completed trial yet")
    n = np.arange(1, len(done) + 1)
    cycle, vib = _means(done, "cycle_time_s"), _means(done, "vibration")
    feasible = cycle <= data.td_s
    lo, hi = data.vibration_range()
    fitness = np.asarray(fused_fitness(cycle, vib, data.td_s, lo, hi), dtype=float)
    kinds = [t.kind for t in done]
    area = 20 * _marker_scale(len(done)) ** 2
    fig = _figure(7.5, 6.0)
    ax_vib, ax_fit = fig.subplots(2, 1, sharex=True)
    if np.any(feasible):
        ax_vib.scatter(n[feasible], vib[feasible], s=area, color=FEASIBLE_COLOUR, label="trial, meets Td")
    if not np.all(feasible):
        ax_vib.scatter(n[~feasible], vib[~feasible], s=area, facecolors="none", edgecolors=INFEASIBLE_COLOUR,
                       label="trial, misses Td")
    best = _running_best_feasible(vib, feasible)
    if np.any(feasible):
        ax_vib.step(n, best, where="post", color="black", lw=1.5, label="best feasible so far")
    else:
        ax_vib.text(0.5, 0.5, f"no trial meets Td = {data.td_s:g} s yet", transform=ax_vib.transAxes,
                    ha="center", fontsize=10, color=INFEASIBLE_COLOUR)
    ax_vib.set_ylabel("vibration A (m/s²)")
    ax_vib.legend(fontsize=8)
    ax_fit.scatter(n, fitness, s=area, color="0.45", label="trial")
    ax_fit.step(n, np.minimum.accumulate(fitness), where="post", color="black", lw=1.5,
                label="best so far")
    ax_fit.axhline(1.0, color=INFEASIBLE_COLOUR, ls="--", lw=1.0, label="F = 1 (Td met below)")
    ax_fit.set_ylabel("fused fitness F (1)")
    ax_fit.set_xlabel("completed trials")
    ax_fit.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_fit.legend(fontsize=8)
    for ax in (ax_vib, ax_fit):
        _mark_phases(ax, kinds)
        ax.grid(alpha=0.3)
    ax_vib.set_title("Convergence (cf. paper Fig. 14)")
    _save(fig, path)
    tail = (f"the best feasible vibration is {np.nanmin(best):.3g} m/s² (trial "
            f"{done[int(np.nanargmin(best))].index})" if np.any(feasible) else "no trial meets Td yet")
    return (f"Top: measured vibration of each completed trial and the least among those meeting "
            f"Td = {data.td_s:g} s so far. Bottom: the priority-fused fitness F = h(T) + Â "
            f"(docs/method.md §6, Â over the measured range {lo:.3g}–{hi:.3g} m/s²); below 1 means Td is "
            f"met. After {len(done)} trials {tail}.")


# --------------------------------------------------------------------------- 4. frequency response


def _spread(items: Sequence[Trial], n_max: int) -> list[Trial]:
    """At most ``n_max`` items evenly spread over the sequence (first and last kept)."""
    if len(items) <= n_max:
        return list(items)
    keep = np.unique(np.linspace(0, len(items) - 1, n_max).round().astype(int))
    return [items[k] for k in keep]


def _pooled_recordings(data: ReportData) -> tuple[list[Recording], float, int]:
    """Recordings of several trials at one sampling rate: (recordings, fs in Hz, n trials)."""
    by_trial: list[list[Recording]] = []
    for trial in _spread([t for t in data.completed if t.recordings is not None], MAX_FRF_TRIALS):
        try:
            by_trial.append(data.recordings(trial))
        except FigureSkipped:
            continue
    rates = Counter(round(r.fs, 6) for recs in by_trial for r in recs)
    if not rates:
        raise FigureSkipped("no trial has usable recordings")
    fs = rates.most_common(1)[0][0]
    by_trial = [kept for recs in by_trial if (kept := [r for r in recs if round(r.fs, 6) == fs])]
    if len(by_trial) < MIN_FRF_TRIALS:
        raise FigureSkipped(f"recordings of {len(by_trial)} trial(s) at one sampling rate; the frequency "
                            f"response needs {MIN_FRF_TRIALS} or more (one motion's spectrum has zeros "
                            "that make false peaks)")
    return [r for recs in by_trial for r in recs], float(fs), len(by_trial)


def _resonance_band(data: ReportData, response: FrequencyResponse) -> tuple[tuple[float, float], float, str]:
    """The band to shade (Hz), the resonance frequency (Hz) and where the band comes from.

    The config's ``[cell] resonance_band_hz`` when set; else the half-power band of the
    measured peak, looked for within ±50 % of ``[cell] resonance_hz`` when that is known.
    """
    cell = data.config.cell
    nyquist = response.fs_hz / 2
    if cell.resonance_band_hz is not None:
        band = (float(cell.resonance_band_hz[0]), float(cell.resonance_band_hz[1]))
        if cell.resonance_hz is not None:
            peak = float(cell.resonance_hz)
        elif band[1] <= nyquist:
            peak = find_resonance(response, band_hz=band).freq_hz
        else:
            peak = 0.5 * (band[0] + band[1])
        return band, peak, "config [cell] resonance_band_hz"
    if cell.resonance_hz is not None and cell.resonance_hz < nyquist:
        f_n = float(cell.resonance_hz)
        found = find_resonance(response, band_hz=(0.5 * f_n, min(1.5 * f_n, nyquist)))
        return found.band_hz, f_n, "half-power band of the measured peak near [cell] resonance_hz"
    found = find_resonance(response)
    return found.band_hz, found.freq_hz, "half-power band of the highest measured peak"


def _harmonics(data: ReportData, trial: Trial, f_max_hz: float) -> tuple[NDArray, NDArray, NDArray, float]:
    """Odd harmonics of a trial's motion up to ``f_max_hz``: orders, Hz, m/s²; and T in s."""
    cell = data.config.cell
    stroke = DoorPath(cell.path_mm, cell.blend_radius_mm).length_mm
    p = trial.params
    spec = harmonic_amplitudes(stroke, p["v"], p["a"], p["j"], cell.dwell_s, max_order=MAX_HARMONIC_ORDER)
    keep = (spec.orders % 2 == 1) & (spec.freq_hz <= f_max_hz)
    period = float(1.0 / spec.freq_hz[0])
    return spec.orders[keep], spec.freq_hz[keep], spec.amplitude_mm_s2[keep] / MM_PER_M, period


def _stems(ax: Axes, data: ReportData, trial: Trial, label: str, colour: str, f_max: float,
           f_res: float) -> str:
    """Draw a trial's odd harmonics as stems and ring the one nearest the resonance; its order
    k and harmonic proximity λ = |k·f0 − fn|/fn (docs/method.md §3, eq. 15) go in the legend."""
    orders, freq, amp, period = _harmonics(data, trial, f_max)
    if not amp.size:
        return f"{label}: no harmonic below {f_max:g} Hz"
    floor = max(float(amp.max()) * 1e-4, 1e-9)
    amp = np.maximum(amp, floor)
    near = int(np.argmin(np.abs(freq - f_res)))
    lam = abs(freq[near] - f_res) / f_res
    ax.vlines(freq, floor, amp, color=colour, lw=1.4, alpha=0.8)
    ax.plot(freq, amp, "o", color=colour, ms=4,
            label=f"{label} trial {trial.index}: T = {period:.3f} s, f0 = {1 / period:.2f} Hz; "
                  f"nearest fn: k = {orders[near]}, λ = {lam:.2f}")
    ax.plot(freq[near], amp[near], "o", ms=11, mfc="none", mec=colour, mew=1.5)
    return (f"{label}: harmonic nearest the resonance k = {orders[near]} at {freq[near]:.2f} Hz "
            f"(λ = {lam:.2f}), {amp[near]:.3g} m/s²")


def fig_frequency_response(data: ReportData, path: Path) -> str:
    """Frame frequency response from the campaign's recordings, the resonance band and the
    harmonics of the baseline and recommended motions (paper Figs. 15 and 17)."""
    recs, fs, n_trials = _pooled_recordings(data)
    n = min(r.robot_acc.size for r in recs)
    response = frequency_response([r.robot_acc[:n] for r in recs], [r.frame_acc[:n] for r in recs], fs)
    band, f_res, source = _resonance_band(data, response)
    f_max = min(fs / 2, max(FRF_MIN_SPAN_HZ, FRF_SPAN_FACTOR * f_res, 1.2 * band[1]))
    shown = (response.freq_hz > 0) & (response.freq_hz <= f_max)
    excited = response.input_psd >= MIN_INPUT_FRACTION * response.input_psd[shown].max()
    gain = np.where(response.gain > 0, response.gain, np.nan)
    fig = _figure(8.5, 6.4)
    ax_frf, ax_h = fig.subplots(2, 1, sharex=True)
    ax_frf.semilogy(response.freq_hz[shown], gain[shown], color="0.8", lw=0.8,
                    label="|H1|, little input power")
    ax_frf.semilogy(response.freq_hz[shown], np.where(excited, gain, np.nan)[shown], color="tab:purple",
                    lw=1.2, label="|H1| = |frame / platform acceleration|")
    ax_frf.axvline(f_res, color="black", ls=":", lw=1.0, label=f"resonance {f_res:.2f} Hz")
    ax_frf.set_ylabel("gain |H1| (1)")
    ax_frf.set_title("Frame frequency response and motion harmonics (cf. paper Figs. 15, 17)")
    baseline, (chosen, how) = data.baseline(), _chosen_or_skip(data)
    notes = [_stems(ax_h, data, baseline, "baseline", BASELINE_COLOUR, f_max, f_res)]
    if chosen.index != baseline.index:
        notes.append(_stems(ax_h, data, chosen, how.split(" ")[0], RECOMMENDED_COLOUR, f_max, f_res))
    ax_h.set_yscale("log")
    low, high = ax_h.get_ylim()
    ax_h.set_ylim(low, high * 8.0)  # room for the legend
    ax_h.axvline(f_res, color="black", ls=":", lw=1.0)
    ax_h.set_ylabel("harmonic amplitude (m/s²)")
    ax_h.set_xlabel("frequency (Hz)")
    for ax in (ax_frf, ax_h):
        ax.axvspan(*band, color="tab:red", alpha=0.12, lw=0,
                   label=f"resonance band {band[0]:.2f}–{band[1]:.2f} Hz" if ax is ax_frf else None)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7.5, loc="upper right", framealpha=0.9)
    ax_h.set_xlim(0, f_max)
    _save(fig, path)
    return (f"Top: H1 estimate of the robot → frame transfer function from {len(recs)} recordings of "
            f"{n_trials} trials (each cut to the shortest, {n / fs:.2f} s at {fs:g} Hz); grey where the "
            f"motion put little power. Shaded: the resonance band, {band[0]:.2f}–{band[1]:.2f} Hz "
            f"({source}). Bottom: odd harmonics of the motions from the closed form (docs/method.md §2). "
            + "; ".join(notes) + ".")


# --------------------------------------------------------------------------- 5. waveforms


def _first_usable(data: ReportData, trial: Trial) -> Recording | None:
    try:
        return data.recordings(trial)[0]
    except FigureSkipped:
        return None


def _waveform_column(axes: Sequence[Axes], rec: Recording, trial: Trial, label: str, colour: str) -> None:
    t = np.arange(rec.robot_acc.size) / rec.fs
    robot = rec.robot_acc - np.median(rec.robot_acc)
    frame = rec.frame_acc - np.median(rec.frame_acc)
    axes[0].plot(t, robot, color=colour, lw=0.8)
    axes[1].plot(t, frame, color=colour, lw=0.8)
    peak = float(np.max(np.abs(frame)))
    for sign in (1, -1):
        axes[1].axhline(sign * peak, color="black", ls="--", lw=0.7)
    axes[1].text(0.98, 0.5, f"max |a| = {peak:.3g} m/s²\n(dashed)", transform=axes[1].transAxes,
                 ha="right", va="center", fontsize=8, bbox={"fc": "white", "ec": "0.8", "alpha": 0.9})
    axes[0].set_title(f"{label}: trial {trial.index} (T = {trial.mean['cycle_time_s']:.3f} s, "
                      f"A = {trial.mean['vibration']:.3g} m/s²)\n{_params_text(trial.params)}", fontsize=8.5)
    axes[1].set_xlabel("time (s)")


def fig_waveforms(data: ReportData, path: Path) -> str:
    """Platform and frame acceleration of the baseline and the recommended trial (paper Fig. 18)."""
    baseline = data.baseline()
    if baseline is None:
        raise FigureSkipped("no completed trial yet")
    chosen, how = _chosen_or_skip(data)
    pairs = [("baseline", baseline, BASELINE_COLOUR)]
    if chosen.index != baseline.index:
        pairs.append((how.split(" ")[0], chosen, RECOMMENDED_COLOUR))
    found = [(label, trial, colour, rec) for label, trial, colour in pairs
             if (rec := _first_usable(data, trial)) is not None]
    if not found:
        raise FigureSkipped(f"neither the baseline (trial {baseline.index}) nor the {how} trial has "
                            "usable recordings")
    fig = _figure(5.2 * len(found) + 1.0, 5.6)
    axes = fig.subplots(2, len(found), sharex=True, sharey="row", squeeze=False)
    for col, (label, trial, colour, rec) in enumerate(found):
        _waveform_column(axes[:, col], rec, trial, label, colour)
    axes[0, 0].set_ylabel("platform acceleration (m/s²)")
    axes[1, 0].set_ylabel("frame acceleration (m/s²)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.suptitle("Platform and frame acceleration, first repeat (cf. paper Fig. 18)")
    _save(fig, path)
    missing = [f"{label} trial {trial.index}" for label, trial, _ in pairs
               if trial.index not in {f[1].index for f in found}]
    same = " The recommended trial is the baseline itself." if len(pairs) == 1 else ""
    gone = f" No usable recordings for the {', '.join(missing)}." if missing else ""
    return ("Main-axis acceleration of the moving platform (top) and of the frame (bottom), bias "
            "(median) removed, first repeat of each trial. Dashed: ± the vibration index of that "
            f"repeat; the frame keeps ringing after the robot stops.{same}{gone}")


# --------------------------------------------------------------------------- 6. trade-off


def surrogate_tradeoff(data: ReportData, n_points: int = TRADEOFF_POINTS) -> list[dict[str, Any]]:
    """:func:`agent.polish.tradeoff_curve` of the campaign's surrogate, with its margin and seed."""
    camp = data.config.campaign
    vib = [t.mean["vibration"] for t in data.completed]
    return tradeoff_curve(data.gp(), vib, n_points, kappa=camp.polish_kappa, seed=camp.seed)


def _measured_front(cycle: NDArray, vib: NDArray) -> tuple[NDArray, NDArray]:
    """Least measured vibration among trials with T ≤ Td, as a step function of Td."""
    order = np.argsort(cycle)
    return cycle[order], np.minimum.accumulate(vib[order])


def fig_tradeoff(data: ReportData, path: Path) -> str:
    """Least predicted vibration against the required cycle time (GA on the final surrogate)."""
    curve = surrogate_tradeoff(data)
    done = data.completed
    cycle, vib = _means(done, "cycle_time_s"), _means(done, "vibration")
    camp = data.config.campaign
    td_c = np.array([p["td_s"] for p in curve])
    vib_c = np.array([p["vibration"] for p in curve])
    ok = np.array([p["feasible"] for p in curve], dtype=bool)
    fig = _figure(7.5, 5.0)
    ax = fig.add_subplot()
    ax.scatter(cycle, vib, s=16, color="0.75", label="trials (measured T, A)")
    front_t, front_a = _measured_front(cycle, vib)
    ax.step(front_t, front_a, where="post", color="0.45", lw=1.0, label="least measured A with T ≤ Td")
    ax.plot(td_c, np.where(ok, vib_c, np.nan), color=RECOMMENDED_COLOUR, lw=1.5)
    margin = f" + {camp.polish_kappa:g}σ" if camp.polish_kappa else ""
    ax.plot(td_c[ok], vib_c[ok], "o", color=RECOMMENDED_COLOUR,
            label=f"GA optimum on the surrogate, predicted T{margin} ≤ Td")
    if np.any(~ok):
        ax.plot(td_c[~ok], vib_c[~ok], "o", mfc="white", color=RECOMMENDED_COLOUR,
                label=f"GA optimum, but predicted T{margin} > Td")
    ax.axvline(data.td_s, color="black", ls="--", lw=1.2, label=f"campaign's Td = {data.td_s:g} s")
    chosen, how = _chosen_or_skip(data)
    _mark_recommended(ax, chosen.mean["cycle_time_s"], chosen.mean["vibration"],
                      f"{how}: trial {chosen.index} (measured)")
    ax.set_xlabel("required cycle time Td (s)")
    ax.set_ylabel("least vibration A (m/s²)")
    ax.set_title("Trade-off: least predicted vibration vs required cycle time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)
    return (f"For {len(curve)} required cycle times across the measured range, the GA's least "
            f"predicted vibration on the final surrogate, subject to predicted T{margin}_T ≤ Td (the "
            "campaign's polish rule, docs/method.md §7). Grey: the measured trials and the least measured "
            "vibration among those at least as fast as each Td.")
