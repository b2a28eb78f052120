"""``summary.json`` and ``report.html`` of ``primas demo``.

The summary holds the figures of issue 8 under fixed keys (:data:`SUMMARY_KEYS`) beside
the targets of the run's size (:data:`TARGETS`) and whether each was met. The report is
one self-contained HTML file: tables of the figures and matplotlib plots (PNG, embedded as
base64) — per-camera reprojection residuals, the calibration against the true cameras and
its 1 : N, the 3-D marker error over time, labelling per frame, bone angle errors, the time
per stage and the fig. 3 curves. matplotlib (Agg) is imported only when a report is written.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math

import numpy as np

from ..formats.files import atomic_write, read_bytes

__all__ = ["SUMMARY_KEYS", "TARGETS", "summary", "check_targets", "write_summary",
           "write_report"]

SUMMARY_KEYS = ("calibration_one_in", "marker_rms_mm", "labelled_fraction", "bone_error_deg",
                "bone_error_max_deg", "seconds")

TARGETS = {
    "full": {"calibration_one_in": (">", 10_000), "marker_rms_mm": ("<", 0.5),
             "labelled_fraction": (">=", 0.995), "bone_error_deg": ("<", 1.0),
             "bone_error_max_deg": ("<", 3.0), "seconds": ("<", 20 * 60)},
    "quick": {"calibration_one_in": (">", 3_000), "marker_rms_mm": ("<", 2.0),
              "labelled_fraction": (">=", 0.99), "bone_error_deg": ("<", 2.0),
              "seconds": ("<", 3 * 60)},
}
"""Issue 8's targets per run size: key → (comparison, value)."""

_OPS = {">": lambda a, b: a > b, "<": lambda a, b: a < b, ">=": lambda a, b: a >= b}


def summary(calibration: dict, markers: dict, bones: dict, seconds: float) -> dict:
    """The :data:`SUMMARY_KEYS` from the scores of :mod:`.stages`."""
    return {"calibration_one_in": calibration["one_in"],
            "marker_rms_mm": markers["marker_rms_mm"],
            "labelled_fraction": markers["labelled_fraction"],
            "bone_error_deg": bones["bone_error_deg"],
            "bone_error_max_deg": bones["bone_error_max_deg"],
            "seconds": float(seconds)}


def check_targets(values: dict, size: str) -> dict:
    """Key → ``{"value", "target", "met"}`` for the targets of ``size`` ("full"/"quick")."""
    out = {}
    for key, (op, goal) in TARGETS[size].items():
        v = values.get(key)
        met = v is not None and math.isfinite(v) and _OPS[op](v, goal)
        out[key] = {"value": v, "target": f"{op} {goal:g}", "met": bool(met)}
    return out


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_summary(path, values: dict, *, size: str, extra: dict | None = None) -> None:
    """``summary.json``: the :data:`SUMMARY_KEYS`, then ``size``, ``targets`` and ``extra``."""
    doc = {k: values[k] for k in SUMMARY_KEYS}
    doc.update(size=size, targets=check_targets(values, size), **(extra or {}))
    with atomic_write(path) as f:
        json.dump(_plain(doc), f, indent=1)


# --- the HTML report --------------------------------------------------------------------------


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return f'<img src="data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}">'


def _table(header, rows) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(v) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.4g}"
    return "–" if v is None else str(v)


def _residual_plot(plt, image_residuals, calibration):
    names = list(image_residuals)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    data = [np.asarray(image_residuals[n]) for n in names]
    axes[0].boxplot([d if len(d) else [np.nan] for d in data], showfliers=False)
    axes[0].set_xticks(range(1, len(names) + 1), names)
    axes[0].set_ylabel("reprojection error (px)")
    axes[0].set_title("performance: reconstructed markers")
    rms = [calibration["cameras"][n]["reprojection_rms_px"] or [np.nan, np.nan] for n in names]
    x = np.arange(len(names))
    axes[1].bar(x - 0.2, [r[0] for r in rms], 0.4, label="x")
    axes[1].bar(x + 0.2, [r[1] for r in rms], 0.4, label="y")
    axes[1].set_xticks(x, names)
    axes[1].set_ylabel("RMS (px)")
    axes[1].set_title("wand calibration residuals")
    axes[1].legend()
    return _png(fig)


