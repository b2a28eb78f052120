"""``primas rotor`` on each kind of input — a 2-D observations CSV, a C3D of 3-D markers and a
rendered-style image folder — against the model's truth, and its errors."""

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

from core.cli import main
from core.formats.calibration_toml import save_calibration
from core.formats.markers3d import write_markers
from core.formats.observations_csv import Observations2D, write_observations
from core.rotor.cameras import calibrated_volume
from core.rotor.model import RotorModel, simulate
from core.synth.rotor import observe_markers, rod_recording, rotor_cameras
from core.take import Take

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "assets" / "scenes" / "rotor.toml"
RATE = 50.0


@pytest.fixture(scope="module")
def rig():
    m = RotorModel()
    cams = rotor_cameras(m)
    cams = cams.replace(calibrated_volume=calibrated_volume(rod_recording(m, 400)))
    return m, cams


def _angles(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["frame", "time", "azimuth_deg", "blade", "flap_deg",
                             "lead_lag_deg", "torsion_deg"]
    B = max(int(r["blade"]) for r in rows)
    flap = np.array([float(r["flap_deg"]) if r["flap_deg"] else np.nan for r in rows])
    return rows, flap.reshape(-1, B)


def test_observations_csv(tmp_path, rig, capsys):
    m, cams = rig
    tr = simulate(m, 300, rate=RATE)
    obs = observe_markers(cams, tr, sigma_px=0.04, seed=1)
    csv_path = tmp_path / "rotor_2d.csv"
    o = obs.to_observations(identified=False)
    o = Observations2D(frame=o.frame + 100, camera=o.camera, xy=o.xy,  # numbers from 100
                       camera_names=o.camera_names)
    write_observations(csv_path, o)
    cal = tmp_path / "cal.toml"
    save_calibration(cal, cams)
    out = tmp_path / "out"
    assert main(["rotor", str(csv_path), "--calibration", str(cal), "--out", str(out),
                 "--rotor", str(SCENE)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("rotor ") and abs(float(printed.split()[1]) - 1.0) < 1e-3
    rows, flap = _angles(out / "angles.csv")
    assert rows[0]["frame"] == "100" and len(rows) == 600
    err = np.sqrt(np.nanmean((flap - tr.flap_deg) ** 2, axis=0))
    assert np.all(err < 0.05) and np.isfinite(flap).mean() > 0.99
    for name in ("stations.csv", "peaks.csv", "report.md", "fig8_flap.png", "fig9_spectrum.png"):
        assert (out / name).stat().st_size > 100
    report = (out / "report.md").read_text()
    assert "## Flap harmonics" in report and "calibrated volume: [" in report
    peaks = list(csv.DictReader(open(out / "peaks.csv")))
    one_p = [p for p in peaks if p["order"] == "1"]
    assert abs(float(one_p[1]["amplitude_deg"]) - 0.45) < 0.03
    assert abs(abs(float(one_p[1]["phase_vs_blade1_deg"])) - 180) < 5


def test_c3d_of_3d_markers(tmp_path, rig):
    m, _ = rig
    tr = simulate(m, 200, rate=RATE)
    path = tmp_path / "rotor.c3d"
    write_markers(path, Take(xyz=tr.markers, labels=tr.names, rate=RATE))
    out = tmp_path / "out"
    assert main(["rotor", str(path), "--out", str(out), "--no-plots"]) == 0
    _, flap = _angles(out / "angles.csv")
    np.testing.assert_allclose(flap, tr.flap_deg, atol=2e-3)
    assert not (out / "fig8_flap.png").exists()
    assert "no calibrated volume" in (out / "report.md").read_text()


def test_image_folder(tmp_path, rig):
    """A folder laid out like ``primas render``'s, its images drawn as exact disks."""
    import cv2

    from core.synth.disks import render_disks

    m, cams = rig
    n = 30
    tr = simulate(m, n, rate=RATE)
    folder = tmp_path / "render"
    folder.mkdir()
    shutil.copy(SCENE, folder / "scene.toml")
    save_calibration(folder / "calibration.toml", cams)
    for cam in cams:
        (folder / cam.name).mkdir()
        for f in range(n):
            X = tr.markers[f]
            xy = cam.project(X)
            r = cam.K[0, 0] * m.marker_radius / np.linalg.norm(X - cam.center, axis=1)
            ok = cam.in_image(xy, margin=6)
            image = render_disks((cam.size[1], cam.size[0]), xy[ok], r[ok])
            cv2.imwrite(str(folder / cam.name / f"{f:06d}.png"), image)
    out = tmp_path / "out"
    assert main(["rotor", str(folder), "--calibration", str(folder / "calibration.toml"),
                 "--out", str(out), "--no-plots"]) == 0
    _, flap = _angles(out / "angles.csv")
    assert np.isfinite(flap).mean() > 0.9
    assert np.sqrt(np.nanmean((flap - tr.flap_deg) ** 2)) < 0.2
    # 0.6 rotations: no harmonics rather than meaningless ones
    assert "no flap harmonics: the series spans 0.60 rotations" in (out / "report.md").read_text()
    assert (out / "peaks.csv").read_text().count("\n") == 1


def test_errors(tmp_path, rig, capsys):
    m, cams = rig
    obs = observe_markers(cams, simulate(m, 20), sigma_px=0.0)
    path = tmp_path / "o.csv"
    write_observations(path, obs.to_observations(identified=False))
    assert main(["rotor", str(path), "--out", str(tmp_path / "x")]) == 1
    assert "needs --calibration" in capsys.readouterr().err
    cal = tmp_path / "cal.toml"
    save_calibration(cal, cams.replace(cameras=[c.replace(name=f"other{i}")
                                                for i, c in enumerate(cams)]))
    assert main(["rotor", str(path), "--calibration", str(cal), "--out", str(tmp_path)]) == 1
    assert "that the calibration does not" in capsys.readouterr().err
    bad = tmp_path / "x.txt"
    bad.write_text("nothing")
    assert main(["rotor", str(bad), "--out", str(tmp_path)]) == 1
    assert "INPUT must be" in capsys.readouterr().err
    assert main(["rotor", str(tmp_path / "missing.c3d"), "--out", str(tmp_path)]) == 1
    assert main(["rotor", str(path), "--calibration", str(cal), "--out", str(tmp_path),
                 "--up", "0,0"]) == 1
    assert "--up must be three numbers" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.blender
def test_rendered_rotor(tmp_path):
    """The image path: ``primas render`` of the rotor scene (5 frames, 4 cameras, Cycles),
    then ``primas rotor`` on the folder, against the scene's truth. The two-rotation run
    (100 frames) is ``benchmarks/bench_rotor.py --render DIR`` (docs/rotor.md)."""
    import subprocess
    import sys

    from core.rotor.scene import read_rotor_scene
    from core.synth.image_truth import rendered_centre_errors

    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "core.cli", "render", str(SCENE), "--out", str(out),
           "--frames", "0:5", "--quiet"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr
    err, missed = rendered_centre_errors(out)
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    print(f"rotor renders: centre RMS per axis {rms} px over {len(err)} images, {missed} missed")
    assert np.all(rms < 0.05) and missed == 0
    assert main(["rotor", str(out), "--calibration", str(out / "calibration.toml"),
                 "--out", str(tmp_path / "a"), "--no-plots"]) == 0
    model, rate, _, _ = read_rotor_scene(out / "scene.toml")
    truth = simulate(model, 5, rate=rate)
    _, flap = _angles(tmp_path / "a" / "angles.csv")
    print("rendered flap error per blade (deg):", np.sqrt(np.mean((flap - truth.flap_deg) ** 2, 0)))
    assert np.all(np.isfinite(flap))
    assert np.all(np.sqrt(np.mean((flap - truth.flap_deg) ** 2, axis=0)) < 0.05)
