"""Rotor analysis of 20 rotations (rendering excluded): seconds against the issue's 2-minute
budget, and the accuracy figures beside their targets.

The recording: the default rotor (:class:`core.rotor.model.RotorModel`: 10 m, two different
blades, 1 Hz) for 20 rotations at 50 Hz (1000 frames, 26 markers), projected through the 4
simulated cameras (30–60 m) with 0.04 px centre noise; the cameras calibrated with a 4 m
rod carried through the rotor disk (600 poses). Measured: the stick calibration, the
reconstruction of every frame (:func:`core.rotor.cameras.reconstruct_observations`), the
analysis (:func:`core.rotor.analysis.analyze_rotor`) and the spectra with the harmonic
peaks; the whole of it against the 120 s budget. Baseline for the reconstruction, in the
same run: the same frames triangulated with the markers' true identities
(:func:`core.reconstruct.triangulation.triangulate`, no matching) — the floor for any matcher.

Usage: ``.venv/bin/python benchmarks/bench_rotor.py [--sigma PX]`` (or ``run_all.py rotor``).

The image path (``--render DIR``, :func:`render_main`): two full rotations of
``assets/scenes/rotor.toml`` (100 frames at 50 Hz, 4 cameras, 1280 × 1024, 16 samples,
markers of 2–4 px radius) rendered through headless Blender by ``primas render`` (skipped
when ``DIR/render.json`` exists), then measured: the centre noise on the renders against
their exact image centres (:func:`core.synth.image_truth.rendered_centre_errors`), a stick
calibration from a rod carried through the rotor disk — projected through the rendered
cameras with that measured noise (the rod itself is not rendered) — and its 1 : N of the
diameter, then ``primas rotor DIR --calibration STICK.toml --out DIR/analysis`` (the same
function, :func:`core.rotor.pipeline.rotor_analysis`): the reconstructed rotor markers against
``markers.csv`` and the flap angle per blade against the scene's truth. The same analysis
with the true cameras is the baseline (calibration error excluded).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from core.reconstruct.triangulation import triangulate
from core.rotor.analysis import analyze_rotor, layout_from_model
from core.rotor.cameras import calibrate_rotor_cameras, reconstruct_observations
from core.rotor.model import RotorModel, simulate
from core.rotor.report import flap_peaks
from core.rotor.spectrum import harmonic_peaks
from core.synth.rotor import calibration_accuracy, observe_markers, rod_recording, rotor_cameras

RATE = 50.0
ROTATIONS = 20
SIGMA = 0.04
BUDGET_S = 120.0


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def main(sigma_px: float = SIGMA) -> list[dict]:
    """The table's rows; ``sigma_px`` the centre noise (e.g. as measured on renders)."""
    model = RotorModel()
    cams = rotor_cameras(model)
    rod = observe_markers(cams, rod_recording(model, 600, seed=1), sigma_px=sigma_px, seed=2)
    t_cal, (cal, _) = _timed(lambda: calibrate_rotor_cameras(
        list(cams), rod.frame, rod.camera, rod.xy, surveyed=cams[0]))
    n = int(ROTATIONS * RATE / model.rate_hz)
    truth = simulate(model, n, rate=RATE)
    obs = observe_markers(cams, truth, sigma_px=sigma_px, seed=3)
    t_rec, points = _timed(lambda: reconstruct_observations(cal, obs.frame, obs.camera,
                                                            obs.xy, n_frames=n))
    M = truth.markers.shape[1]
    t_base, _ = _timed(lambda: triangulate(list(cal), obs.camera, obs.frame * M + obs.marker,
                                           obs.xy, n * M))
    xyz = [p.xyz for p in points]
    t_ana, result = _timed(lambda: analyze_rotor(
        xyz, RATE, layout_from_model(model),
        calibrated_volume=cal.metadata["calibrated_volume"]))
    t_spec, peaks = _timed(lambda: flap_peaks(result, RATE, (1, 2, 3)))
    total = t_cal + t_rec + t_ana + t_spec
    flap_rms = np.sqrt(np.nanmean((result.flap_deg - truth.flap_deg) ** 2, axis=0))
    acc = calibration_accuracy(cal, cams, model)
    err = np.concatenate([cKDTree(truth.markers[f]).query(p)[0] for f, p in enumerate(xyz)])
    amp_err = max(abs(p.amplitude / amp - 1) for b, spec in enumerate(model.blades)
                  for (_, amp, _), p in zip(spec.flap, peaks[b], strict=True))
    freq_err = max(abs(p.frequency / (k * model.rate_hz) - 1) for b, spec in enumerate(model.blades)
                   for (k, _, _), p in zip(spec.flap, peaks[b], strict=True))
    # the blades' phase shift at 1P (blade 2 against blade 1), wrapped to (-180, 180]
    shift = (peaks[1][0].phase_deg - peaks[0][0].phase_deg + 180.0) % 360.0 - 180.0
    true_peaks = [harmonic_peaks(truth.flap_deg[:, b], RATE, model.rate_hz, orders=(1,))
                  for b in range(truth.flap_deg.shape[1])]
    true_shift = (true_peaks[1][0].phase_deg - true_peaks[0][0].phase_deg + 180.0) % 360.0 - 180.0
    stage = f"rotor {ROTATIONS} rotations, {sigma_px:g} px"
    return [
        dict(stage=stage, figure="stick calibration s", value=t_cal, baseline=BUDGET_S,
             ratio=t_cal / BUDGET_S, unit="s (budget: 120 s for everything)"),
        dict(stage=stage, figure="reconstruction ms/frame", value=1e3 * t_rec / n,
             baseline=1e3 * t_base / n, ratio=t_rec / t_base,
             unit="ms/frame (baseline: identified triangulation, no matching)"),
        dict(stage=stage, figure="analysis + spectra s", value=t_ana + t_spec,
             baseline=BUDGET_S, ratio=(t_ana + t_spec) / BUDGET_S, unit="s (budget: 120 s)"),
        dict(stage=stage, figure="total s", value=total, baseline=BUDGET_S,
             ratio=total / BUDGET_S, unit="s (budget: 120 s)"),
        dict(stage=stage, figure="calibration 1 : N of diameter (points)",
             value=acc["point_one_in"], baseline=20_000.0,
             ratio=acc["point_one_in"] / 20_000, unit="N (target: > 20 000)"),
        dict(stage=stage, figure="rotor marker RMS error", value=1e3 * float(np.sqrt(np.mean(
             err ** 2))), baseline=1.5, ratio=1e3 * float(np.sqrt(np.mean(err ** 2))) / 1.5,
             unit="mm (target: 1.5; the paper: 3.5)"),
        dict(stage=stage, figure="worst flap RMS error", value=float(flap_rms.max()),
             baseline=0.05, ratio=float(flap_rms.max()) / 0.05, unit="deg (target: 0.05)"),
        dict(stage=stage, figure="worst peak amplitude error", value=100 * amp_err,
             baseline=5.0, ratio=100 * amp_err / 5.0, unit="% (target: 5)"),
        dict(stage=stage, figure="worst peak frequency error", value=100 * freq_err,
             baseline=1.0, ratio=100 * freq_err, unit="% (target: 1)"),
        dict(stage=stage, figure="blade 2 vs blade 1 phase at 1P", value=shift,
             baseline=true_shift, ratio=None, unit="deg (baseline: the same from the true flap angles)"),
    ]


