"""Compiled general path for small crops (numba): the comparator's segments and the data
selector's pixels of every blob in a crop, the results of :func:`core.detect.segments.find_segments`
and :func:`core.detect.selection.select_pixels` (modes ``"neighbours"`` and ``"above"``) without
their few hundred array operations.

:func:`core.detect.blobs.extract_blobs` cuts crops around markers whose neighbourhoods meet, that
touch (one component above the selection level holding several comparator blobs) or that
are too large for a window; :func:`group_blobs` takes all of a frame's crops in one call.
Such crops are mostly a few dozen pixels on a side, so a dense label grid is cheap. The
rules are
:mod:`core.detect.selection`'s exactly: a low blob (8-connected pixels above the selection level)
is kept when it holds a comparator blob; the ``"neighbours"`` selection is its 3 × 3
dilation; a selected pixel belongs to the low blob of its first neighbour above the level
in the order centre, left, right, then the row above and the row below (each centre, left,
right); in a low blob shared by several blobs, a pixel goes to the blob with the nearest
comparator run (``dy² + max(|x − x_mid| − dX / 2, 0)²``, ties to the lower blob number);
the background is the ring's trimmed mean (:func:`core.detect.selection.ring_background`).

A crop whose floor reaches the threshold is usually one noise blob among others on a lit
background (a lamp's halo): there the blob is found by a flood from its first pixel and
selected on its own box grown by 2 px (:func:`_lone_blob`), the same pixels by the same
rules without labelling the crop's other blobs.
"""

from __future__ import annotations

import numpy as np

from ... import jit
from ..segments import Segments
from ..selection import FLOOR_SIGMAS, BlobPixels
from . import scan as compiled_scan
from .floors import border_floor, trimmed_ring_mean

__all__ = ["group_blobs"]


def _nearest_run_blob(y, x, runs, cy, mid, half, cblob):
    """The blob of the comparator run nearest to pixel ``(y, x)`` among ``runs`` (run
    indices in raster order), by ``dy² + max(|x − x_mid| − dX / 2, 0)²``, ties to the lower
    blob number: the runs are searched outward from the pixel's row, and a side is left
    once its rows are farther than the best distance (so the search reads the rows near
    the pixel, not every run)."""
    n = len(runs)
    lo, hi = 0, n  # the first run on a row at or below y
    while lo < hi:
        j = (lo + hi) // 2
        if cy[runs[j]] < y:
            lo = j + 1
        else:
            hi = j
    best = np.inf
    b = -1
    down = lo  # runs[down:] lie on rows >= y, runs[:up + 1] on rows < y
    up = lo - 1
    while down < n or up >= 0:
        for side in range(2):
            j = down if side == 0 else up
            if j < 0 or j >= n:
                continue
            i = runs[j]
            ddy = float(y - cy[i])
            if ddy * ddy > best:  # this side holds nothing nearer
                if side == 0:
                    down = n
                else:
                    up = -1
                continue
            ddx = max(abs(x - mid[i]) - half[i], 0.0)
            d = ddy * ddy + ddx * ddx
            if d < best or (d == best and cblob[i] < b):
                best = d
                b = cblob[i]
            if side == 0:
                down += 1
            else:
                up -= 1
    return b


def _workspace_need(h, w):
    """Entries of the int64, float64 and bool :func:`_crop` workspaces an ``h × w`` crop
    may use. With at most ``cap = h ⌈w/2⌉ + 1`` runs (so as many blobs) and ``h w``
    selected pixels and ring values: floats ``2 cap`` (midpoints, half lengths) ``+ 2 h w +
    5 cap`` (per blob), bools ``cap + h w``; the ints, runs as int32 pairs and the grid
    among them, within ``24 (h + 2) (w + 2)``."""
    cells = (h + 2) * (w + 2)
    return 24 * cells + 64, 6 * cells + 64, 2 * cells + 64


def _take(buffer, at, n):
    """``buffer[at[0]:at[0] + n]``, moving ``at[0]`` past it."""
    start = at[0]
    at[0] = start + n
    return buffer[start:start + n]


