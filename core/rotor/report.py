"""Files of a rotor analysis: the angles table, the harmonic peaks, the report and the plots
of the paper's figs. 8 (flap angle over time per blade) and 9 (flap spectrum with 1P, 2P…).

* ``angles.csv`` — ``frame,time,azimuth_deg,blade,flap_deg,lead_lag_deg,torsion_deg``, one
  row per frame and blade (blades numbered from 1), an empty field for a gap;
* ``stations.csv`` — ``frame,blade,radius_m,chord_deg`` (chord angle along the span);
* ``peaks.csv`` — ``blade,order,frequency_hz,amplitude_deg,phase_deg,phase_vs_blade1_deg``;
* ``report.md`` — the figures, the notes and the calibration's quality;
* ``fig8_flap.png``, ``fig9_spectrum.png`` (matplotlib, imported only here).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..formats.files import atomic_write
from .analysis import RotorAngles
from .spectrum import amplitude_spectrum, blade_phases, harmonic_peaks

__all__ = ["flap_peaks", "write_angles_csv", "write_stations_csv", "write_peaks_csv",
           "plot_flap", "plot_spectrum", "write_report"]


def _num(x, fmt="{:.6f}"):
    return fmt.format(x) if np.isfinite(x) else ""


def flap_peaks(result: RotorAngles, rate: float, orders=(1, 2, 3, 4)):
    """Harmonic peaks of each blade's flap angle (None for a blade with too few samples or
    a recording too short; the reason goes to ``result.notes``)."""
    from ..errors import InputError

    out = []
    for b in range(result.n_blades):
        x = result.flap_deg[:, b]
        try:
            out.append(harmonic_peaks(x, rate, result.rotation_hz, orders=orders)
                       if np.isfinite(x).sum() >= max(8, len(x) // 4) else None)
        except InputError as exc:
            out.append(None)
            note = f"no flap harmonics: {exc}"
            if note not in result.notes:
                result.notes.append(note)
    return out


def write_angles_csv(path, result: RotorAngles, frames) -> None:
    """``angles.csv`` of ``result`` with the file's frame numbers ``frames (F,)``."""
    with atomic_write(path, newline="") as f:
        f.write("frame,time,azimuth_deg,blade,flap_deg,lead_lag_deg,torsion_deg\n")
        for i, fr in enumerate(frames):
            for b in range(result.n_blades):
                f.write(f"{int(fr)},{result.time[i]:.6f},{_num(result.azimuth_deg[i])},{b + 1},"
                        f"{_num(result.flap_deg[i, b])},{_num(result.lead_lag_deg[i, b])},"
                        f"{_num(result.torsion_deg[i, b])}\n")


def write_stations_csv(path, result: RotorAngles, frames) -> None:
    with atomic_write(path, newline="") as f:
        f.write("frame,blade,radius_m,chord_deg\n")
        for i, fr in enumerate(frames):
            for b in range(result.n_blades):
                for j, r in enumerate(result.stations):
                    f.write(f"{int(fr)},{b + 1},{r:.4f},{_num(result.chord_deg[i, b, j])}\n")