def _time_plot(plt, series: dict, ylabel: str, title: str, rate: float):
    fig, ax = plt.subplots(figsize=(10, 3))
    for label, values in series.items():
        v = np.asarray(values, float)
        ax.plot(np.arange(len(v)) / rate, v, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if len(series) > 1:
        ax.legend()
    ax.grid(alpha=0.3)
    return _png(fig)


def _bar_plot(plt, values: dict, xlabel: str, title: str):
    names = [k for k, v in values.items() if v is not None]
    fig, ax = plt.subplots(figsize=(10, max(2.5, 0.22 * len(names) + 1)))
    ax.barh(names, [values[n] for n in names])
    ax.invert_yaxis()
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    ax.grid(axis="x", alpha=0.3)
    return _png(fig)


def write_report(path, *, values: dict, size: str, calibration: dict, markers: dict,
                 bones: dict, image_residuals: dict, stage_seconds: dict, rate: float,
                 fig3_png: str | None = None, notes=()) -> None:
    """``report.html``: the figures, their targets and the plots (see the module docstring).

    ``fig3_png`` is the path of the fig. 3 plot (:func:`core.demo.fig3.plot_fig3`), embedded
    when given.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    targets = check_targets(values, size)
    parts = [f"<h1>PRIMAS demo ({html.escape(size)})</h1>",
             "<p>Scores against the rendered scene's ground truth, in the L-frame's world "
             "(no alignment fitted on the scored take).</p>",
             _table(["figure", "value", "target", "met"],
                    [[k, values.get(k), targets.get(k, {}).get("target", ""),
                      ("yes" if targets[k]["met"] else "NO") if k in targets else ""]
                     for k in SUMMARY_KEYS])]
    if notes:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes)
                     + "</ul>")
    parts.append("<h2>Calibration</h2>")
    parts.append(f"<p>Differential accuracy 1 : {_fmt(calibration['one_in'])} (wand lengths "
                 f"re-measured: RMS {_fmt(calibration['length_rms_mm'])} mm).</p>")
    cams = calibration["cameras"]
    parts.append(_table(["camera", "centre error (mm)", "axes error (deg)", "focal error (%)",
                         "principal point error (px)"],
                        [[n, c["center_error_mm"], c["rotation_error_deg"],
                          c["focal_error_percent"], c["principal_point_error_px"]]
                         for n, c in cams.items()]))
    parts.append("<h2>Reprojection residuals per camera</h2>")
    parts.append(_residual_plot(plt, image_residuals, calibration))
    parts.append("<h2>3-D marker error against the ground truth</h2>")
    parts.append(_table(["RMS (mm)", "max (mm)", "reconstructed marker-frames", "correctly "
                         "labelled", "wrongly labelled samples"],
                        [[markers["marker_rms_mm"], markers["marker_max_mm"],
                          f"{markers['reconstructed']} / {markers['marker_frames']}",
                          f"{markers['labelled_fraction']:.4%}", markers["wrong"]]]))
    parts.append(_time_plot(plt, {"RMS": markers["rms_mm_per_frame"]}, "error (mm)",
                            "marker error per frame (correctly labelled samples)", rate))
    parts.append(_bar_plot(plt, markers["rms_mm_per_marker"], "RMS error (mm)",
                           "marker error per marker"))
    parts.append("<h2>Labelling</h2>")
    parts.append(_time_plot(plt, {"reconstructed": markers["reconstructed_per_frame"],
                                  "correctly labelled": markers["labelled_per_frame"]},
                            "fraction of the markers", "markers per frame", rate))
    parts.append("<h2>Bone angle errors</h2>")
    parts.append(f"<p>RMS {_fmt(bones['bone_error_deg'])}°, worst "
                 f"{_fmt(bones['bone_error_max_deg'])}°, bone positions RMS "
                 f"{_fmt(bones['bone_position_rms_mm'])} mm; "
                 f"{bones['solved_fraction']:.2%} of bone-frames solved.</p>")
    parts.append(_bar_plot(plt, bones["per_bone_rms_deg"], "RMS angle error (deg)",
                           "per bone"))
    parts.append(_time_plot(plt, {"RMS": bones["rms_deg_per_frame"]}, "angle error (deg)",
                            "bone error per frame", rate))
    parts.append("<h2>Time per stage</h2>")
    parts.append(_bar_plot(plt, stage_seconds, "seconds", "wall time per stage"))
    if fig3_png is not None:
        data = base64.b64encode(read_bytes(fig3_png, "fig. 3 plot")).decode()
        parts.append("<h2>Fig. 3: centre estimators, error against marker radius</h2>")
        parts.append(f'<img src="data:image/png;base64,{data}" style="max-width:100%">')
    style = ("body{font-family:sans-serif;max-width:1000px;margin:auto}table{border-collapse:"
             "collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}")
    text = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>PRIMAS demo</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")
    with atomic_write(path) as f:
        f.write(text)