def _crop(flat, h, w, low, high, level, neighbours, background, given, grey, wi, wf, wb):
    """Segments and (if ``grey``) selected pixels of the blobs of one ``h × w`` crop
    (``flat``, raster order), as :func:`core.detect.segments.find_segments` and
    :func:`core.detect.selection.select_pixels` give them. The arrays are cut from the
    int32/int64, float64 and bool workspaces ``wi``, ``wf``, ``wb`` (views, valid until the
    next crop; at least :func:`_workspace_need` long, ``wi`` as int64)."""
    at_i = np.zeros(1, np.int64)
    at_f = np.zeros(1, np.int64)
    at_b = np.zeros(1, np.int64)
    # every run fits: a run and the pixel after it take two pixels at least
    cap = h * ((w + 1) // 2) + 1
    runs = _take(wi, at_i, 7 * cap).view(np.int32).reshape((14, cap))
    ry, rx0, rx1, cy, cx0, cx1, cowner = (runs[0], runs[1], runs[2], runs[3], runs[4],
                                          runs[5], runs[6])
    n, m = compiled_scan._scan_rows(flat, h, w, low, high, ry, rx0, rx1, cy, cx0, cx1, cowner)
    parent, llab, cblob = runs[7], runs[8], runs[9]
    compiled_scan._join_rows(ry, rx0, rx1, n, parent)
    n_low = compiled_scan._label_sets(parent, n, llab)
    if low >= high:  # each low blob is its comparator blob: the same runs
        cblob[:m] = llab[:m]
        n_blobs = n_low
    else:
        compiled_scan._join_rows(cy, cx0, cx1, m, parent)
        n_blobs = compiled_scan._label_sets(parent, m, cblob)
    cblob = cblob[:m]
    if not grey:
        e64 = _take(wi, at_i, 0)
        ptr = _take(wi, at_i, n_blobs + 1)
        ptr[:] = 0
        nothing = _take(wf, at_f, n_blobs)
        nothing[:] = 0.0
        alone = _take(wb, at_b, n_blobs)
        alone[:] = False
        return (cy[:m], cx0[:m], cx1[:m], cblob, n_blobs, e64, e64, _take(wf, at_f, 0), e64,
                ptr, _take(wb, at_b, 0), nothing, nothing, alone)
    # the low blob of each blob, its owner (the last blob in raster order) and sharing
    owner = _take(wi, at_i, n_low)
    owner[:] = -1
    blob_low = _take(wi, at_i, n_blobs)
    count = _take(wi, at_i, n_low)
    count[:] = 0
    for i in range(m):
        lo = llab[cowner[i]]
        owner[lo] = cblob[i]
        blob_low[cblob[i]] = lo
    for b in range(n_blobs):
        count[blob_low[b]] += 1
    shared = _take(wb, at_b, n_blobs)
    for b in range(n_blobs):
        shared[b] = count[blob_low[b]] > 1
    # kept low pixels on a grid with a margin of one cell, and each row's first and last
    # kept column (the pixels farther from them have no kept neighbour: not visited)
    grid = _take(wi, at_i, (h + 2) * (w + 2)).reshape((h + 2, w + 2))
    grid[:] = -1
    row_lo = _take(wi, at_i, h + 2)
    row_lo[:] = w
    row_hi = _take(wi, at_i, h + 2)
    row_hi[:] = -1
    for r in range(n):
        if owner[llab[r]] >= 0:
            for x in range(rx0[r], rx1[r] + 1):
                grid[ry[r] + 1, x + 1] = llab[r]
            row_lo[ry[r] + 1] = min(row_lo[ry[r] + 1], rx0[r])
            row_hi[ry[r] + 1] = max(row_hi[ry[r] + 1], rx1[r])
    sharing = False  # some low blob holds several blobs
    for lo in range(n_low):
        sharing |= count[lo] > 1
    mid = _take(wf, at_f, m if sharing else 0)  # the comparator runs' midpoints and half
    half = _take(wf, at_f, m if sharing else 0)  # lengths
    low_ptr = _take(wi, at_i, n_low + 1)
    low_runs = _take(wi, at_i, m if sharing else 0)
    if sharing:
        for i in range(m):
            mid[i] = 0.5 * (cx0[i] + cx1[i])
            half[i] = 0.5 * (cx1[i] - cx0[i] + 1)
        # the comparator runs of each low blob, in raster order (a counting sort)
        low_ptr[:] = 0
        for i in range(m):
            low_ptr[blob_low[cblob[i]] + 1] += 1
        for lo in range(n_low):
            low_ptr[lo + 1] += low_ptr[lo]
        at = _take(wi, at_i, n_low)
        at[:] = low_ptr[:-1]
        for i in range(m):
            lo = blob_low[cblob[i]]
            low_runs[at[lo]] = i
            at[lo] += 1
    py = _take(wi, at_i, h * w)
    px = _take(wi, at_i, h * w)
    pb = _take(wi, at_i, h * w)
    ring_v = _take(wf, at_f, h * w)  # the ring: below-level pixels next to a kept low blob,
    ring_b = _take(wi, at_i, h * w)  # in raster order, and the blob of each
    p = 0
    n_ring = 0
    for y in range(h):
        x_lo = min(row_lo[y], row_lo[y + 1], row_lo[y + 2]) - 1
        x_hi = max(row_hi[y], row_hi[y + 1], row_hi[y + 2]) + 1
        for x in range(max(x_lo, 0), min(x_hi, w - 1) + 1):
            lo = -1
            for dy in (0, -1, 1):
                for dx in (0, -1, 1):
                    if lo < 0:
                        lo = grid[y + 1 + dy, x + 1 + dx]
            if lo < 0:
                continue
            inside = grid[y + 1, x + 1] >= 0
            b = owner[lo]
            if not inside and not neighbours:  # the outer ring of the "above" selection
                ring_v[n_ring] = float(flat[y * w + x])
                ring_b[n_ring] = b
                n_ring += 1
                continue
            if count[lo] > 1:
                b = _nearest_run_blob(y, x, low_runs[low_ptr[lo]:low_ptr[lo + 1]], cy, mid,
                                      half, cblob)
            py[p] = y
            px[p] = x
            pb[p] = b
            p += 1
            if not inside:  # a stored neighbour below the level
                ring_v[n_ring] = float(flat[y * w + x])
                ring_b[n_ring] = b
                n_ring += 1
    # grouped by blob, raster order within each (a stable counting sort)
    ptr = _take(wi, at_i, n_blobs + 1)
    ptr[:] = 0
    for i in range(p):
        ptr[pb[i] + 1] += 1
    for b in range(n_blobs):
        ptr[b + 1] += ptr[b]
    fill = _take(wi, at_i, n_blobs)
    fill[:] = ptr[:-1]
    oy = _take(wi, at_i, p)
    ox = _take(wi, at_i, p)
    ob = _take(wi, at_i, p)
    value = _take(wf, at_f, p)
    above = _take(wb, at_b, p)
    for i in range(p):
        j = fill[pb[i]]
        fill[pb[i]] += 1
        oy[j] = py[i]
        ox[j] = px[i]
        ob[j] = pb[i]
        value[j] = float(flat[py[i] * w + px[i]])
        above[j] = value[j] > level
    plateau = _take(wf, at_f, n_blobs)
    plateau[:] = 0.0
    for b in range(n_blobs):
        if ptr[b + 1] > ptr[b]:
            top = value[ptr[b]]
            for j in range(ptr[b], ptr[b + 1]):
                top = max(top, value[j])
            plateau[b] = max(top, 0.0)
    bg = _take(wf, at_f, n_blobs)
    bg[:] = background
    if not given:  # the ring's trimmed mean (core.detect.selection.ring_background)
        total = _take(wf, at_f, n_blobs)
        total[:] = 0.0
        k = _take(wi, at_i, n_blobs)
        k[:] = 0
        for i in range(n_ring):
            total[ring_b[i]] += ring_v[i]
            k[ring_b[i]] += 1
        first = _take(wf, at_f, n_blobs)
        limit = _take(wf, at_f, n_blobs)
        for b in range(n_blobs):
            first[b] = total[b] / max(k[b], 1)
            limit[b] = first[b] + 0.25 * (level - first[b])
        total[:] = 0.0
        k[:] = 0
        for i in range(n_ring):
            if ring_v[i] <= limit[ring_b[i]]:
                total[ring_b[i]] += ring_v[i]
                k[ring_b[i]] += 1
        for b in range(n_blobs):
            bg[b] = total[b] / k[b] if k[b] > 0 else first[b]
    return (cy[:m], cx0[:m], cx1[:m], cblob, n_blobs, oy, ox, value, ob, ptr, above, bg,
            plateau, shared)


def _grown(values, need):
    """``values`` copied into a buffer of at least ``need`` entries (twice as long)."""
    out = np.empty(max(need, 2 * len(values)), values.dtype)
    out[:len(values)] = values
    return out


def _lone_blob(image, x0, y0, x1, y1, fx, fy, high, level, neighbours, grid, todo, out_y,
               out_x, out_v, out_a, seg, ring):
    """:func:`_crop` of the box ``[x0, x1] × [y0, y1]`` of ``image`` at the comparator's
    level (``level`` >= the threshold, ``high`` its integer bound) for the one comparator
    blob of pixel ``(fx, fy)``, the box holding all of it: the blob by a flood from that
    pixel; its selection the pixels of the box whose first neighbour above the level (in
    :func:`_crop`'s order: centre, left, right, then the row above and the row below, each
    centre, left, right) is the blob's, the blob alone with ``neighbours`` False; in raster
    order. Writes the pixels (image coordinates, values, above the level) to ``out_*``, the
    blob's runs ``(y, x_last, length)`` to ``seg`` and the values of its ring (the pixels
    below the level so assigned to it) to ``ring``, and returns the numbers of pixels, runs
    and ring values; ``(-1, -1, -1)`` where ``(fx, fy)`` is not a comparator pixel of the
    box. ``grid`` holds at least ``(h + 2) (w + 2)`` int8 and ``todo`` ``2 h w`` int64; the
    outputs ``h w`` each."""
    h, w = y1 - y0 + 1, x1 - x0 + 1
    gw = w + 2
    if not (x0 <= fx <= x1 and y0 <= fy <= y1) or not image[fy, fx] > high:
        return -1, -1, -1
    grid[:(h + 2) * gw] = 0  # 1: the blob's pixels, 2: other comparator pixels
    grid[(fy - y0 + 1) * gw + fx - x0 + 1] = 1
    todo[0] = fy
    todo[1] = fx
    n_todo = 1
    while n_todo > 0:  # the 8-connected blob of (fx, fy)
        n_todo -= 1
        y, x = todo[2 * n_todo], todo[2 * n_todo + 1]
        for ny in range(max(y - 1, y0), min(y + 1, y1) + 1):
            for nx in range(max(x - 1, x0), min(x + 1, x1) + 1):
                c = (ny - y0 + 1) * gw + nx - x0 + 1
                if grid[c] == 0 and image[ny, nx] > high:
                    grid[c] = 1
                    todo[2 * n_todo] = ny
                    todo[2 * n_todo + 1] = nx
                    n_todo += 1
    for r in range(h):
        for c in range(w):
            at = (r + 1) * gw + c + 1
            if grid[at] == 0 and image[y0 + r, x0 + c] > high:
                grid[at] = 2
    n_px = 0
    n_seg = 0
    n_ring = 0
    for r in range(h):
        run = -1  # the first column of the open run
        for c in range(w):
            centre = (r + 1) * gw + c + 1
            inside = grid[centre] == 1
            if inside and run < 0:
                run = c
            if not inside and run >= 0:
                seg[n_seg, 0], seg[n_seg, 1], seg[n_seg, 2] = y0 + r, x0 + c - 1, c - run
                n_seg += 1
                run = -1
            owner = 0
            for dy in (0, -1, 1):
                for dx in (0, -1, 1):
                    if owner == 0:
                        owner = grid[centre + dy * gw + dx]
            if owner != 1:
                continue
            v = float(image[y0 + r, x0 + c])
            if not inside:
                ring[n_ring] = v
                n_ring += 1
                if not neighbours:
                    continue
            out_y[n_px], out_x[n_px], out_v[n_px] = y0 + r, x0 + c, v
            out_a[n_px] = v > level
            n_px += 1
        if run >= 0:
            seg[n_seg, 0], seg[n_seg, 1], seg[n_seg, 2] = y0 + r, x0 + w - 1, w - run
            n_seg += 1
    return n_px, n_seg, n_ring


def _groups(image, rects, boxes, box_ptr, lows, high, levels, loose, threshold, sigmas,
            neighbours, background, given, grey, tight):
    """:func:`_crop` on each rectangle ``rects[g]`` of the image, keeping the blobs whose
    first comparator pixel lies in one of the group's ``boxes[box_ptr[g]:box_ptr[g + 1]]``
    (the others belong to other groups or windows), in image coordinates, blobs numbered
    group by group. Where ``loose[g]``, the crop's level is raised to its border's floor
    (:func:`~core.detect.kernels.floors.border_floor`, at most ``threshold``) if that lies
    above ``levels[g]``; where that reaches the threshold and ``tight`` has a row per
    crop, the crop shrinks to ``tight[g]`` (the blob's box grown by 2 px: at the threshold
    its selection is its pixels and their neighbours, and every neighbour's own neighbours
    lie within that box, so the selection is the same), and a crop of one member pixel
    takes :func:`_lone_blob` (its blob alone, not every blob of the crop)."""
    # output buffers, grown as they fill (a crop's pixel is selected once at most)
    cap = 256
    sy = np.empty(cap, np.int32)
    sx2 = np.empty(cap, np.int32)
    sdx = np.empty(cap, np.int32)
    sb = np.empty(cap, np.int32)
    py = np.empty(cap, np.int64)
    px = np.empty(cap, np.int64)
    pv = np.empty(cap)
    pb = np.empty(cap, np.int64)
    pa = np.empty(cap, np.bool_)
    bg = np.empty(cap)
    plateau = np.empty(cap)
    shared = np.empty(cap, np.bool_)
    n_seg = 0
    n_px = 0
    n_blobs = 0
    scratch = np.empty(1)  # the border values of a crop, and room to count them
    work = np.empty(1)
    counts = np.empty(1024, np.int64)
    low = lows[:1].copy()
    wi = np.empty(0, np.int64)  # the crops' workspaces
    wf = np.empty(0)
    wb = np.empty(0, np.bool_)
    grid = np.empty(0, np.int8)  # the workspace of _lone_blob
    todo = np.empty(0, np.int64)
    lone_y = lone_x = todo
    lone_v = ring = np.empty(0)
    lone_a = np.empty(0, np.bool_)
    lone_seg = np.empty((0, 3), np.int64)
    flags = np.empty(0, np.int64)  # seen, kept and new number of each blob of a crop
    pixels = np.empty(0, image.dtype)  # the crop's pixels, raster order
    for g in range(len(rects)):
        x0, y0, x1, y1 = rects[g, 0], rects[g, 1], rects[g, 2], rects[g, 3]
        h, w = y1 - y0 + 1, x1 - x0 + 1
        level = levels[g]
        low[0] = lows[g]
        if loose[g]:
            if len(scratch) < 2 * (h + w):
                scratch, work = np.empty(2 * (h + w)), np.empty(2 * (h + w))
            floor = min(threshold, max(level, border_floor(image, x0, y0, x1, y1, sigmas,
                                                            scratch, counts, work)))
            if floor > level:
                level = floor
                low[0] = min(np.floor(level), float(high))  # v > level: v > floor(level)
            if level >= threshold and len(tight) == len(rects):
                x0, y0, x1, y1 = tight[g, 0], tight[g, 1], tight[g, 2], tight[g, 3]
                h, w = y1 - y0 + 1, x1 - x0 + 1
        j = box_ptr[g]
        if (grey and loose[g] and level >= threshold and len(tight) == len(rects)
                and box_ptr[g + 1] - j == 1 and boxes[j, 0] == boxes[j, 2]
                and boxes[j, 1] == boxes[j, 3]):  # one blob, at the threshold
            if len(grid) < (h + 2) * (w + 2) or len(lone_y) < h * w:  # _lone_blob's room
                grid = np.empty((h + 2) * (w + 2), np.int8)  # (as large as this crop needs)
                todo = np.empty(2 * h * w, np.int64)
                lone_v, ring = np.empty(h * w), np.empty(h * w)
                lone_y, lone_x = np.empty(h * w, np.int64), np.empty(h * w, np.int64)
                lone_a = np.empty(h * w, np.bool_)
                lone_seg = np.empty((h * w, 3), np.int64)
            if n_blobs + 1 > len(bg):
                bg, plateau, shared = (_grown(bg, n_blobs + 1), _grown(plateau, n_blobs + 1),
                                       _grown(shared, n_blobs + 1))
            found, runs, n_ring = _lone_blob(
                image, x0, y0, x1, y1, boxes[j, 0], boxes[j, 1], high, level, neighbours,
                grid, todo, lone_y, lone_x, lone_v, lone_a, lone_seg, ring)
            if found >= 0:
                if n_seg + runs > len(sy):
                    sy, sx2 = _grown(sy, n_seg + runs), _grown(sx2, n_seg + runs)
                    sdx, sb = _grown(sdx, n_seg + runs), _grown(sb, n_seg + runs)
                if n_px + found > len(py):
                    py, px = _grown(py, n_px + found), _grown(px, n_px + found)
                    pv, pb, pa = (_grown(pv, n_px + found), _grown(pb, n_px + found),
                                  _grown(pa, n_px + found))
                for i in range(runs):
                    sy[n_seg], sx2[n_seg] = lone_seg[i, 0], lone_seg[i, 1]
                    sdx[n_seg], sb[n_seg] = lone_seg[i, 2], n_blobs
                    n_seg += 1
                top = lone_v[0]
                for i in range(found):
                    py[n_px], px[n_px], pv[n_px] = lone_y[i], lone_x[i], lone_v[i]
                    pb[n_px], pa[n_px] = n_blobs, lone_a[i]
                    top = max(top, lone_v[i])
                    n_px += 1
                plateau[n_blobs] = max(top, 0.0)
                bg[n_blobs] = background if given else trimmed_ring_mean(ring, n_ring,
                                                                          level)
                shared[n_blobs] = False
                n_blobs += 1
                continue
        # the buffers grow to the largest crop so far, no further: one crop of a few
        # hundred pixels among small ones would otherwise hold twice its need
        if len(pixels) < h * w:
            pixels = np.empty(h * w, image.dtype)
        sub = pixels[:h * w]
        for r in range(h):
            sub[r * w:(r + 1) * w] = image[y0 + r, x0:x1 + 1]
        need_i, need_f, need_b = _workspace_need(h, w)
        if len(wi) < need_i:
            # the old workspace freed before the new one is allocated
            wi, wf, wb = np.empty(0, np.int64), np.empty(0), np.empty(0, np.bool_)
            wi, wf, wb = np.empty(need_i, np.int64), np.empty(need_f), np.empty(need_b, np.bool_)
        (cy, cx0, cx1, cblob, nb, oy, ox, value, ob, ptr, above, cbg, cplateau,
         cshared) = _crop(sub, h, w, low[0], high, level, neighbours, background, given,
                          grey, wi, wf, wb)
        if n_blobs + nb > len(bg):
            bg, plateau, shared = (_grown(bg, n_blobs + nb), _grown(plateau, n_blobs + nb),
                                   _grown(shared, n_blobs + nb))
        if n_seg + len(cy) > len(sy):
            sy, sx2 = _grown(sy, n_seg + len(cy)), _grown(sx2, n_seg + len(cy))
            sdx, sb = _grown(sdx, n_seg + len(cy)), _grown(sb, n_seg + len(cy))
        if n_px + len(oy) > len(py):
            py, px = _grown(py, n_px + len(oy)), _grown(px, n_px + len(oy))
            pv, pb, pa = (_grown(pv, n_px + len(oy)), _grown(pb, n_px + len(oy)),
                          _grown(pa, n_px + len(oy)))
        if len(flags) < 3 * nb:
            flags = np.empty(6 * nb, np.int64)
        seen, kept, new = flags[:nb], flags[nb:2 * nb], flags[2 * nb:3 * nb]
        seen[:] = 0
        kept[:] = 0
        for i in range(len(cy)):  # runs in raster order: a blob's first is its first pixel
            b = cblob[i]
            if seen[b]:
                continue
            seen[b] = 1
            fx, fy = cx0[i] + x0, cy[i] + y0
            for j in range(box_ptr[g], box_ptr[g + 1]):
                if boxes[j, 0] <= fx <= boxes[j, 2] and boxes[j, 1] <= fy <= boxes[j, 3]:
                    kept[b] = 1
                    break
        new[:] = -1  # the kept ones' numbers, in their order
        for b in range(nb):
            if kept[b]:
                new[b] = n_blobs
                bg[n_blobs] = cbg[b]
                plateau[n_blobs] = cplateau[b]
                shared[n_blobs] = cshared[b]
                n_blobs += 1
        for i in range(len(cy)):
            if new[cblob[i]] >= 0:
                sy[n_seg] = cy[i] + y0
                sx2[n_seg] = cx1[i] + x0
                sdx[n_seg] = cx1[i] - cx0[i] + 1
                sb[n_seg] = new[cblob[i]]
                n_seg += 1
        for i in range(len(oy)):
            if new[ob[i]] >= 0:
                py[n_px] = oy[i] + y0
                px[n_px] = ox[i] + x0
                pv[n_px] = value[i]
                pb[n_px] = new[ob[i]]
                pa[n_px] = above[i]
                n_px += 1
    return (sy[:n_seg], sx2[:n_seg], sdx[:n_seg], sb[:n_seg], n_blobs, py[:n_px], px[:n_px],
            pv[:n_px], pb[:n_px], pa[:n_px], bg[:n_blobs], plateau[:n_blobs],
            shared[:n_blobs])


jit.compile_kernels(globals(), ["_nearest_run_blob", "_workspace_need", "_take", "_crop",
                                 "_lone_blob",
                                 "_grown", "_groups"])


def group_blobs(image, rects, boxes, box_ptr, threshold: float, level, mode: str,
                background: float | None, grey: bool, loose=None, tight=None):
    """Segments and selected pixels of the blobs of several crops of ``image`` at once:
    :func:`core.detect.segments.find_segments` and :func:`core.detect.selection.select_pixels` on each
    crop, its blobs filtered and shifted as :func:`core.detect.blobs._with_crops` does.

    Parameters
    ----------
    image : (H, W) uint8 or uint16 ndarray
    rects : (G, 4) int
        ``[x0, y0, x1, y1]`` (inclusive) of each crop.
    boxes : (M, 4) int
        The grown component boxes of the groups, group by group.
    box_ptr : (G + 1,) int
        Group ``g``'s boxes are ``boxes[box_ptr[g]:box_ptr[g + 1]]``; a crop's blob is
        kept when its first comparator pixel lies in one of them.
    threshold : float
        Comparator threshold.
    level : float or (G,) float
        Selection level of every crop, or of each (``0 <= level <= threshold``).
    mode : {"neighbours", "above"}
    background : float, optional
        Known background (else the ring's trimmed mean per blob).
    grey : bool
        Whether the pixels are wanted.
    loose : (G,) bool, optional
        Crops whose level is raised to the local floor of their border
        (:func:`core.detect.crops.local_floor`) where that lies above ``level``.
    tight : (G, 4) int, optional
        ``[x0, y0, x1, y1]`` of the box of the blob of each crop grown by 2 px, within the
        crop: a loose crop whose level reaches the threshold is made on it (the same
        segments and pixels, fewer pixels scanned).

    Returns
    -------
    (Segments, BlobPixels or None), or None
        Image coordinates, blobs numbered group by group (segments and pixels in raster
        order within each); None where the kernel does not apply (no numba, another dtype
        or mode).
    """
    levels = np.broadcast_to(np.asarray(level, np.float64), (len(rects),))
    if not compiled_scan.AVAILABLE or image.dtype not in (np.uint8, np.uint16) or (
            mode not in ("neighbours", "above")) or not np.all(levels >= 0):
        return None
    top = np.iinfo(image.dtype).max
    lows = np.minimum(np.floor(levels), top).astype(image.dtype)  # v > level: v > floor(level)
    high = image.dtype.type(compiled_scan.integer_bound(threshold, image.dtype))
    given = background is not None
    loose = np.zeros(len(rects), bool) if loose is None else np.asarray(loose, bool)
    (y, x2, dx, blob, n, py, px, value, pblob, above, bg, plateau, shared) = _groups(
        image, np.ascontiguousarray(rects, np.int64), np.ascontiguousarray(boxes, np.int64),
        np.ascontiguousarray(box_ptr, np.int64), lows, high, np.ascontiguousarray(levels),
        loose, float(threshold), FLOOR_SIGMAS, mode == "neighbours",
        float(background) if given else 0.0, given, bool(grey),
        np.zeros((0, 4), np.int64) if tight is None else np.ascontiguousarray(tight, np.int64))
    segments = Segments(y, x2, dx, blob, int(n), image.shape)
    if not grey:
        return segments, None
    ptr = np.searchsorted(pblob, np.arange(int(n) + 1))  # grouped by blob already
    return segments, BlobPixels(py, px, value, pblob, ptr, above, bg, plateau, shared, mode,
                                float(levels.min()) if len(levels) else 0.0)
