"""The rotor pipeline: a recording in, the rotor's angles and their report out.

The recording is one of

* a rendered scene folder (``primas render`` of a scene with a ``rotor`` object): the marker
  centres are detected in ``CAMERA/NNNNNN.png`` for every camera of the calibration; the
  rotor and the frame rate come from the folder's ``scene.toml``;
* a 2-D observations CSV (``frame,camera,x,y``; camera names as in the calibration);
* a C3D or TRC of 3-D markers, any labels (a ``.csv`` is always taken as 2-D observations).

2-D input is reconstructed frame by frame (:func:`core.reconstruct.reconstruct_frame`); the
3-D points go to :func:`core.rotor.analysis.analyze_rotor`, checked against the calibration's
``calibrated_volume`` when it has one. Writes ``angles.csv``
(``frame,time,azimuth_deg,blade,flap_deg,lead_lag_deg,torsion_deg``), ``stations.csv``,
``peaks.csv``, ``report.md`` and the plots of the paper's figs. 8 and 9
(:mod:`core.rotor.report`). ``primas rotor`` and the Rotor panel both call
:func:`rotor_analysis`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..formats.files import ASSETS

__all__ = ["DEFAULT_ROTOR", "RotorRun", "parse_orders", "parse_up", "rotor_analysis"]

DEFAULT_ROTOR = ASSETS / "scenes" / "rotor.toml"
"""The rotor of ``primas rotor`` when neither the folder nor ``--rotor`` gives one."""


def _frames_from_images(folder: Path, cameras, method: str):
    from ..detect.image import read_image
    from ..detect.processor import detect_markers

    names = cameras.names
    files = {c: sorted((folder / c).glob("*.png")) for c in names}
    missing = [c for c in names if not files[c]]
    if missing:
        raise InputError(f"{folder} has no images for camera(s) {', '.join(missing)} of the "
                         f"calibration; expected {folder}/{missing[0]}/NNNNNN.png")
    numbers = sorted({int(p.stem) for c in names for p in files[c] if p.stem.isdigit()})
    frame, camera, xy = [], [], []
    for ci, c in enumerate(names):
        for p in files[c]:
            if not p.stem.isdigit():
                continue
            found = detect_markers(read_image(p), method=method)
            frame.append(np.full(len(found.xy), int(p.stem)))
            camera.append(np.full(len(found.xy), ci))
            xy.append(found.xy)
    return np.array(numbers), np.concatenate(frame), np.concatenate(camera), np.vstack(xy)


def _observations(path: Path, cameras):
    from ..formats.observations_csv import read_observations

    obs = read_observations(path)
    unknown = [c for c in obs.camera_names if c not in cameras.names]
    if unknown:
        raise InputError(f"{path.name} has camera(s) {', '.join(unknown)} that the calibration "
                         f"does not ({', '.join(cameras.names)}); use the calibration of this "
                         "recording")
    index = np.array([cameras.index(c) for c in obs.camera_names])
    numbers = np.arange(int(obs.frame.min()), int(obs.frame.max()) + 1)
    return numbers, obs.frame, index[obs.camera], obs.xy


@dataclass
class RotorRun:
    """The outcome of :func:`rotor_analysis`: the angles, the input's frame numbers and
    rate, the flap peaks per blade (None: too short), the written files, the notes and the
    3-D points analysed (one ``(N_f, 3)`` array per frame)."""

    result: object
    frames: np.ndarray
    rate: float
    peaks: list
    paths: dict
    notes: list = field(default_factory=list)
    points: list = field(default_factory=list)

    def mean_flap_deg(self) -> list:
        """Mean flap angle per blade (NaN for a blade never seen)."""
        return [float(np.mean(x[np.isfinite(x)])) if np.isfinite(x).any() else float("nan")
                for x in self.result.flap_deg.T]

    def summary(self) -> str:
        return (f"rotor {self.result.rotation_hz:.4f} Hz over {len(self.frames)} frames; mean "
                "flap " + ", ".join(f"blade {b + 1} {f:.3f}°"
                                   for b, f in enumerate(self.mean_flap_deg())))


def parse_orders(text: str) -> tuple:
    """Harmonic orders from ``"1,2,3"``."""
    try:
        return tuple(int(k) for k in str(text).split(","))
    except ValueError:
        raise InputError(f"--orders must be comma-separated integers; got {text!r}") from None


def parse_up(text) -> np.ndarray:
    """The unit up direction from ``"X,Y,Z"`` (or three numbers)."""
    try:
        up = np.array([float(v) for v in (text.split(",") if isinstance(text, str) else text)])
    except (TypeError, ValueError):
        up = np.zeros(0)
    if up.shape != (3,) or not np.linalg.norm(up) > 0:
        raise InputError(f"--up must be three numbers X,Y,Z, not all zero; got {text!r}")
    return up / np.linalg.norm(up)


def rotor_analysis(input_path, out, *, calibration=None, rotor=None, rate=None,
                   method: str = "weighted", orders=(1, 2, 3, 4), up=(0.0, 0.0, 1.0),
                   plots: bool = True, log=None) -> RotorRun:
    """What ``primas rotor`` does (see the module docstring), for the command and the panel.

    Parameters
    ----------
    input_path : path
        Rendered scene folder, 2-D observations ``.csv``, or ``.c3d``/``.trc`` of 3-D markers.
    out : path
        Output folder (created).
    calibration : path, optional
        Calibration TOML (required for 2-D input).
    rotor : path, optional
        Scene file with the rotor object; default the folder's ``scene.toml``, else
        :data:`DEFAULT_ROTOR`.
    rate : float, optional
        Frames per second (default the C3D's, else the scene's).
    method : str
        Centre estimator for rendered images.
    orders : sequence of int
        Harmonics to mark.
    up : (3,) array_like
        The world's up direction (the azimuth's zero).
    plots : bool
        Write the figures.
    log : callable, optional
        ``log(text)`` for progress lines.

    Raises
    ------
    core.errors.PrimasError
        Unreadable or unsuitable input; nothing is written then.
    """
    from ..formats.calibration_toml import load_calibration
    from .analysis import analyze_rotor, layout_from_model
    from .cameras import reconstruct_observations
    from .report import flap_peaks, write_report
    from .scene import read_rotor_scene

    src = Path(input_path)
    if not str(input_path).strip() or not src.exists():
        raise InputError(f"input {src} does not exist; give a rendered scene folder, a 2-D "
                         "observations CSV or a C3D of 3-D markers")
    kind = "folder" if src.is_dir() else src.suffix.lower()
    if kind not in ("folder", ".csv", ".c3d", ".trc"):
        raise InputError(f"cannot read {src.name}: INPUT must be a rendered scene folder, a 2-D "
                         "observations .csv, or a .c3d/.trc of 3-D markers")
    rotor_file = Path(rotor) if rotor else (
        src / "scene.toml" if kind == "folder" else DEFAULT_ROTOR)
    model, scene_rate, _, _ = read_rotor_scene(rotor_file)
    cameras = load_calibration(calibration) if calibration else None
    if cameras is None and kind in ("folder", ".csv"):
        raise InputError("2-D input needs --calibration CAL.toml (the cameras that recorded it)")
    up = parse_up(up)
    if kind in (".c3d", ".trc"):
        from ..formats.markers3d import read_markers
        from ..take import up_axis_rotation

        take = read_markers(src)
        Rz = up_axis_rotation(take.metadata)
        pts = [x[np.all(np.isfinite(x), axis=1)] @ Rz.T for x in take.xyz]
        numbers = take.frame_numbers()
        rate = rate or take.rate
    else:
        numbers, frame, camera, xy = (_frames_from_images(src, cameras, method)
                                      if kind == "folder" else _observations(src, cameras))
        rate = rate or scene_rate
        if log is not None:
            log(f"reconstructing {len(numbers)} frames of {len(cameras)} cameras ...")
        rec = reconstruct_observations(cameras, frame - numbers[0], camera, xy,
                                       n_frames=len(numbers))
        pts = [p.xyz for p in rec]
    volume = cameras.metadata.get("calibrated_volume") if cameras is not None else None
    result = analyze_rotor(pts, rate, layout_from_model(model), up=up,
                           calibrated_volume=volume, diameter=model.diameter)
    if volume is None:
        result.notes.append("the calibration records no calibrated volume: the rotor was not "
                            "checked to lie inside it")
    peaks = flap_peaks(result, rate, tuple(orders))
    paths = write_report(out, result, numbers, rate, peaks=peaks, calibration=cameras,
                         source=src.name, plots=plots)
    return RotorRun(result, np.asarray(numbers), float(rate), peaks, paths, list(result.notes),
                    pts)
