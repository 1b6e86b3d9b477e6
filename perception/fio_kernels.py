"""Compiled kernels of the focal interest operator (:mod:`perception.fio`).

:func:`match_table` builds a face's match table (the shifted-point test on a raster
of cells, :func:`perception.fio._match_grid`), :func:`nearest` snaps points onto
the boundary, and :func:`face_walks` runs the whole operator on one face: the
patch points, the match table's raster (bit rows; an entry is read where a walk
needs it, not tabled), the seeds' measure and the walks of all seeds in lockstep.  The neighbourhood queries that a k-d tree answered are lookups in a
grid of square cells (points sorted by cell, in index order within a cell), with
the k-d tree's tests: a point is within ``r`` of ``q`` when
``(x0 - q0)^2 + (x1 - q1)^2 <= r * r``, nearest within ``r`` when below ``r * r``
(the lowest index among equals).  The one sum whose order matters -- the mean of
the boundary points a step snaps onto -- is taken in numpy's order
(:func:`perception.numeric_kernels.add_reduceat`), so the paths are the numpy
implementation's, bit for bit.
"""
from __future__ import annotations

import numpy as np

from .jit import njit
from .numeric_kernels import add_reduceat, stable_argsort

__all__ = ["match_table", "nearest", "face_walks"]


@njit
def _disc_half_widths(sub):
    """Half widths ``h[di + sub]`` of the disc of cells ``di^2 + dj^2 <= sub^2``: the
    cells ``|dj| <= h`` of row ``di``."""
    h = np.empty(2 * sub + 1, dtype=np.int64)
    for di in range(-sub, sub + 1):
        w = 0
        while (w + 1) * (w + 1) + di * di <= sub * sub:
            w += 1
        h[di + sub] = w
    return h


@njit
def _raster(pts, step, tol, sub, max_cells):
    """The marked cells of :func:`match_table`: the raster's origin ``(lo0, lo1)``,
    inverse cell side, rows of ``ny`` cells as ``wpr`` 64-bit words each (``bits``,
    empty beyond ``max_cells`` cells), the occupied cells ``x ny + y`` sorted (only
    beyond the cap) and the disc's half widths.  (Beyond 2^63 cells, points some 10^9
    tolerances apart, the keys wrap in int64 as the numpy form's did: no out-of-range
    access, but the marks are then not guaranteed.)"""
    c = tol / sub
    m = int(np.ceil(step / c)) + sub + 2               # the shifted points stay inside
    inv = 1.0 / c
    mn0, mn1, _, _ = _bounds(pts)
    lo0 = mn0 - m * c
    lo1 = mn1 - m * c
    n = pts.shape[0]
    gx = np.empty(n, dtype=np.int64)
    gy = np.empty(n, dtype=np.int64)
    nx = 0
    ny = 0
    for i in range(n):
        gx[i] = int(np.floor((pts[i, 0] - lo0) * inv))
        gy[i] = int(np.floor((pts[i, 1] - lo1) * inv))
        nx = max(nx, gx[i] + m + 1)
        ny = max(ny, gy[i] + m + 1)
    half = _disc_half_widths(sub)
    wpr = (ny + 63) // 64
    if float(nx) * float(ny) > max_cells:   # (in floats: the int64 product can wrap)
        key = np.empty(n, dtype=np.int64)
        for i in range(n):
            key[i] = gx[i] * ny + gy[i]
        return lo0, lo1, inv, ny, wpr, np.zeros(0, dtype=np.int64), key[stable_argsort(key)], half
    # the disc's rows as bit masks of its 2 sub + 1 columns, stamped around each
    # occupied cell into one word or two (a cell stamped twice: the same marks)
    wid = 2 * sub + 1
    pat = np.empty(wid, dtype=np.int64)
    for di in range(-sub, sub + 1):
        h = half[di + sub]
        pat[di + sub] = ((1 << (2 * h + 1)) - 1) << (sub - h)
    bits = np.zeros(nx * wpr, dtype=np.int64)
    for i in range(n):
        ya = gy[i] - sub
        w = ya >> 6
        o = ya & 63
        row = (gx[i] - sub) * wpr + w
        if o + wid <= 64:
            for d in range(wid):
                bits[row + d * wpr] |= pat[d] << o
        else:
            for d in range(wid):
                bits[row + d * wpr] |= pat[d] << o
                bits[row + d * wpr + 1] |= pat[d] >> (64 - o)
    return lo0, lo1, inv, ny, wpr, bits, np.zeros(0, dtype=np.int64), half