SCENE = Path(__file__).resolve().parents[1] / "assets" / "scenes" / "rotor.toml"


def _render(folder: Path, samples) -> float:
    """``primas render`` of the rotor scene into ``folder`` (unless already complete)."""
    if (folder / "render.json").exists():
        return float("nan")
    cmd = [sys.executable, "-m", "core.cli", "render", str(SCENE), "--out", str(folder), "--quiet"]
    if samples:
        cmd += ["--samples", str(samples)]
    t = time.perf_counter()
    subprocess.run(cmd, cwd=SCENE.parents[2], check=True)
    return time.perf_counter() - t


def _marker_errors(points, folder: Path, frames):
    """Distances (m) of each reconstructed point to the nearest true marker of its frame,
    and the fraction of true markers with a point within 2 cm."""
    from core.synth.scene import read_markers_csv

    truth = read_markers_csv(folder / "markers.csv")
    d, found, total = [], 0, 0
    for f, p in zip(frames, points, strict=True):
        X = truth[int(f)][1]
        if len(p):
            d.append(cKDTree(X).query(p)[0])
            found += int(np.sum(cKDTree(p).query(X)[0] < 0.02))
        total += len(X)
    return np.concatenate(d), found / total


def _amplitude_error(model, peaks) -> float:
    """Largest relative error of the prescribed flap harmonics' amplitudes (nan: none)."""
    errs = [abs(p.amplitude / amp - 1) for spec, pb in zip(model.blades, peaks, strict=True)
            if pb is not None for (k, amp, _) in spec.flap for p in pb if p.order == k]
    return max(errs) if errs else float("nan")