def write_peaks_csv(path, peaks) -> None:
    ok = [p for p in peaks if p is not None]
    rel = blade_phases([p for p in peaks if p is not None]) if ok else None
    with atomic_write(path, newline="") as f:
        f.write("blade,order,frequency_hz,amplitude_deg,phase_deg,phase_vs_blade1_deg\n")
        k = 0
        for b, pb in enumerate(peaks):
            if pb is None:
                continue
            for j, p in enumerate(pb):
                f.write(f"{b + 1},{p.order},{p.frequency:.6f},{p.amplitude:.6f},"
                        f"{p.phase_deg:.3f},{rel[k, j]:.3f}\n")
            k += 1


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_flap(path, result: RotorAngles) -> None:
    """Fig. 8: flap angle of every blade over time."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    for b in range(result.n_blades):
        ax.plot(result.time, result.flap_deg[:, b], lw=0.8, label=f"blade {b + 1}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("flap angle (deg)")
    ax.set_title("Flap angle per blade (gaps left blank)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_spectrum(path, result: RotorAngles, rate: float, peaks) -> None:
    """Fig. 9: amplitude spectrum of every blade's flap angle with the harmonics marked."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    top = 0.0
    for b in range(result.n_blades):
        x = result.flap_deg[:, b]
        if np.isfinite(x).sum() < 8:
            continue
        f, a = amplitude_spectrum(x, rate)
        keep = f <= 6.5 * max(result.rotation_hz, 1e-9)
        ax.plot(f[keep], a[keep], lw=0.9, label=f"blade {b + 1}")
        top = max(top, float(a[keep][1:].max(initial=0)))
    for p in next((pb for pb in peaks if pb is not None), []) or []:
        ax.axvline(p.order * result.rotation_hz, color="0.6", lw=0.6, ls="--")
        ax.text(p.order * result.rotation_hz, top * 1.02, f"{p.order}P", ha="center",
                fontsize=8)
    n_rot = result.rotation_hz * result.time[-1] if len(result.time) else 0
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("amplitude (deg)")
    ax.set_title(f"Flap angle spectrum over {n_rot:.1f} rotations "
                 f"(rotor {result.rotation_hz:.4f} Hz)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(out_dir, result: RotorAngles, frames, rate: float, *, peaks=None,
                 calibration=None, source: str = "", plots: bool = True) -> dict:
    """Write every file of the module docstring to ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    peaks = flap_peaks(result, rate) if peaks is None else peaks
    paths = {k: out / n for k, n in (("angles", "angles.csv"), ("stations", "stations.csv"),
                                     ("peaks", "peaks.csv"), ("report", "report.md"))}
    write_angles_csv(paths["angles"], result, frames)
    write_stations_csv(paths["stations"], result, frames)
    write_peaks_csv(paths["peaks"], peaks)
    if plots:
        paths["fig8"], paths["fig9"] = out / "fig8_flap.png", out / "fig9_spectrum.png"
        plot_flap(paths["fig8"], result)
        plot_spectrum(paths["fig9"], result, rate, peaks)
    B = result.n_blades
    lines = [f"# Rotor analysis{f' of {source}' if source else ''}", "",
             f"- frames: {len(frames)} at {rate:g} Hz ({result.time[-1]:.2f} s, "
             f"{result.rotation_hz * result.time[-1]:.2f} rotations)",
             f"- rotor speed: {result.rotation_hz:.5f} Hz ({60 * result.rotation_hz:.2f} rpm)",
             "- blade positions relative to blade 1: " + ", ".join(
                 f"{x:.2f}°" for x in result.blade_offset_deg),
             f"- nacelle (tower top) motion: RMS "
             f"{np.sqrt(np.mean(np.sum(result.nacelle_displacement ** 2, 1))) * 1e3:.2f} mm", "",
             "| blade | flap mean (deg) | flap std (deg) | flap gaps | lead-lag std (deg) | "
             "torsion mean (deg) | torsion gaps |", "|---|---|---|---|---|---|---|"]
    for b in range(B):
        fl, ll, to = result.flap_deg[:, b], result.lead_lag_deg[:, b], result.torsion_deg[:, b]

        def stat(x, fn):
            return f"{fn(x[np.isfinite(x)]):.4f}" if np.isfinite(x).any() else "–"

        lines.append(f"| {b + 1} | {stat(fl, np.mean)} | {stat(fl, np.std)} | "
                     f"{np.mean(~np.isfinite(fl)):.1%} | {stat(ll, np.std)} | "
                     f"{stat(to, np.mean)} | {np.mean(~np.isfinite(to)):.1%} |")
    lines += ["", "## Flap harmonics", "", "| blade | order | frequency (Hz) | amplitude (deg) |"
              " phase (deg) | phase vs blade 1 (deg) |", "|---|---|---|---|---|---|"]
    ok = [p for p in peaks if p is not None]
    rel = blade_phases(ok) if ok else None
    k = 0
    for b, pb in enumerate(peaks):
        if pb is None:
            lines.append(f"| {b + 1} | – | too many gaps or too short (see the notes) | | | |")
            continue
        for j, p in enumerate(pb):
            lines.append(f"| {b + 1} | {p.order}P | {p.frequency:.4f} | {p.amplitude:.4f} | "
                         f"{p.phase_deg:.1f} | {rel[k, j]:.1f} |")
        k += 1
    if calibration is not None:
        md = calibration.metadata
        lines += ["", "## Calibration", "", f"- method: {md.get('method', '?')}"]
        if "length_rms_mm" in md:
            lines.append(f"- rod length RMS {md['length_rms_mm']:.3f} mm"
                         + (f", 1 : {md['one_in']:,.0f} of the field of view" if "one_in" in md
                            else ""))
        lines.append("- calibrated volume: " + (
            f"{np.round(md['calibrated_volume']['min'], 2).tolist()} – "
            f"{np.round(md['calibrated_volume']['max'], 2).tolist()} m"
            if "calibrated_volume" in md else "not recorded (the rotor was not checked "
            "against it)"))
    lines += ["", "## Notes", ""] + [f"- {n}" for n in result.notes or ["none"]]
    if plots:
        lines += ["", "![flap angles](fig8_flap.png)", "", "![flap spectrum](fig9_spectrum.png)"]
    with atomic_write(paths["report"]) as f:
        f.write("\n".join(lines) + "\n")
    return paths