@njit
def _mark(rs, px, py):
    """The mark of the raster cell holding the point ``(px, py)`` (in cells from the
    raster's origin) of :func:`_raster`'s ``rs``."""
    _, _, _, ny, wpr, bits, key, half = rs
    ix = int(np.floor(px))
    iy = int(np.floor(py))
    if bits.shape[0]:
        return ((bits[ix * wpr + (iy >> 6)] >> (iy & 63)) & 1) == 1
    sub = half.shape[0] // 2
    n = key.shape[0]
    for di in range(-sub, sub + 1):
        h = half[di + sub]
        b = (ix + di) * ny + iy            # (the margin keeps iy +- h in the row)
        lo, hi = 0, n                      # the first occupied cell >= b - h
        while lo < hi:
            mid = (lo + hi) // 2
            if key[mid] < b - h:
                lo = mid + 1
            else:
                hi = mid
        if lo < n and key[lo] <= b + h:
            return True
    return False


@njit
def _hits(rs, rpx, rpy, dx, dy, idx, n):
    """How many of the points ``idx[:n]`` (rows of ``rpx``, ``rpy``: positions in cells
    from the raster's origin) have a marked cell after the shift ``(dx, dy)`` cells:
    the match table's entries of one heading, summed over a patch."""
    _, _, _, ny, wpr, bits, key, half = rs
    c = 0
    if bits.shape[0]:
        for b in range(n):
            ix = int(np.floor(rpx[idx[b]] + dx))
            iy = int(np.floor(rpy[idx[b]] + dy))
            c += (bits[ix * wpr + (iy >> 6)] >> (iy & 63)) & 1
        return c
    for b in range(n):
        if _mark(rs, rpx[idx[b]] + dx, rpy[idx[b]] + dy):
            c += 1
    return c


@njit
def match_table(pts, rows, ug, step, tol, sub, max_cells):
    """The match table of :func:`perception.fio._match_grid`: ``(len(rows), len(ug))``
    booleans, entry ``(r, k)`` the mark of the raster cell holding
    ``pts[rows[r]] + step ug[k]``.

    The cells are squares of side ``c = tol / sub``; a cell is marked when it lies
    within ``sub`` cells (``di^2 + dj^2 <= sub^2``) of a cell holding a point.  A
    raster of at most ``max_cells`` cells is marked by stamping the disc's rows
    around each occupied cell (bits); a larger one is not built, each entry looks for
    an occupied cell in the disc's rows around it (binary searches in the sorted
    occupied cells) -- the same marks.
    """
    n_grid = ug.shape[0]
    rs = _raster(pts, step, tol, sub, max_cells)
    lo0, lo1, inv = rs[0], rs[1], rs[2]
    s = step / (tol / sub)
    out = np.empty((rows.shape[0], n_grid), dtype=np.bool_)
    for r in range(rows.shape[0]):
        px = (pts[rows[r], 0] - lo0) * inv
        py = (pts[rows[r], 1] - lo1) * inv
        for k in range(n_grid):
            out[r, k] = _mark(rs, px + ug[k, 0] * s, py + ug[k, 1] * s)
    return out


@njit
def _bounds(p):
    """The minima and maxima of the two columns of ``p`` (n >= 1)."""
    mn0 = mx0 = p[0, 0]
    mn1 = mx1 = p[0, 1]
    for i in range(1, p.shape[0]):
        mn0 = min(mn0, p[i, 0])
        mx0 = max(mx0, p[i, 0])
        mn1 = min(mn1, p[i, 1])
        mx1 = max(mx1, p[i, 1])
    return mn0, mn1, mx0, mx1


