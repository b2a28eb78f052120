"""Fig. 3 of the paper reproduced: RMS centre error against marker radius and A/D bits.

The simulation (issue 2): sharp disks integrated exactly over the pixel area (fill factor
1, no blur, :mod:`core.synth.disks`), plateau at 0.8 of full scale on a zero background,
uniformly random sub-pixel positions, digitised by a ``bits``-bit A/D converter
(``round(0.8 c (2**bits − 1))`` for a pixel covered to the fraction ``c``). The comparator
threshold is half the plateau: ``0.4 (2**bits − 1)`` raw counts; a 1-bit image is the
comparison itself (``0.8 c > 0.4``, threshold 0.5 on the 0/1 values).

Binary estimators see only the comparator, which in the camera compares the *analogue*
video with the threshold before the A/D converter: by default (``comparator="analogue"``)
they are run on the 1-bit image at every bit depth, so their curve is the same for every
``bits`` — the table repeats it to show that. ``comparator="digital"`` runs them on the
digitised image instead (a digital comparator: with 2 bits a pixel is above
``0.4 · 3 = 1.2`` counts only when ``round(2.4 c) >= 2``, i.e. ``c >= 0.625``, which biases
the edge). Grey-scale estimators always find their blobs with the digital comparator.

The disks of one radius lie on a grid (at least 5 px apart edge to edge, so no selection
ever reaches a neighbour); every estimator and bit depth sees the same positions. Every
estimator runs with :func:`~core.detect.detect_markers`' defaults (``"neighbours"``
selection, default selection level and options) unless ``detect_options`` say otherwise. Errors are
``found − true`` per axis; a true disk with no centre within 1 px counts as missed
(``n`` is the number matched). ``rms`` is the per-axis RMS ``sqrt((rms_x² + rms_y²)/2)``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..detect.estimators.registry import BINARY_ESTIMATORS, ESTIMATORS
from ..detect.processor import detect_markers
from ..errors import InputError
from ..formats.files import atomic_write
from ..synth.disks import disk_coverage, quantize

__all__ = [
    "RADII",
    "BITS",
    "PLATEAU",
    "disk_grid",
    "scatter_disks",
    "match_centres",
    "rms_errors",
    "simulate",
    "fig3_rows",
    "write_fig3",
    "format_table",
    "plot_fig3",
]

#: Default radii (px) and A/D bit depths of the figure.
RADII = tuple(float(r) for r in np.arange(1.0, 10.01, 0.5))
BITS = (1, 2, 4, 8)
PLATEAU = 0.8
COLUMNS = ("method", "bits", "radius", "rms_x", "rms_y", "rms", "n")


def disk_grid(n: int, radius: float, *, rng, gap: int = 6) -> tuple[tuple[int, int], np.ndarray]:
    """``n`` disk centres on a square grid with uniformly random sub-pixel offsets.

    Returns
    -------
    shape : (int, int)
        ``(H, W)`` of an image holding them.
    centres : (n, 2) float64
        ``(x, y)``; cell ``k`` holds centre ``k``.
    """
    rng = np.random.default_rng(rng)
    pitch = int(np.ceil(2 * radius)) + gap
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    k = np.arange(n)
    base = np.column_stack([k % cols, k // cols]) * pitch + pitch // 2
    centres = base + rng.random((n, 2))
    return (rows * pitch, cols * pitch), centres


def scatter_disks(shape, n: int, radii, *, rng, gap: float = 4.0, margin: float = 3.0,
                  max_tries: int = 100_000) -> np.ndarray:
    """``n`` random disk centres at least ``gap`` px apart edge to edge, inside the image.

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)``.
    n : int
    radii : float or (n,) array_like
    rng : Generator or seed
    gap, margin : float
        Smallest edge-to-edge distance between disks and from a disk to the image edge.

    Returns
    -------
    (n, 2) float64
        Centres ``(x, y)``.
    """
    rng = np.random.default_rng(rng)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,))
    h, w = shape
    out = np.zeros((n, 2))
    placed = 0
    for _ in range(max_tries):
        if placed == n:
            return out
        r = radii[placed]
        lo = r + margin
        c = rng.uniform([lo, lo], [w - 1 - lo, h - 1 - lo])
        d = np.hypot(*(out[:placed] - c).T)
        if np.all(d >= radii[:placed] + r + gap):
            out[placed] = c
            placed += 1
    if placed == n:
        return out
    raise InputError(
        f"could not place {n} disks of radius up to {radii.max():g} px {gap:g} px apart in a "
        f"{w}x{h} image; use fewer or smaller disks or a larger image"
    )


def match_centres(found, truth, *, max_distance: float = 1.0) -> np.ndarray:
    """For each true centre, the index of the nearest found centre within ``max_distance``.

    Parameters
    ----------
    found : (N, 2) array_like
    truth : (K, 2) array_like

    Returns
    -------
    (K,) int64
        Index into ``found``, or −1 where nothing was found close enough (or the nearest
        found centre is nearer to another true centre).
    """
    found = np.asarray(found, dtype=np.float64).reshape(-1, 2)
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(truth), -1, dtype=np.int64)
    if len(found) == 0 or len(truth) == 0:
        return out
    dist, idx = cKDTree(found).query(truth, distance_upper_bound=max_distance)
    ok = np.isfinite(dist)
    # one-to-one: a found centre claimed by two truths goes to the nearer
    order = np.argsort(dist[ok], kind="stable")
    cand = np.nonzero(ok)[0][order]
    _, first = np.unique(idx[cand], return_index=True)
    keep = cand[first]
    out[keep] = idx[keep]
    return out


def rms_errors(found, truth, *, max_distance: float = 1.0) -> dict:
    """Per-axis RMS error of found centres against the truth.

    Returns
    -------
    dict
        ``rms_x``, ``rms_y``, ``rms`` (``sqrt((rms_x² + rms_y²)/2)``), px; ``n`` matched and
        ``missed`` true centres; ``errors`` ``(n, 2)`` found − true.
    """
    found = np.asarray(found, dtype=np.float64).reshape(-1, 2)
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    m = match_centres(found, truth, max_distance=max_distance)
    ok = m >= 0
    err = found[m[ok]] - truth[ok]
    if len(err) == 0:
        rx = ry = float("nan")
    else:
        rx, ry = np.sqrt(np.mean(err**2, axis=0))
    return {
        "rms_x": float(rx), "rms_y": float(ry), "rms": float(np.sqrt(0.5 * (rx * rx + ry * ry))),
        "n": int(ok.sum()), "missed": int((~ok).sum()), "errors": err,
    }


def _digitise(coverage, bits):
    """Image and comparator threshold (raw counts) of the simulation."""
    image = quantize(PLATEAU * coverage, bits, threshold=0.5 * PLATEAU)
    threshold = 0.5 if bits == 1 else 0.5 * PLATEAU * (2**bits - 1)
    return image, threshold


def simulate(methods, *, radius: float, bits, samples: int = 200, seed: int = 0,
             comparator: str = "analogue", **detect_options) -> list[dict]:
    """Errors of estimators on ``samples`` random disks of one radius at several bit depths.

    Parameters
    ----------
    methods : sequence of str
        Estimator names (:data:`core.detect.ESTIMATORS`).
    radius : float
        Disk radius (px).
    bits : int or sequence of int
        A/D bit depths.
    samples : int
        Random sub-pixel positions (the same for every method and bit depth).
    seed : int
    comparator : {"analogue", "digital"}
        What binary estimators see (module docstring).
    **detect_options
        Passed to :func:`core.detect.detect_markers` (e.g. ``selection_level``).

    Returns
    -------
    list of dict
        One row per (method, bits): the :data:`COLUMNS` plus ``missed``.
    """
    if comparator not in ("analogue", "digital"):
        raise InputError(f"comparator must be 'analogue' or 'digital'; got {comparator!r}")
    if samples < 1:
        raise InputError(f"samples must be at least 1; got {samples}")
    bits = [int(bits)] if np.isscalar(bits) else [int(b) for b in bits]
    shape, truth = disk_grid(samples, radius, rng=[seed, int(round(radius * 1000))])
    coverage = disk_coverage(shape, truth, radius)
    rows = []
    done = {}  # (method, bits seen): the comparator image is one for every A/D depth
    for b in bits:
        for method in methods:
            see = 1 if method in BINARY_ESTIMATORS and comparator == "analogue" else b
            if (method, see) not in done:
                image, threshold = _digitise(coverage, see)
                found = detect_markers(image, threshold=threshold, method=method, **detect_options)
                stats = rms_errors(found.xy, truth)
                done[method, see] = {k: stats[k] for k in ("rms_x", "rms_y", "rms", "n", "missed")}
            rows.append({"method": method, "bits": b, "radius": float(radius), **done[method, see]})
    return rows


def fig3_rows(methods=None, *, radii=RADII, bits=BITS, samples: int = 200, seed: int = 0,
              comparator: str = "analogue", progress=None, **detect_options) -> list[dict]:
    """The whole figure: :func:`simulate` for every radius.

    Parameters
    ----------
    methods : sequence of str, optional
        Default: every registered estimator.
    radii, bits : sequences
    samples, seed, comparator, detect_options
        See :func:`simulate`.
    progress : callable, optional
        Called with each radius's rows as they are done.
    """
    methods = list(ESTIMATORS) if methods is None else list(methods)
    unknown = [m for m in methods if m not in ESTIMATORS]
    if unknown:
        raise InputError(f"unknown estimator(s) {unknown}; choose from {', '.join(ESTIMATORS)}")
    rows = []
    for r in radii:
        part = simulate(methods, radius=float(r), bits=bits, samples=samples, seed=seed,
                        comparator=comparator, **detect_options)
        if progress is not None:
            progress(part)
        rows.extend(part)
    return rows


def format_table(rows, *, value: str = "rms") -> str:
    """Markdown tables of ``value`` (px): one per bit depth, radius × method."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    lines = []
    for b in sorted({r["bits"] for r in rows}):
        sub = {(r["radius"], r["method"]): r for r in rows if r["bits"] == b}
        lines += [f"### {b}-bit A/D: per-axis RMS error ({value}, px)", "",
                  "| radius | " + " | ".join(methods) + " |",
                  "|---:|" + "---:|" * len(methods)]
        for rad in sorted({k[0] for k in sub}):
            cells = []
            for m in methods:
                row = sub.get((rad, m))
                cells.append("" if row is None else _cell(row, value))
            lines.append(f"| {rad:g} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _cell(row, value):
    v = row[value]
    text = "—" if not np.isfinite(v) else f"{v:.4f}"
    missed = row.get("missed", 0)
    return f"{text} ({missed} missed)" if missed else text


def write_fig3(rows, out_dir, *, plot: bool = True, notes: str = "") -> dict:
    """Write ``fig3.csv``, ``fig3.md`` and (optionally) ``fig3.png`` into ``out_dir``.

    Returns
    -------
    dict of str → Path
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "fig3.csv", "md": out / "fig3.md"}
    with atomic_write(paths["csv"], newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r["method"], r["bits"], f"{r['radius']:g}",
                        *(f"{r[k]:.6f}" for k in ("rms_x", "rms_y", "rms")), r["n"]])
    text = ["# Fig. 3 reproduced: RMS centre error vs marker radius and A/D bits", "",
            _doc_summary(), ""]
    if notes:
        text += [notes, ""]
    text.append(format_table(rows))
    with atomic_write(paths["md"]) as fh:
        fh.write("\n".join(text))
    if plot:
        paths["png"] = plot_fig3(rows, out / "fig3.png")
    return paths


def _doc_summary() -> str:
    return (
        "Sharp disks integrated over the pixel area (fill factor 1, no blur), plateau 0.8 of "
        "full scale on a zero background, random sub-pixel positions, comparator at half the "
        "plateau. Binary estimators (" + ", ".join(BINARY_ESTIMATORS) + ") see the comparator "
        "output, which does not depend on the A/D bits: their rows repeat. Values are the "
        "per-axis RMS error in pixels; '(k missed)' counts disks with no centre within 1 px."
    )


def plot_fig3(rows, path) -> Path:
    """Error against radius, one panel per estimator, one curve per bit depth (log scale).

    matplotlib (Agg backend) is imported here only, so the core never needs it.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["method"] for r in rows))
    bits = sorted({r["bits"] for r in rows})
    ncol = min(3, len(methods))
    nrow = int(np.ceil(len(methods) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), sharex=True,
                             sharey=True, squeeze=False)
    styles = ["-", "--", "-.", ":"]
    for ax, method in zip(axes.flat, methods, strict=False):
        for i, b in enumerate(bits):
            sub = sorted((r for r in rows if r["method"] == method and r["bits"] == b),
                         key=lambda r: r["radius"])
            ax.plot([r["radius"] for r in sub], [r["rms"] for r in sub],
                    styles[i % len(styles)], marker="o", ms=3, label=f"{b} bit")
        title = method + (" (comparator only)" if method in BINARY_ESTIMATORS else "")
        ax.set_title(title, fontsize=10)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes.flat[len(methods):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("marker radius (px)")
    for ax in axes[:, 0]:
        ax.set_ylabel("RMS error per axis (px)")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("Fig. 3: simulated centre error vs radius and A/D bits")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
