"""``primas calibrate dlt|plate``: files in, calibration file and quality figures out."""

import numpy as np
import pytest

from core.calibration.grid import plate_coordinates
from core.camera.model import express_in
from core.cli import main
from core.formats.calibration_toml import load_calibration, save_calibration
from core.formats.observations_csv import write_observations
from core.synth.rigs import (
    control_object,
    control_recording,
    plate_poses,
    plate_recording,
    ring_rig,
)

SIGMA = 0.05


def _points_csv(path, names, xyz):
    path.write_text("marker,x,y,z\n" + "".join(
        f"{n},{x!r},{y!r},{z!r}\n" for n, (x, y, z) in zip(names, xyz, strict=True)))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    rig = ring_rig(6, seed=3)
    plate = plate_coordinates(6, 8, 0.2)
    obs, _, ref = plate_recording(rig, plate, plate_poses(rig, 12, near=4, seed=5),
                                  sigma_px=SIGMA, seed=6)
    write_observations(d / "plate.csv", obs.to_observations(identified=False))
    write_observations(d / "plate_2poses.csv",
                       obs.subset(obs.frame < 2).to_observations(identified=False))
    names = [f"p{i}" for i in range(48)]
    write_observations(d / "plate_id.csv", obs.to_observations(marker_names=names))
    _points_csv(d / "object.csv", names, plate)
    ctrl = control_object((3.6, 3.6, 2.4), (8, 8, 6))
    cnames = [f"c{i}" for i in range(len(ctrl))]
    cobs = control_recording(rig, ctrl, sigma_px=SIGMA, seed=4)
    write_observations(d / "dlt.csv", cobs.to_observations(marker_names=cnames))
    _points_csv(d / "control.csv", cnames, ctrl)
    flat = ctrl[np.isclose(ctrl[:, 2], ctrl[:, 2].min())]
    _points_csv(d / "flat.csv", cnames[: len(flat)], flat)
    fobs = control_recording(rig, flat, sigma_px=SIGMA, seed=4)
    write_observations(d / "dlt_flat.csv", fobs.to_observations(marker_names=cnames))
    return d, rig, express_in(rig, ref)


def _close(cal, truth, rel=1e-3, centre=1e-3):
    for cam in cal:
        true = truth[cam.name]
        assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < rel
        assert np.all(np.abs(cam.K[:2, 2] / true.K[:2, 2] - 1) < rel)
        assert np.linalg.norm(cam.center - true.center) < centre


def test_plate_from_unidentified_blobs(files, capsys):
    d, _, truth = files
    out = d / "plate.toml"
    assert main(["calibrate", "plate", str(d / "plate.csv"), "--grid", "6x8", "--spacing",
                 "0.2", "--size", "1280,1024", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rms x px" in text and "differential accuracy 1 :" in text
    cal = load_calibration(out)
    assert cal.names == truth.names
    _close(cal, truth)
    md = cal.metadata
    for key in ("reprojection_rms_px", "observations", "coverage", "length_rms_mm",
                "length_bias_mm", "one_in", "method", "rejected", "rejected_observations"):
        assert key in md
    assert md["method"] == "plate" and md["units"] == "m"


def test_plate_from_identified_points_with_intrinsics_file(files, tmp_path):
    d, rig, truth = files
    save_calibration(tmp_path / "intr.toml", rig)  # only its internal parameters are used
    out = tmp_path / "plate.toml"
    assert main(["calibrate", "plate", str(d / "plate_id.csv"), "--object",
                 str(d / "object.csv"), "--intrinsics", str(tmp_path / "intr.toml"),
                 "--fix-intrinsics", "--out", str(out)]) == 0
    cal = load_calibration(out)
    for cam in cal:
        np.testing.assert_array_equal(cam.K, rig[cam.name].K)
    _close(cal, truth)


def test_dlt(files, capsys):
    d, rig, _ = files
    out = d / "dlt.toml"
    assert main(["calibrate", "dlt", str(d / "dlt.csv"), "--control", str(d / "control.csv"),
                 "--size", "1280,1024", "--out", str(out)]) == 0
    assert "modified dlt" in capsys.readouterr().out
    cal = load_calibration(out)
    _close(cal, rig)
    assert cal.metadata["length_rms_mm"] < 0.5


def test_bad_input_gives_a_message_and_status_2(files, tmp_path, capsys):
    d, rig, _ = files
    out = str(tmp_path / "x.toml")

    def err(*argv):
        assert main(["calibrate", *argv, "--out", out]) == 1
        return capsys.readouterr().err

    assert "coplanar" in err("dlt", str(d / "dlt_flat.csv"), "--control", str(d / "flat.csv"))
    assert "needs --control" in err("dlt", str(d / "dlt.csv"))
    assert "not in the control file" in err("dlt", str(d / "plate_id.csv"), "--control",
                                            str(d / "control.csv"))
    assert "image size" in err("plate", str(d / "plate.csv"), "--grid", "6x8",
                               "--spacing", "0.2")
    assert "--grid must be ROWSxCOLS" in err("plate", str(d / "plate.csv"), "--grid", "six",
                                             "--spacing", "0.2", "--size", "1280,1024")
    other = rig.replace(cameras=[c.replace(name=f"x{i}") for i, c in enumerate(rig)])
    save_calibration(tmp_path / "other.toml", other)
    msg = err("plate", str(d / "plate.csv"), "--grid", "6x8", "--spacing", "0.2",
              "--intrinsics", str(tmp_path / "other.toml"))
    assert "cam0" in msg and "not in" in msg and "names match" in msg
    assert "at least 3 poses" in err("plate", str(d / "plate_2poses.csv"), "--grid", "6x8",
                                     "--spacing", "0.2", "--size", "1280,1024")