@njit
def _grid(p, h0):
    """Points ``p`` sorted into square cells of side at least ``h0`` (larger when the
    points are sparse, so the grid holds at most about four cells a point): the cells'
    origin, side, shape, starts (``nx ny + 1``) and the point indices by cell (each
    cell's ascending)."""
    n = p.shape[0]
    x0, y0, x1, y1 = _bounds(p)
    ex = x1 - x0
    ey = y1 - y0
    h = h0
    cap = 4.0 * n + 64.0
    if (ex / h + 1.0) * (ey / h + 1.0) > cap:
        h = max(max(h, np.sqrt(ex * ey / cap)), max(ex, ey) / cap)
    nx = int(ex / h) + 1
    ny = int(ey / h) + 1
    cell = np.empty(n, dtype=np.int64)
    for i in range(n):
        cx = min(int((p[i, 0] - x0) / h), nx - 1)
        cy = min(int((p[i, 1] - y0) / h), ny - 1)
        cell[i] = cx * ny + cy
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        start[cell[i] + 1] += 1
    for k in range(nx * ny):
        start[k + 1] += start[k]
    fill = start[:nx * ny].copy()
    items = np.empty(n, dtype=np.int64)
    for i in range(n):
        items[fill[cell[i]]] = i
        fill[cell[i]] += 1
    return x0, y0, h, nx, ny, start, items


@njit
def _cell_range(q, r, o, h, nc):
    """The cells ``[a, b]`` (one axis) that can hold a point within ``r`` of ``q``:
    one cell of margin each way against rounding."""
    lo = (q - r - o) / h
    hi = (q + r - o) / h
    if not (hi >= -1.0) or not (lo <= nc):
        return 0, -1
    a = int(np.floor(max(lo, -2.0))) - 1
    b = int(np.floor(min(hi, nc + 1.0))) + 1
    return max(a, 0), min(b, nc - 1)


@njit
def _ball(p, grid, q0, q1, r, out):
    """Indices of the points of ``p`` within ``r`` of ``(q0, q1)`` (``d^2 <= r r``) into
    ``out``, cell by cell (unordered); returns their count."""
    x0, y0, h, nx, ny, start, items = grid
    r2 = r * r
    ax, bx = _cell_range(q0, r, x0, h, nx)
    ay, by = _cell_range(q1, r, y0, h, ny)
    n = 0
    for cx in range(ax, bx + 1):
        for k in range(start[cx * ny + ay], start[cx * ny + by + 1]):
            i = items[k]
            d0 = p[i, 0] - q0
            d1 = p[i, 1] - q1
            if d0 * d0 + d1 * d1 <= r2:
                out[n] = i
                n += 1
    return n


@njit
def _nearest_within(p, grid, q0, q1, r):
    """The point of ``p`` nearest ``(q0, q1)`` with ``d^2 < r r`` (the lowest index among
    equals), or -1."""
    x0, y0, h, nx, ny, start, items = grid
    best = r * r
    bi = -1
    ax, bx = _cell_range(q0, r, x0, h, nx)
    ay, by = _cell_range(q1, r, y0, h, ny)
    for cx in range(ax, bx + 1):
        for k in range(start[cx * ny + ay], start[cx * ny + by + 1]):
            i = items[k]
            d0 = p[i, 0] - q0
            d1 = p[i, 1] - q1
            d = d0 * d0 + d1 * d1
            if d < best or (d == best and bi >= 0 and i < bi):
                best = d
                bi = i
    return bi


@njit
def nearest(pts, q):
    """Index of the point of ``pts`` nearest each row of ``q`` (squared distances
    ``(x0 - q0)^2 + (x1 - q1)^2``; the lowest index among equals)."""
    out = np.empty(q.shape[0], dtype=np.int64)
    for j in range(q.shape[0]):
        best = np.inf
        bi = 0
        for i in range(pts.shape[0]):
            d0 = pts[i, 0] - q[j, 0]
            d1 = pts[i, 1] - q[j, 1]
            d = d0 * d0 + d1 * d1
            if d < best:
                best = d
                bi = i
        out[j] = bi
    return out


