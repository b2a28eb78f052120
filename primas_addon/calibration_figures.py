"""The scene's current calibration and the quality figures the Calibration panel shows.

The current calibration is a file (``scene.primas_calibration.calibration_file``) with its
quality figures stored beside it as JSON (``.quality``), so that drawing the panel never
reads a file. Both the Calibration panel (after a calibration) and the Cameras panel (after
an import) set it; this module imports neither of them. No bpy import: the functions take
the scene.
"""

import json

__all__ = ["quality_figures", "quality_lines", "set_current_calibration", "current_figures"]


def quality_figures(camera_set) -> dict:
    """The quality figures of ``camera_set.metadata`` the panel shows (JSON-storable).

    Returns
    -------
    dict
        ``method``, ``created``, ``reference`` (str), ``cameras`` (per camera ``name``,
        ``rms_px`` [x, y] px, ``observations``, ``coverage`` 0..1, None where absent),
        ``rejected`` (count or None), ``warnings`` (list of str) and, where the calibration
        has them, ``length_rms_mm``, ``length_bias_mm`` (mm) and ``one_in``.
    """
    md = camera_set.metadata

    def per_camera(key, name):
        return md.get(key, {}).get(name)

    figures = {
        "method": str(md.get("method", "unknown")),
        "created": str(md.get("created", "")),
        "reference": str(md.get("reference", "")),
        "cameras": [{"name": n, "rms_px": per_camera("reprojection_rms_px", n),
                     "observations": per_camera("observations", n),
                     "coverage": per_camera("coverage", n)} for n in camera_set.names],
        "rejected": md.get("rejected"),
        "warnings": [str(w) for w in md.get("warnings", [])],
    }
    for key in ("length_rms_mm", "length_bias_mm", "one_in"):
        if key in md:
            figures[key] = float(md[key])
    return figures


def quality_lines(figures: dict) -> list[tuple[str, str]]:
    """The panel's lines ``(text, icon)`` for :func:`quality_figures`."""
    if not figures:
        return []
    lines = [(f"method {figures['method']}", "INFO")]
    if figures.get("reference"):
        lines.append((f"world: {figures['reference']}", "ORIENTATION_GLOBAL"))
    for cam in figures["cameras"]:
        rms, n, cov = cam["rms_px"], cam["observations"], cam["coverage"]
        text = cam["name"]
        text += f": rms {rms[0]:.3f}, {rms[1]:.3f} px" if rms else ": no reprojection figures"
        if n is not None:
            text += f", {n} obs"
        if cov is not None:
            text += f", coverage {cov:.0%}"
        lines.append((text, "CAMERA_DATA"))
    if "length_rms_mm" in figures:
        text = (f"length error rms {figures['length_rms_mm']:.3f} mm, bias "
                f"{figures['length_bias_mm']:+.3f} mm")
        lines.append((text, "DRIVER_DISTANCE"))
    if "one_in" in figures:
        lines.append((f"differential accuracy 1 : {figures['one_in']:,.0f}", "CHECKMARK"))
    if figures.get("rejected") is not None:
        lines.append((f"rejected observations: {figures['rejected']}", "X"))
    lines += [(w, "ERROR") for w in figures["warnings"]]
    return lines


def set_current_calibration(scene, path, camera_set) -> None:
    """Make ``path`` the scene's current calibration, with the figures of ``camera_set``."""
    props = scene.primas_calibration
    props.calibration_file = str(path)
    props.quality = json.dumps(dict(quality_figures(camera_set), file=str(path)))


def current_figures(scene) -> dict:
    """The stored quality figures of the scene's current calibration ({} when none)."""
    text = scene.primas_calibration.quality
    return json.loads(text) if text else {}