def render_main(folder, *, samples=None) -> list[dict]:
    """The image-path rows (see the module docstring) for the rendered folder ``folder``."""
    from core.formats.calibration_toml import load_calibration, save_calibration
    from core.rotor.pipeline import rotor_analysis
    from core.rotor.scene import read_rotor_scene
    from core.synth.image_truth import rendered_centre_errors

    folder = Path(folder)
    t_render = _render(folder, samples)
    info = json.loads((folder / "render.json").read_text())
    truth_cams = load_calibration(folder / "calibration.toml")
    model, rate, start, _ = read_rotor_scene(folder / "scene.toml")
    err, missed = rendered_centre_errors(folder)
    noise = float(np.sqrt(np.mean(err ** 2)))  # per axis
    rod = observe_markers(truth_cams, rod_recording(model, 600, seed=1), sigma_px=noise, seed=2)
    cal, _ = calibrate_rotor_cameras(list(truth_cams), rod.frame, rod.camera, rod.xy,
                                     surveyed=truth_cams[0])
    save_calibration(folder / "stick_calibration.toml", cal)
    acc = calibration_accuracy(cal, truth_cams, model)
    frames = np.asarray(info["frames"])
    flap_truth = simulate(model, int(frames.max() - start + 1), rate=rate).flap_deg[frames - start]
    rows, stage = [], (f"rotor renders: {len(frames)} frames ({len(frames) * model.rate_hz / rate:g}"
                       f" rotations) x {len(info['cameras'])} cameras, {info['samples']} spp")
    figures = {}
    for name, calib in (("stick", folder / "stick_calibration.toml"),
                        ("true cameras", folder / "calibration.toml")):
        t, run = _timed(lambda c=calib, n=name: rotor_analysis(
            folder, folder / f"analysis_{n.split()[0]}", calibration=c))
        d, found = _marker_errors(run.points, folder, run.frames)
        near = d[d < 0.05]
        flap = np.sqrt(np.nanmean((run.result.flap_deg - flap_truth) ** 2, axis=0))
        figures[name] = dict(t=t, rms=1e3 * float(np.sqrt(np.mean(near ** 2))), found=found,
                             stray=int(np.sum(d >= 0.05)), flap=flap,
                             gaps=float(np.mean(~np.isfinite(run.result.flap_deg))),
                             amp=_amplitude_error(model, run.peaks))
    s, b = figures["stick"], figures["true cameras"]
    rows += [
        dict(stage=stage, figure="render s per image", value=info["seconds_per_image"],
             baseline=float("nan") if np.isnan(t_render) else t_render / (
                 len(frames) * len(info["cameras"])), ratio=float("nan"),
             unit="s (baseline: wall time per image incl. Blender start; nan: reused)"),
        dict(stage=stage, figure="centre noise on renders (per axis)", value=noise,
             baseline=SIGMA, ratio=noise / SIGMA,
             unit=f"px over {len(err)} marker images, {missed} missed (baseline: the bench's 0.04)"),
        dict(stage=stage, figure="calibration 1 : N of diameter (points)",
             value=acc["point_one_in"], baseline=20_000.0, ratio=acc["point_one_in"] / 20_000,
             unit="N (target: > 20 000)"),
        dict(stage=stage, figure="primas rotor on the folder s", value=s["t"],
             baseline=b["t"], ratio=s["t"] / b["t"], unit="s (baseline: true cameras)"),
        dict(stage=stage, figure="rotor marker RMS error", value=s["rms"], baseline=b["rms"],
             ratio=s["rms"] / b["rms"], unit=f"mm (target 1.5; baseline: true cameras; "
             f"{s['found']:.1%} of markers found, {s['stray']} points > 5 cm off)"),
    ]
    rows.append(dict(stage=stage, figure="worst 1P-3P amplitude error (2 rotations)",
                     value=100 * s["amp"], baseline=100 * b["amp"], ratio=s["amp"] / b["amp"],
                     unit="% (target 5 over 20 rotations; baseline: true cameras)"))
    for k, (x, y) in enumerate(zip(s["flap"], b["flap"], strict=True)):
        rows.append(dict(stage=stage, figure=f"flap RMS error blade {k + 1}", value=float(x),
                         baseline=float(y), ratio=float(x / y),
                         unit=f"deg (target 0.05; baseline: true cameras; gaps {s['gaps']:.1%})"))
    return rows


if __name__ == "__main__":
    import argparse

    from run_all import format_table

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigma", type=float, default=SIGMA, help="centre noise (px)")
    parser.add_argument("--render", metavar="DIR", default=None,
                        help="the image path instead: render two rotations into DIR (unless "
                             "DIR/render.json exists) and measure them")
    parser.add_argument("--samples", type=int, default=None,
                        help="with --render: samples per pixel (default the scene's 16)")
    a = parser.parse_args()
    print(format_table(render_main(a.render, samples=a.samples) if a.render else main(a.sigma)))