@njit
def _thinned(pts, cell):
    """The first point (lowest index) of each square of side ``cell`` holding points,
    ascending (the squares from the points' minimum corner).  By a table of the squares
    where it is small, else by sorting the points by square (flat keys ``x wy + y``, or
    where those would wrap in int64 by row and then column)."""
    n = pts.shape[0]
    lo0, lo1, _, _ = _bounds(pts)
    kx = np.empty(n, dtype=np.int64)
    ky = np.empty(n, dtype=np.int64)
    wy = 0
    for i in range(n):
        kx[i] = int(np.floor((pts[i, 0] - lo0) / cell))
        ky[i] = int(np.floor((pts[i, 1] - lo1) / cell))
        wy = max(wy, ky[i] + 1)
    key = np.empty(n, dtype=np.int64)
    wx = 0
    for i in range(n):
        key[i] = kx[i] * wy + ky[i]
        wx = max(wx, kx[i] + 1)
    keep = np.zeros(n, dtype=np.bool_)
    cells = float(wx) * float(wy)          # (in floats: the int64 product can wrap)
    if cells <= 64.0 * n + 4096.0:         # a table of the squares: the first point in each
        seen = np.zeros(wx * wy, dtype=np.bool_)
        for i in range(n):
            if not seen[key[i]]:
                seen[key[i]] = True
                keep[i] = True
    elif cells < 2.0 ** 62:                # sorted by square: each run's first (lowest) index
        order = stable_argsort(key)
        for j in range(n):
            if j == 0 or key[order[j]] != key[order[j - 1]]:
                keep[order[j]] = True
    else:                                  # the key wraps: sorted by row, then by column
        by_y = stable_argsort(ky)
        order = by_y[stable_argsort(kx[by_y])]
        for j in range(n):
            a, b = order[j], order[j - 1]
            if j == 0 or kx[a] != kx[b] or ky[a] != ky[b]:
                keep[a] = True
    out = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if keep[i]:
            out[m] = i
            m += 1
    return out[:m]


@njit
def _near_any(pts, lo, hi, q0, q1, r2):
    """Whether any of ``pts[lo:hi]`` lies within squared distance ``r2`` (strictly) of
    ``(q0, q1)``: the walks' loop, meeting and stop tests."""
    for v in range(lo, hi):
        d0 = pts[v, 0] - q0
        d1 = pts[v, 1] - q1
        if d0 * d0 + d1 * d1 < r2:
            return True
    return False


