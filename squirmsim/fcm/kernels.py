"""Numba kernels: Gaussian spreading onto the grid and volume averaging from it.

Every forcing term of a particle is a Gaussian times a low-order polynomial of
d = x - Y (model.md §8), so one pass over a particle's support deposits all of them:

    f_i += Delta (F_i - G_ij d_j / sD^2) + Theta (-S_ij d_j / sT^2 + H_i (d^2/sT^4 - 3/sT^2))

and one pass gathers V_i = ∫ u_i Delta and M_ij = ∫ ∂_j u_i Theta = ∫ u_i d_j Theta / sT^2
(integration by parts, so no velocity gradient is ever formed on the grid).

The Gaussians are separable: their values on the support are outer products of 1-D
tables computed once per particle and position.

Spreading is parallel over x-planes of the grid, each plane visiting its particles in
index order, so every grid value is summed in the same order whatever the thread count:
results are bit-identical for any number of threads. Gathering is parallel over blocks of
(particle, x-plane) items of the supports, balanced between threads.
A support wider than the box wraps onto itself, which sums the periodic images exactly.

Long kernels and long argument lists are Numba's constraint, not a design: a compiled
kernel takes every table as an array argument (no closures over them, no objects
without a jitclass), and a parallel loop's body stays in one function for Numba to
compile it as one (spread_idx, _gather_item, gather_planes and gather_moments are the
ones over 60 lines).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .lanes import line_moments4, line_strains4, line_sums4, spread_line4
from .prefetch import prefetch4


@njit(cache=True, parallel=True)
def gaussian_tables(Y, sigD, sigT, m, h, n, tabD, tabT, dist, start, sel, withT=True):
    """1-D tables per particle and axis: normalised Gaussians and signed distances, for the
    particles `sel` (the others' rows are left as they are); withT=False leaves tabT and
    dist alone (an engine that only averages velocities never reads them).

    tabD[p, a, j] = (2 pi sD^2)^(-1/2) exp(-d^2 / 2 sD^2) at node start[p, a] + j,
    d = dist[p, a, j] = (start + j) h_a - Y_a (unwrapped, so images are exact). Along a
    line the Gaussian is a product of two exponentials' powers (g_(j+1) = g_j A_j,
    A_(j+1) = A_j exp(-h^2/s^2)): three exponentials a table instead of one a node, to
    ~1e-15 relative (the tables were a third of a 12 550-tracer step's evaluation).
    """
    for e in prange(sel.size):
        p = sel[e]
        cD = 1.0 / math.sqrt(2.0 * math.pi * sigD[p] ** 2)
        cT = 1.0 / math.sqrt(2.0 * math.pi * sigT[p] ** 2)
        for a in range(3):
            ma = m[p, a]
            ic = int(math.floor(Y[p, a] / h[a] + 0.5))
            s = ic - ma
            start[p, a] = s
            d0 = s * h[a] - Y[p, a]
            _gaussian_line(tabD[p, a], cD, sigD[p], d0, h[a], 2 * ma + 1)
            if withT:
                for j in range(2 * ma + 1):
                    dist[p, a, j] = (s + j) * h[a] - Y[p, a]
                _gaussian_line(tabT[p, a], cT, sigT[p], d0, h[a], 2 * ma + 1)


@njit(cache=True, inline="always")
def _gaussian_line(out, c, sig, d0, h, n):
    """out[j] = c exp(-(d0 + j h)^2 / 2 sig^2), j < n, by the recurrence above."""
    i2 = 0.5 / (sig * sig)
    g = c * math.exp(-d0 * d0 * i2)
    A = math.exp(-(2.0 * d0 * h + h * h) * i2)
    B = math.exp(-2.0 * h * h * i2)
    for j in range(n):
        out[j] = g
        g *= A
        A *= B


@njit(cache=True)
def plane_lists(start, m, nx):
    """For each x-plane, the (particle, x-offset) pairs whose support covers it, in particle order."""
    N = start.shape[0]
    counts = np.zeros(nx + 1, np.int64)
    for p in range(N):
        for j in range(2 * m[p, 0] + 1):
            counts[(start[p, 0] + j) % nx + 1] += 1
    for i in range(nx):
        counts[i + 1] += counts[i]
    fill = counts[:-1].copy()
    part = np.empty(counts[nx], np.int64)
    offs = np.empty(counts[nx], np.int64)
    for p in range(N):
        for j in range(2 * m[p, 0] + 1):
            ix = (start[p, 0] + j) % nx
            part[fill[ix]] = p
            offs[fill[ix]] = j
            fill[ix] += 1
    return counts, part, offs


@njit(cache=True)
def nonzero_rows(A):
    """np.any(A != 0, axis=1) of a 2-D array, in one pass that stops at a row's first
    nonzero (no temporary boolean array: eleven calls a fast step on every particle's row)."""
    out = np.zeros(A.shape[0], np.bool_)
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            if A[i, j] != 0.0:
                out[i] = True
                break
    return out


@njit(cache=True)
def stable_order(keys, nkeys):
    """np.argsort(keys, kind="stable") of integer keys in [0, nkeys), by counting: O(N + nkeys).
    A key outside that range is refused (the loops index without bounds checks)."""
    for k in keys:
        if k < 0 or k >= nkeys:
            raise ValueError("stable_order: a key outside [0, nkeys)")
    start = np.zeros(nkeys + 1, np.int64)
    for k in keys:
        start[k + 1] += 1
    for c in range(nkeys):
        start[c + 1] += start[c]
    order = np.empty(keys.size, np.int64)
    for i in range(keys.size):
        order[start[keys[i]]] = i
        start[keys[i]] += 1
    return order


@njit(cache=True, parallel=True)
def spread_idx(out, ptr, part, offs, idx, m, tabD, tabT, dist, sigD, sigT, F, G, S, H, useD, useG, useT):
    """`spread` with the supports' grid indices from index_tables (no modulo in the loops):
    the same sums in the same order, so the same bits."""
    nx = out.shape[1]
    for ix in prange(nx):
        for e in range(ptr[ix], ptr[ix + 1]):
            p = part[e]
            if not (useD[p] or useG[p] or useT[p]):
                continue  # nothing to spread (e.g. an unforced tracer): its zeros change no sum
            jx = offs[e]
            dx = dist[p, 0, jx]
            gDx = tabD[p, 0, jx]
            gTx = tabT[p, 0, jx]
            iD2 = 1.0 / sigD[p] ** 2
            iT2 = 1.0 / sigT[p] ** 2
            F0, F1, F2 = F[p, 0], F[p, 1], F[p, 2]
            # grad-Delta coefficient: -G d / sD^2, linear in d: constant part (x) + y, z parts
            g00 = G[p, 0, 0] * iD2
            g01 = G[p, 0, 1] * iD2
            g02 = G[p, 0, 2] * iD2
            g11 = G[p, 1, 1] * iD2
            g12 = G[p, 1, 2] * iD2
            g22 = G[p, 2, 2] * iD2
            s00 = S[p, 0, 0] * iT2
            s01 = S[p, 0, 1] * iT2
            s02 = S[p, 0, 2] * iT2
            s11 = S[p, 1, 1] * iT2
            s12 = S[p, 1, 2] * iT2
            s22 = S[p, 2, 2] * iT2
            H0, H1, H2 = H[p, 0], H[p, 1], H[p, 2]
            iT4 = iT2 * iT2
            my = m[p, 1]
            mz = m[p, 2]
            uD = useD[p]
            uG = useG[p]
            uT = useT[p]
            for jy in range(2 * my + 1):
                iy = idx[p, 1, jy]
                dy = dist[p, 1, jy]
                gDxy = gDx * tabD[p, 1, jy]
                gTxy = gTx * tabT[p, 1, jy]
                for jz in range(2 * mz + 1):
                    iz = idx[p, 2, jz]
                    dz = dist[p, 2, jz]
                    f0 = 0.0
                    f1 = 0.0
                    f2 = 0.0
                    if uD or uG:
                        gD = gDxy * tabD[p, 2, jz]
                        if uD:
                            f0 += gD * F0
                            f1 += gD * F1
                            f2 += gD * F2
                        if uG:
                            f0 -= gD * (g00 * dx + g01 * dy + g02 * dz)
                            f1 -= gD * (g01 * dx + g11 * dy + g12 * dz)
                            f2 -= gD * (g02 * dx + g12 * dy + g22 * dz)
                    if uT:
                        gT = gTxy * tabT[p, 2, jz]
                        lap = (dx * dx + dy * dy + dz * dz) * iT4 - 3.0 * iT2
                        f0 += gT * (H0 * lap - (s00 * dx + s01 * dy + s02 * dz))
                        f1 += gT * (H1 * lap - (s01 * dx + s11 * dy + s12 * dz))
                        f2 += gT * (H2 * lap - (s02 * dx + s12 * dy + s22 * dz))
                    out[0, ix, iy, iz] += f0
                    out[1, ix, iy, iz] += f1
                    out[2, ix, iy, iz] += f2


@njit(cache=True, parallel=True)
def spread_lanes(w, ptr, part, offs, idx, m, tabD, tabT, dist, sigD, sigT, F, G, S, H, useD, useG, useT):
    """spread_idx into the interleaved force density w (x, y, z, 4; zero on entry; its
    components planar again by deinterleave_components), each z-line's three sums in
    four lanes (lanes.spread_line4): the same operations in the same order at every point,
    so the same bits."""
    nx = w.shape[0]
    for ix in prange(nx):
        coef = np.zeros((8, 4))  # F, Gx, Gy, Gz, Sx, Sy, Sz, H: the fourth lane stays zero
        for e in range(ptr[ix], ptr[ix + 1]):
            p = part[e]
            if not (useD[p] or useG[p] or useT[p]):
                continue
            jx = offs[e]
            dx = dist[p, 0, jx]
            gDx = tabD[p, 0, jx]
            gTx = tabT[p, 0, jx]
            iD2 = 1.0 / sigD[p] ** 2
            iT2 = 1.0 / sigT[p] ** 2
            iT4 = iT2 * iT2
            for c in range(3):
                coef[0, c] = F[p, c]
                coef[7, c] = H[p, c]
                for a in range(3):
                    # spread_idx's g_ab, s_ab: the upper triangle's entry for both (a, b) and (b, a)
                    coef[1 + a, c] = G[p, min(a, c), max(a, c)] * iD2
                    coef[4 + a, c] = S[p, min(a, c), max(a, c)] * iT2
            for jy in range(2 * m[p, 1] + 1):
                spread_line4(
                    w, ix, idx[p, 1, jy], idx, tabD, tabT, dist, p, 2 * m[p, 2] + 1, coef, useD[p], useG[p], useT[p],
                    gDx * tabD[p, 1, jy], gTx * tabT[p, 1, jy], dx, dist[p, 1, jy], iT2, iT4,
                )  # fmt: skip


@njit(cache=True, parallel=True)
def deinterleave_components(w, out):
    """out[c, i, j, k] = w[i, j, k, c]: interleave_components undone (the fourth lane dropped)."""
    for i in prange(w.shape[0]):
        for j in range(w.shape[1]):
            for k in range(w.shape[2]):
                for c in range(3):
                    out[c, i, j, k] = w[i, j, k, c]


@njit(cache=True, parallel=True)
def project_stokes(fh, kx, ky, kz, green):
    """In place: f̂ -> û = (I - k̂k̂) f̂ / (eta k^2); green = 1/(eta k^2), zero at k=0 and Nyquist."""
    nx, ny, nzh = fh.shape[1], fh.shape[2], fh.shape[3]
    for i in prange(nx):
        for j in range(ny):
            for l in range(nzh):
                g = green[i, j, l]
                if g == 0.0:
                    fh[0, i, j, l] = 0.0
                    fh[1, i, j, l] = 0.0
                    fh[2, i, j, l] = 0.0
                    continue
                k0 = kx[i]
                k1 = ky[j]
                k2 = kz[l]
                k2inv = 1.0 / (k0 * k0 + k1 * k1 + k2 * k2)
                a = fh[0, i, j, l]
                b = fh[1, i, j, l]
                c = fh[2, i, j, l]
                kf = (k0 * a + k1 * b + k2 * c) * k2inv
                fh[0, i, j, l] = (a - k0 * kf) * g
                fh[1, i, j, l] = (b - k1 * kf) * g
                fh[2, i, j, l] = (c - k2 * kf) * g


@njit(cache=True, parallel=True)
def truncate_spectrum(fine, coarse, cz, factor):
    """coarse = factor x the modes of `fine` (r2c layout) that the coarse grid holds.

    Modes are matched by wavenumber; the coarse grid's Nyquist modes are zeroed (their
    partners are not on it), which keeps the k_z = 0 plane Hermitian.
    """
    nx, ny = fine.shape[1], fine.shape[2]
    cx, cy, czh = coarse.shape[1], coarse.shape[2], coarse.shape[3]
    nyq_z = czh - 1 if cz % 2 == 0 else -1
    for ip in prange(cx):
        i = np.int64(ip)  # prange's index is unsigned: i - cx would be a float
        ki = i if i < (cx + 1) // 2 else i - cx
        nyq_x = cx % 2 == 0 and i == cx // 2
        fi = ki % nx
        for j in range(cy):
            kj = j if j < (cy + 1) // 2 else j - cy
            nyq_y = cy % 2 == 0 and j == cy // 2
            fj = kj % ny
            for l in range(czh):
                if nyq_x or nyq_y or l == nyq_z:
                    for c in range(3):
                        coarse[c, i, j, l] = 0.0
                else:
                    for c in range(3):
                        coarse[c, i, j, l] = factor * fine[c, fi, fj, l]


@njit(cache=True, parallel=True)
def axpy(y, alpha, x):
    """y += alpha x over a whole grid field, in parallel (memory-bound)."""
    yf = y.reshape(-1)
    xf = x.reshape(-1)
    for i in prange(yf.size):
        yf[i] += alpha * xf[i]


@njit(cache=True, parallel=True)
def zero(y):
    yf = y.reshape(-1)
    for i in prange(yf.size):
        yf[i] = 0.0


@njit(cache=True)
def wrap_into_box(Y, box):
    """Y modulo the box edges, as np.mod(Y, box) gives it to the bit: a float's % in Numba
    is Python's (fmod, then the edge added where the signs differ; -1e-17 wraps onto the
    edge itself, -0.0 to +0.0). A coordinate already inside, 0 < y < L, is its own
    remainder (fmod is exact), so only the others pay for fmod's libm call."""
    out = np.empty(Y.shape)
    for i in range(Y.shape[0]):
        for c in range(3):
            y = Y[i, c]
            out[i, c] = y if 0.0 < y < box[c] else y % box[c]
    return out


@njit(cache=True)
def plane_items(m, N):
    """Work items of a gather: one per (particle, x-offset of its support), in particle order.

    A squirmer's support is ~100x a tracer's; items of one x-plane each balance the
    threads whatever the mix, and summing a particle's items in order keeps the result
    independent of the thread count.
    """
    n = 0
    for p in range(N):
        n += 2 * m[p, 0] + 1
    ip = np.empty(n, np.int64)
    jx = np.empty(n, np.int64)
    k = 0
    for p in range(N):
        for j in range(2 * m[p, 0] + 1):
            ip[k] = p
            jx[k] = j
            k += 1
    return ip, jx


@njit(cache=True, parallel=True)
def index_tables(start, m, n, idx, sel):
    """idx[p, a, j] = (start[p, a] + j) mod n[a] for p in sel: grid indices of the supports
    (no modulo in hot loops)."""
    for e in prange(sel.size):
        p = sel[e]
        for a in range(3):
            for j in range(2 * m[p, a] + 1):
                idx[p, a, j] = (start[p, a] + j) % n[a]


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def _line(u0s, u1s, u2s, b0s, b1s, b2s, useb, tz, sz, dz, nV, nM, line_out):
    """One z-line of a support (contiguous slices): sums of u Δz, u Θz, u dz Θz.

    Reassociated (SIMD); the order is fixed by the compiled code, not by the threads.
    Called with literal flags, so each combination compiles to its own branch-free loop.
    """
    lv0 = 0.0
    lv1 = 0.0
    lv2 = 0.0
    la0 = 0.0
    la1 = 0.0
    la2 = 0.0
    lc0 = 0.0
    lc1 = 0.0
    lc2 = 0.0
    for ljz in range(tz.size):
        lu0 = np.float64(u0s[ljz])
        lu1 = np.float64(u1s[ljz])
        lu2 = np.float64(u2s[ljz])
        if useb:
            lu0 += b0s[ljz]
            lu1 += b1s[ljz]
            lu2 += b2s[ljz]
        if nV:
            lg = tz[ljz]
            lv0 += lg * lu0
            lv1 += lg * lu1
            lv2 += lg * lu2
        if nM:
            lw = sz[ljz]
            lwz = lw * dz[ljz]
            la0 += lu0 * lw
            la1 += lu1 * lw
            la2 += lu2 * lw
            lc0 += lu0 * lwz
            lc1 += lu1 * lwz
            lc2 += lu2 * lwz
    line_out[0] = lv0
    line_out[1] = lv1
    line_out[2] = lv2
    line_out[3] = la0
    line_out[4] = la1
    line_out[5] = la2
    line_out[6] = lc0
    line_out[7] = lc1
    line_out[8] = lc2


@njit(cache=True, inline="always")
def _line_any(u0s, u1s, u2s, b0s, b1s, b2s, useb, tz, sz, dz, nV, nM, line_out):
    if useb:
        if nV and nM:
            _line(u0s, u1s, u2s, b0s, b1s, b2s, True, tz, sz, dz, True, True, line_out)
        elif nV:
            _line(u0s, u1s, u2s, b0s, b1s, b2s, True, tz, sz, dz, True, False, line_out)
        else:
            _line(u0s, u1s, u2s, b0s, b1s, b2s, True, tz, sz, dz, False, True, line_out)
    else:
        if nV and nM:
            _line(u0s, u1s, u2s, b0s, b1s, b2s, False, tz, sz, dz, True, True, line_out)
        elif nV:
            _line(u0s, u1s, u2s, b0s, b1s, b2s, False, tz, sz, dz, True, False, line_out)
        else:
            _line(u0s, u1s, u2s, b0s, b1s, b2s, False, tz, sz, dz, False, True, line_out)


_GATHER_BLOCK = 8


@njit(cache=True, inline="always")
def _gather_item(
    u,
    b,
    useb,
    k,
    items_p,
    items_jx,
    idx,
    m,
    tabD,
    tabT,
    dist,
    sigT,
    needV,
    needM,
    part,
    acc,
    line,
    w0,
    w1,
    w2,
    x0,
    x1,
    x2,
    row,
):
    """Sums of one plane item of gather_planes into part[row] (scratch arrays from the caller)."""
    p = items_p[k]
    nV = needV[p]
    nM = needM[p]
    if not (nV or nM):
        return
    jx = items_jx[k]
    iT2 = 1.0 / sigT[p] ** 2
    ix = idx[p, 0, jx]
    dx = dist[p, 0, jx]
    gDx = tabD[p, 0, jx]
    gTx = tabT[p, 0, jx] * iT2
    wz = 2 * m[p, 2] + 1
    izs = idx[p, 2, :wz]
    tz = tabD[p, 2, :wz]
    sz = tabT[p, 2, :wz]
    dz = dist[p, 2, :wz]
    for c in range(12):
        acc[c] = 0.0
    iz0 = izs[0]
    contiguous = iz0 + wz <= u.shape[3] and izs[wz - 1] == iz0 + wz - 1
    # a wrapped line is copied out first (rare: a support across the box edge)
    v0 = w0[:wz]
    v1 = w1[:wz]
    v2 = w2[:wz]
    y0 = x0[:wz]
    y1 = x1[:wz]
    y2 = x2[:wz]
    for jy in range(2 * m[p, 1] + 1):
        iy = idx[p, 1, jy]
        dy = dist[p, 1, jy]
        if contiguous:
            _line_any(
                u[0, ix, iy, iz0 : iz0 + wz],
                u[1, ix, iy, iz0 : iz0 + wz],
                u[2, ix, iy, iz0 : iz0 + wz],
                b[0, ix, iy, iz0 : iz0 + wz],
                b[1, ix, iy, iz0 : iz0 + wz],
                b[2, ix, iy, iz0 : iz0 + wz],
                useb,
                tz,
                sz,
                dz,
                nV,
                nM,
                line,
            )
        else:
            for jz in range(wz):
                v0[jz] = u[0, ix, iy, izs[jz]]
                v1[jz] = u[1, ix, iy, izs[jz]]
                v2[jz] = u[2, ix, iy, izs[jz]]
                if useb:
                    y0[jz] = b[0, ix, iy, izs[jz]]
                    y1[jz] = b[1, ix, iy, izs[jz]]
                    y2[jz] = b[2, ix, iy, izs[jz]]
            _line_any(v0, v1, v2, y0, y1, y2, useb, tz, sz, dz, nV, nM, line)
        gD = gDx * tabD[p, 1, jy]
        gT = gTx * tabT[p, 1, jy]
        acc[0] += gD * line[0]
        acc[1] += gD * line[1]
        acc[2] += gD * line[2]
        for c in range(3):
            acc[3 + 3 * c] += gT * line[3 + c] * dx
            acc[4 + 3 * c] += gT * line[3 + c] * dy
            acc[5 + 3 * c] += gT * line[6 + c]
    for c in range(12):
        part[row, c] = acc[c]


@njit(cache=True)
def _selected_items(first, needV, needM):
    """The plane items (indices into items_p) of the particles that need a value, in order."""
    N = first.size - 1
    count = 0
    for p in range(N):
        if needV[p] or needM[p]:
            count += first[p + 1] - first[p]
    sel = np.empty(count, np.int64)
    k_out = 0
    for p in range(N):
        if needV[p] or needM[p]:
            for k in range(first[p], first[p + 1]):
                sel[k_out] = k
                k_out += 1
    return sel


@njit(cache=True)
def _widest_z_support(m):
    """The longest z-line of any support (at least 1): the gathers' scratch length."""
    wmax = 1
    for p in range(m.shape[0]):
        wmax = max(wmax, 2 * m[p, 2] + 1)
    return wmax


@njit(cache=True, parallel=True)
def gather_planes(u, b, useb, items_p, items_jx, idx, m, tabD, tabT, dist, sigT, needV, needM, dV, V, M):
    """`gather` (of u, or of u + b when useb) parallel over plane items (see plane_items).

    idx from index_tables. M_ij = Σ u_i d_j Θ / sT^2: per z-line the sums of u Θ and
    u dz Θ, times dx and dy (constant on the line) outside the line.
    """
    # the items of the particles that need a value (a particle's items are contiguous)
    N = V.shape[0]
    n_all = items_p.size
    first = np.zeros(N + 1, np.int64)
    for k in range(n_all):
        first[items_p[k] + 1] += 1
    for p in range(N):
        first[p + 1] += first[p]
    # one definition each of what the prange body reads: with a name re-bound in loops
    # before it (n, wmax), the parfor read a stale binding on Python 3.10 (w0 too short,
    # written past its end: heap corruption; tests/test_api.py crashed there)
    sel = _selected_items(first, needV, needM)
    n = sel.size
    part = np.zeros((n, 12))
    wmax = _widest_z_support(m)
    # Blocks of items: scratch arrays are made once a block, not once an item (a tenth of
    # a gather at the paper's grid: docs/performance.md). Each item's sums are as before, so the bits are too.
    nblk = (n + _GATHER_BLOCK - 1) // _GATHER_BLOCK
    for kb in prange(nblk):
        acc = np.zeros(12)
        line = np.zeros(9)
        w0 = np.empty(wmax, u.dtype)
        w1 = np.empty(wmax, u.dtype)
        w2 = np.empty(wmax, u.dtype)
        x0 = np.empty(wmax, b.dtype)
        x1 = np.empty(wmax, b.dtype)
        x2 = np.empty(wmax, b.dtype)
        for ks in range(kb * _GATHER_BLOCK, min(n, (kb + 1) * _GATHER_BLOCK)):
            _gather_item(
                u,
                b,
                useb,
                sel[ks],
                items_p,
                items_jx,
                idx,
                m,
                tabD,
                tabT,
                dist,
                sigT,
                needV,
                needM,
                part,
                acc,
                line,
                w0,
                w1,
                w2,
                x0,
                x1,
                x2,
                ks,
            )
    # sum each particle's items in order, one particle per thread (rows of part follow sel)
    rows = np.zeros(N + 1, np.int64)
    for p in range(N):
        rows[p + 1] = rows[p] + (first[p + 1] - first[p] if (needV[p] or needM[p]) else 0)
    for p in prange(N):
        total = np.zeros(12)
        for k in range(rows[p], rows[p + 1]):
            for c in range(12):
                total[c] += part[k, c]
        for c in range(3):
            V[p, c] = total[c] * dV
        for a in range(3):
            for c in range(3):
                M[p, a, c] = total[3 + 3 * a + c] * dV


@njit(cache=True, inline="always")
def _prefetch_line(u, b, useb, idx, p, wy, wz, line):
    """Prefetch the z-line `line` (jx * wy + jy) of particle p's support: its first and last
    points, so both cache lines a short line may straddle, in each component."""
    jx = line // wy
    ix = idx[p, 0, jx]
    iy = idx[p, 1, line - jx * wy]
    z0 = idx[p, 2, 0]
    z1 = idx[p, 2, wz - 1]
    for c in range(3):
        prefetch4(u, c, ix, iy, z0)
        prefetch4(u, c, ix, iy, z1)
        if useb:
            prefetch4(b, c, ix, iy, z0)
            prefetch4(b, c, ix, iy, z1)


@njit(cache=True, inline="always")
def _line_into_plane(ya, tabT, dist, p, jy, t0, t1, t2, z0, z1, z2):
    """A z-line's Θ sums into its x-plane's (gather_moments): (u_i Θ) summed over the line,
    times Θy and Θy dy; (u_i Θ dz) times Θy."""
    ty = tabT[p, 1, jy]
    dy = dist[p, 1, jy]
    ya[0] += ty * t0
    ya[1] += ty * t1
    ya[2] += ty * t2
    ya[3] += ty * dy * t0
    ya[4] += ty * dy * t1
    ya[5] += ty * dy * t2
    ya[6] += ty * z0
    ya[7] += ty * z1
    ya[8] += ty * z2


@njit(cache=True, inline="always")
def _plane_into_sums(acc, y0, y1, y2, ya, tabD, tabT, dist, iT2, p, jx, nM):
    """An x-plane's sums into V's three and, where nM, M's nine (gather_moments)."""
    gx = tabD[p, 0, jx]
    acc[0] += gx * y0
    acc[1] += gx * y1
    acc[2] += gx * y2
    if nM:
        tx = tabT[p, 0, jx] * iT2
        dx = dist[p, 0, jx]
        for c in range(3):
            acc[3 + 3 * c] += tx * dx * ya[c]
            acc[4 + 3 * c] += tx * ya[3 + c]
            acc[5 + 3 * c] += tx * ya[6 + c]


@njit(cache=True, inline="always")
def _store_moments(acc, dV, V, M, p):
    for c in range(3):
        V[p, c] = acc[c] * dV
    for a in range(3):
        for c in range(3):
            M[p, a, c] = acc[3 + 3 * a + c] * dV


@njit(cache=True, parallel=True)
def gather_moments(u, b, useb, sel, idx, m, tabD, tabT, dist, sigT, needV, needM, dV, V, M, ahead=0):
    """Where needV[p], V_p = ∫ (u [+ b]) Δ_p (else 0), and where needM[p], M_p,ij =
    ∫ ∂_j u_i Θ_p, for the particles `sel`, parallel over them, in that order (a fixed
    order inside each particle: bits independent of the thread count and of `sel`'s order).

    Against gather_planes' plane items: no scratch for the particles left out (the fast
    method's squirmers, 17³ points each on 72³: ~25 % less for V and M), and no per-line
    overhead on small supports (its 1255 tracers, 9³ points each: about half for V,
    visited by their supports' first plane so that neighbours share cache lines); caches
    flushed before each, benchmarks/fast_kernels.py.

    ahead > 0: each z-line of a support (of u, and of b if used) is prefetched that many
    lines before it is read (fcm.prefetch; the sums are untouched, so the same bits), for
    supports that are not in cache: few particles on a large grid (`prefetch_lines`).
    """
    for e in prange(sel.size):
        p = sel[e]
        nV = needV[p]
        nM = needM[p]
        iT2 = 1.0 / sigT[p] ** 2
        wx = 2 * m[p, 0] + 1
        wy = 2 * m[p, 1] + 1
        wz = 2 * m[p, 2] + 1
        for line in range(min(ahead, wx * wy)):
            _prefetch_line(u, b, useb, idx, p, wy, wz, line)
        acc = np.zeros(12)
        ya = np.zeros(9)
        for jx in range(wx):
            ix = idx[p, 0, jx]
            for c in range(9):
                ya[c] = 0.0
            y0 = 0.0
            y1 = 0.0
            y2 = 0.0
            for jy in range(wy):
                if ahead > 0 and jx * wy + jy + ahead < wx * wy:
                    _prefetch_line(u, b, useb, idx, p, wy, wz, jx * wy + jy + ahead)
                iy = idx[p, 1, jy]
                l0 = 0.0
                l1 = 0.0
                l2 = 0.0
                t0 = 0.0
                t1 = 0.0
                t2 = 0.0
                z0 = 0.0
                z1 = 0.0
                z2 = 0.0
                for jz in range(wz):
                    iz = idx[p, 2, jz]
                    a0 = np.float64(u[0, ix, iy, iz])
                    a1 = np.float64(u[1, ix, iy, iz])
                    a2 = np.float64(u[2, ix, iy, iz])
                    if useb:
                        a0 += b[0, ix, iy, iz]
                        a1 += b[1, ix, iy, iz]
                        a2 += b[2, ix, iy, iz]
                    if nV:
                        g = tabD[p, 2, jz]
                        l0 += g * a0
                        l1 += g * a1
                        l2 += g * a2
                    if nM:
                        w = tabT[p, 2, jz]
                        wd = w * dist[p, 2, jz]
                        t0 += w * a0
                        t1 += w * a1
                        t2 += w * a2
                        z0 += wd * a0
                        z1 += wd * a1
                        z2 += wd * a2
                gy = tabD[p, 1, jy]
                y0 += gy * l0
                y1 += gy * l1
                y2 += gy * l2
                if nM:
                    _line_into_plane(ya, tabT, dist, p, jy, t0, t1, t2, z0, z1, z2)
            _plane_into_sums(acc, y0, y1, y2, ya, tabD, tabT, dist, iT2, p, jx, nM)
        _store_moments(acc, dV, V, M, p)


@njit(cache=True, parallel=True)
def gather_moments_lanes(w, sel, idx, m, tabD, tabT, dist, sigT, needV, needM, dV, V, M):
    """gather_moments from the interleaved flow w (interleave_components), each z-line's nine
    sums in three vector chains (lanes.line_moments4): the same products summed in the same
    order, so V and M bit for bit gather_moments'; where a particle needs no V its Δ chain
    is not summed (lanes.line_strains4), where it needs no M its Θ chains are summed and
    dropped, as gather_moments' zeros leave its V (M) zero.

    No prefetch: a line is one contiguous run here, which the hardware's prefetch follows
    (gather_moments' prefetch 1, 2 or 4 lines ahead cost 1.01-1.15x on phi_5's captured
    calls, 1 and 2 threads)."""
    for e in prange(sel.size):
        p = sel[e]
        nV = needV[p]
        nM = needM[p]
        iT2 = 1.0 / sigT[p] ** 2
        wx = 2 * m[p, 0] + 1
        wy = 2 * m[p, 1] + 1
        wz = 2 * m[p, 2] + 1
        acc = np.zeros(12)
        ya = np.zeros(9)
        for jx in range(wx):
            ix = idx[p, 0, jx]
            for c in range(9):
                ya[c] = 0.0
            y0 = 0.0
            y1 = 0.0
            y2 = 0.0
            for jy in range(wy):
                iy = idx[p, 1, jy]
                if nV:
                    l0, l1, l2, _, t0, t1, t2, _, z0, z1, z2, _ = line_moments4(w, ix, iy, idx, tabD, tabT, dist, p, wz)
                else:
                    t0, t1, t2, _, z0, z1, z2, _ = line_strains4(w, ix, iy, idx, tabT, dist, p, wz)
                    l0 = l1 = l2 = 0.0
                if nV:
                    gy = tabD[p, 1, jy]
                    y0 += gy * l0
                    y1 += gy * l1
                    y2 += gy * l2
                if nM:
                    _line_into_plane(ya, tabT, dist, p, jy, t0, t1, t2, z0, z1, z2)
            _plane_into_sums(acc, y0, y1, y2, ya, tabD, tabT, dist, iT2, p, jx, nM)
        _store_moments(acc, dV, V, M, p)


@njit(cache=True, parallel=True)
def interleave_components(u, b, useb, w):
    """w[i, j, k, c] = u[c, i, j, k] (+ b[c, i, j, k], in float64 as the gathers add them),
    w[..., 3] = 0: the three components side by side at each point, for gather_velocities."""
    for i in prange(u.shape[1]):
        for j in range(u.shape[2]):
            for k in range(u.shape[3]):
                for c in range(3):
                    if useb:
                        w[i, j, k, c] = np.float64(u[c, i, j, k]) + b[c, i, j, k]
                    else:
                        w[i, j, k, c] = u[c, i, j, k]
                w[i, j, k, 3] = 0.0


@njit(cache=True, parallel=True)
def gather_velocities(w, sel, idx, m, tabD, dV, V):
    """V_p = ∫ u Δ_p of the particles `sel`, parallel over them, from the interleaved flow w
    (interleave_components): gather_moments without the moments, bit for bit its V (the
    same products summed in the same order), each z-line's three sums in one vector chain
    (lanes.line_sums4): 0.5x the scalar loop on the fast method's 12 550 tracers (9³ points
    each on 72³; benchmarks/results/four_lanes_2026-12-25.txt).
    """
    for e in prange(sel.size):
        p = sel[e]
        wx = 2 * m[p, 0] + 1
        wy = 2 * m[p, 1] + 1
        wz = 2 * m[p, 2] + 1
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for jx in range(wx):
            ix = idx[p, 0, jx]
            y0 = 0.0
            y1 = 0.0
            y2 = 0.0
            for jy in range(wy):
                l0, l1, l2, _ = line_sums4(w, ix, idx[p, 1, jy], idx, tabD, p, wz)
                gy = tabD[p, 1, jy]
                y0 += gy * l0
                y1 += gy * l1
                y2 += gy * l2
            gx = tabD[p, 0, jx]
            s0 += gx * y0
            s1 += gx * y1
            s2 += gx * y2
        V[p, 0] = s0 * dV
        V[p, 1] = s1 * dV
        V[p, 2] = s2 * dV
