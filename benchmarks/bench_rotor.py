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
(:func:`core.calibration.report.triangulate`, no matching) — the floor for any matcher.

Usage: ``.venv/bin/python benchmarks/bench_rotor.py [--sigma PX]`` (or ``run_all.py rotor``).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from core.calibration.report import triangulate
from core.rotor.analysis import analyze_rotor, layout_from_model
from core.rotor.cameras import (
    calibrate_rotor_cameras,
    calibration_accuracy,
    observe_markers,
    reconstruct_observations,
    rod_recording,
    rotor_cameras,
)
from core.rotor.model import RotorModel, simulate
from core.rotor.report import flap_peaks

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
    ]


if __name__ == "__main__":
    import argparse

    from run_all import format_table

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigma", type=float, default=SIGMA, help="centre noise (px)")
    print(format_table(main(parser.parse_args().sigma)))