@njit
def face_walks(pts, seeds, t0_given, step, radius, tol, stops, stop_r, ug, off_idx, ratio,
               threshold, max_steps, cos_turn, patience, sub, max_cells):
    """The focal interest operator on one face's boundary points ``pts``: each seed's
    path, back to front, as rows ``off[i]:off[i + 1]`` of the returned ``(P, 2)`` array.

    The seeds snap onto their nearest boundary point.  Their measure over the
    ``n_directions`` headings (every ``ratio``-th grid direction) is computed here when
    ``ratio > 0``, else it is ``t0_given`` (seeds by headings).  A seed whose best
    heading reaches ``threshold`` walks both ways, the other seeds' paths are their
    point.  The walks are those of :func:`perception.fio._run_seeds_many` (its Notes),
    all of the face's walkers in lockstep (a walk ends where it meets its partner's
    path so far).  ``ug`` are the grid directions' unit vectors, ``off_idx`` the
    heading offsets a step tries, ``cos_turn`` the cosine of the largest turn of a
    snapped step.
    """
    n_grid = ug.shape[0]
    n_s = seeds.shape[0]
    n_p = pts.shape[0]
    i0 = nearest(pts, seeds)
    rep = _thinned(pts, 0.5 * tol)
    rp = np.empty((rep.shape[0], 2))
    for r in range(rep.shape[0]):
        rp[r, 0] = pts[rep[r], 0]
        rp[r, 1] = pts[rep[r], 1]
    # the match table's raster; its entries are read where a walk needs them
    rs = _raster(pts, step, tol, sub, max_cells)
    sc = step / (tol / sub)
    ux = np.empty(n_grid)
    uy = np.empty(n_grid)
    for k in range(n_grid):
        ux[k] = ug[k, 0] * sc
        uy[k] = ug[k, 1] * sc
    rpx = np.empty(rep.shape[0])
    rpy = np.empty(rep.shape[0])
    for r in range(rep.shape[0]):
        rpx[r] = (pts[rep[r], 0] - rs[0]) * rs[2]
        rpy[r] = (pts[rep[r], 1] - rs[1]) * rs[2]
    pgrid = _grid(rp, radius)
    buf = np.empty(max(n_p, 1), dtype=np.int64)
    # the seeds' measure over all directions, their first heading
    k0 = np.empty(n_s, dtype=np.int64)
    n_go = 0
    for s in range(n_s):
        q0 = pts[i0[s], 0]
        q1 = pts[i0[s], 1]
        k0[s] = -1
        if ratio > 0:
            nd = n_grid // ratio
            cnt = _ball(rp, pgrid, q0, q1, radius, buf)
            best = -1.0
            kb = 0
            for k in range(nd):
                t = 0.0
                if cnt >= 3:
                    hits = _hits(rs, rpx, rpy, ux[k * ratio], uy[k * ratio], buf, cnt)
                    t = hits / cnt
                if t > best:
                    best = t
                    kb = k
            if best >= threshold:
                k0[s] = (kb * ratio) % n_grid
        else:
            best = -1.0
            kb = 0
            for k in range(t0_given.shape[1]):
                if t0_given[s, k] > best:
                    best = t0_given[s, k]
                    kb = k
            if best >= threshold:
                k0[s] = round(kb * (n_grid / t0_given.shape[1])) % n_grid
        if k0[s] >= 0:
            n_go += 1
    # the walkers: each going seed forwards (w < n_go) and backwards (w + n_go)
    n_w = 2 * n_go
    wseed = np.empty(n_go, dtype=np.int64)
    pos = np.empty((n_w, 2))
    kd = np.empty(n_w, dtype=np.int64)
    g = 0
    for s in range(n_s):
        if k0[s] >= 0:
            wseed[g] = s
            for w in (g, g + n_go):
                pos[w, 0] = pts[i0[s], 0]
                pos[w, 1] = pts[i0[s], 1]
            kd[g] = k0[s]
            kd[g + n_go] = (k0[s] + n_grid // 2) % n_grid
            g += 1
    vis = np.empty((n_w, max_steps + 1, 2))
    for w in range(n_w):
        vis[w, 0, 0] = pos[w, 0]
        vis[w, 0, 1] = pos[w, 1]
    nv = np.zeros(n_w, dtype=np.int64)
    nv += 1
    last_strong = np.zeros(n_w, dtype=np.int64)
    npend = np.zeros(n_w, dtype=np.int64)
    active = np.zeros(n_w, dtype=np.bool_)
    active[:] = True
    n_active = n_w
    if n_w:
        agrid = _grid(pts, 0.75 * step)
    else:
        agrid = pgrid
    n_off = off_idx.shape[0]
    centre = n_off // 2
    snap_r = 0.75 * step
    half2 = (0.5 * step) * (0.5 * step)
    stop_r2 = stop_r * stop_r
    kc = np.empty(n_off, dtype=np.int64)
    t = np.empty(n_off)
    sx = np.empty(max(n_p, 1))
    sy = np.empty(max(n_p, 1))
    new = np.empty((n_w, 2))
    new_k = np.empty(n_w, dtype=np.int64)
    new_weak = np.zeros(n_w, dtype=np.bool_)
    new_stop = np.zeros(n_w, dtype=np.bool_)
    for _ in range(max_steps):
        if not n_active:
            break
        for w in range(n_w):                 # each walker's step, from the state before
            if not active[w]:
                continue
            pa0 = pos[w, 0]
            pa1 = pos[w, 1]
            # the measure of each candidate heading: the share of the patch's points
            # with a match
            cnt = _ball(rp, pgrid, pa0, pa1, radius, buf)
            for h in range(n_off):
                kc[h] = (kd[w] + off_idx[h]) % n_grid
                t[h] = 0.0
            if cnt >= 3:
                for h in range(n_off):
                    t[h] = _hits(rs, rpx, rpy, ux[kc[h]], uy[kc[h]], buf, cnt) / cnt
            j = 0
            for h in range(1, n_off):
                if t[h] > t[j]:
                    j = h
            weak = t[j] < threshold
            stop = False
            if weak:
                stop = npend[w] >= patience
                j = centre
            kn = kc[j]
            u0 = ug[kn, 0]
            u1 = ug[kn, 1]
            q0 = pa0 + step * u0
            q1 = pa1 + step * u1
            # snap onto the boundary points: their mean in index order, else the nearest
            # within the radius, else the data ends
            cnt = _ball(pts, agrid, q0, q1, snap_r, buf)
            if cnt:
                for b in range(1, cnt):        # ascending (insertion: a few points)
                    v = buf[b]
                    e = b
                    while e > 0 and buf[e - 1] > v:
                        buf[e] = buf[e - 1]
                        e -= 1
                    buf[e] = v
                for b in range(cnt):
                    sx[b] = pts[buf[b], 0]
                    sy[b] = pts[buf[b], 1]
                qs0 = add_reduceat(sx, 0, cnt) / cnt
                qs1 = add_reduceat(sy, 0, cnt) / cnt
            else:
                i = _nearest_within(pts, agrid, q0, q1, radius)
                stop = stop or weak or i < 0
                if i >= 0:
                    qs0 = pts[i, 0]
                    qs1 = pts[i, 1]
                else:
                    qs0 = q0
                    qs1 = q1
            m0 = qs0 - pa0
            m1 = qs1 - pa1
            sl = np.hypot(m0, m1)
            stop = stop or sl < 0.25 * step or m0 * u0 + m1 * u1 < cos_turn * sl
            # a closed loop: back within half a step of the path before the last two
            # positions; or the partner's path after the start
            if not stop:
                stop = _near_any(vis[w], 0, nv[w] - 2, qs0, qs1, half2)
            if not stop:
                pw = w + n_go if w < n_go else w - n_go
                stop = _near_any(vis[pw], 1, nv[pw], qs0, qs1, half2)
            if not stop:
                stop = _near_any(stops, 0, stops.shape[0], qs0, qs1, stop_r2)
            new[w, 0] = qs0
            new[w, 1] = qs1
            new_k[w] = kn
            new_weak[w] = weak
            new_stop[w] = stop
        for w in range(n_w):                 # then every walker moves, or ends
            if not active[w]:
                continue
            if new_stop[w]:
                active[w] = False
                n_active -= 1
                continue
            pos[w, 0] = new[w, 0]
            pos[w, 1] = new[w, 1]
            kd[w] = new_k[w]
            vis[w, nv[w], 0] = new[w, 0]
            vis[w, nv[w], 1] = new[w, 1]
            nv[w] += 1
            if new_weak[w]:
                npend[w] += 1
            else:
                last_strong[w] = nv[w] - 1
                npend[w] = 0
            if nv[w] > max_steps:
                active[w] = False
                n_active -= 1
    # each seed's path: the backward walk reversed, the seed, the forward walk
    off = np.zeros(n_s + 1, dtype=np.int64)
    g = 0
    for s in range(n_s):
        n = 1
        if k0[s] >= 0:
            n += last_strong[g] + last_strong[g + n_go]
            g += 1
        off[s + 1] = off[s] + n
    out = np.empty((off[n_s], 2))
    g = 0
    for s in range(n_s):
        o = off[s]
        if k0[s] >= 0:
            b = g + n_go
            for v in range(last_strong[b], 0, -1):
                out[o, 0] = vis[b, v, 0]
                out[o, 1] = vis[b, v, 1]
                o += 1
        out[o, 0] = pts[i0[s], 0]
        out[o, 1] = pts[i0[s], 1]
        o += 1
        if k0[s] >= 0:
            for v in range(1, last_strong[g] + 1):
                out[o, 0] = vis[g, v, 0]
                out[o, 1] = vis[g, v, 1]
                o += 1
            g += 1
    return out, off
