"""Four-lane line sums for the gathers and spreads (LLVM vector arithmetic, from Numba).

A tracer's velocity is a sum over its support of g_x g_y g_z u_c: per z-line, three
chains l_c = g_0 u_c(0) + g_1 u_c(1) + ..., one per component. Numba compiles each chain
to scalar code, ~20 instructions a point with its three loads from three component
planes and their conversions. With the three components side by side at each grid point
(a fourth, zero, pads a point to 16 bytes of float32), one vector load, one conversion,
one multiply and one add do a point's three chains at once, in four lanes. Each lane
adds the same products in the same order as the scalar chain (no fused multiply-add,
no reassociation), so the sums, and their bits, are unchanged. The squirmers' gathers
(V and M) sum three chains a line, with the weights g_z (Δ), t_z and t_z d_z (Θ):
line_moments4; the spread adds a point's three force components at once: spread_line4.

Numba's cache keys a kernel on the contents of its own file: after a change to this
module, clear squirmsim/fcm/__pycache__/kernels.*, or the kernels of kernels.py cached
before it keep the old code.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

LANES = 4
_I32 = ir.IntType(32)


def _splat(builder, x, vty):
    v = builder.insert_element(ir.Constant(vty, ir.Undefined), x, ir.Constant(_I32, 0))
    mask = ir.Constant(ir.VectorType(_I32, LANES), [0] * LANES)
    return builder.shuffle_vector(v, ir.Constant(vty, ir.Undefined), mask)


def _flow_field(w):
    return isinstance(w, types.Array) and w.ndim == 4 and w.dtype in (types.float32, types.float64)


def _item_pointer(context, builder, signature, args, k, indices):
    """A pointer to args[k][indices] (an array argument; indices in range)."""
    ary = context.make_array(signature.args[k])(context, builder, args[k])
    return cgutils.get_item_pointer(context, builder, signature.args[k], ary, indices, wraparound=False)


def _open_loop(builder, intp, name):
    """A loop over j = 0, 1, ... entered here: (entry block, loop block, exit block, j)."""
    entry = builder.basic_block
    loop = builder.append_basic_block(f"{name}.loop")
    done = builder.append_basic_block(f"{name}.done")
    builder.branch(loop)
    builder.position_at_end(loop)
    j = builder.phi(intp)
    j.add_incoming(ir.Constant(intp, 0), entry)
    return entry, loop, done, j


def _close_loop(builder, intp, loop, done, j, n):
    """The loop's step and test (j + 1 < n: the body runs at least once); continues after it."""
    j1 = builder.add(j, ir.Constant(intp, 1))
    j.add_incoming(j1, loop)
    builder.cbranch(builder.icmp_signed("<", j1, n), loop, done)
    builder.position_at_end(done)


def _emit_line(context, builder, signature, args, tables, chains, weights):
    """The loop over a z-line shared by the intrinsics: args (w, ix, iy, idx, *tables, p, n);
    weights(builder, j, rows) gives the `chains` scalar weights at point j from the rows
    [table[p, 2, :] of each table]. Returns the chains' four-lane sums, as LLVM values."""
    wty = signature.args[0]
    intp = context.get_value_type(types.intp)
    k_p, k_n = 4 + tables, 5 + tables
    ixv, iyv, pv, nv = (context.cast(builder, args[i], signature.args[i], types.intp) for i in (1, 2, k_p, k_n))
    zero, two = ir.Constant(intp, 0), ir.Constant(intp, 2)

    def pointer(k, indices):
        return _item_pointer(context, builder, signature, args, k, indices)

    row = pointer(0, [ixv, iyv, zero, zero])
    zrow = pointer(3, [pv, two, zero])
    rows = [pointer(4 + t, [pv, two, zero]) for t in range(tables)]
    single = wty.dtype == types.float32
    vd = ir.VectorType(ir.DoubleType(), LANES)
    vw = ir.VectorType(context.get_value_type(wty.dtype), LANES)
    entry, loop, done, j = _open_loop(builder, intp, "lanes")
    accs = [builder.phi(vd) for _ in range(chains)]
    for acc in accs:
        acc.add_incoming(ir.Constant(vd, [0.0] * LANES), entry)
    ws = weights(builder, j, rows)
    iz = builder.load(builder.gep(zrow, [j]))
    at = builder.bitcast(builder.gep(row, [builder.mul(iz, ir.Constant(intp, LANES))]), vw.as_pointer())
    # aligned to its element only: a grid point is 16 bytes (float32) or 32 (float64)
    # from the array's start, which NumPy aligns to 16 at least
    x = builder.load(at, align=4 if single else 8)
    if single:
        x = builder.fpext(x, vd)
    nxt = [builder.fadd(acc, builder.fmul(_splat(builder, g, vd), x)) for acc, g in zip(accs, ws)]
    for acc, v in zip(accs, nxt):
        acc.add_incoming(v, loop)
    _close_loop(builder, intp, loop, done, j, nv)
    return nxt


def _lanes_of(context, builder, signature, sums):
    vals = [builder.extract_element(v, ir.Constant(_I32, c)) for v in sums for c in range(LANES)]
    return context.make_tuple(builder, signature.return_type, vals)


@intrinsic
def line_sums4(typingctx, w, ix, iy, idx, tab, p, n):
    """(l_0, l_1, l_2, l_3): l_c = sum over j < n of tab[p, 2, j] * w[ix, iy, idx[p, 2, j], c],
    added in the order j = 0, 1, ..., n - 1, in float64. w: (nx, ny, nz, 4) float32 or float64,
    C-contiguous; indices in range, n >= 1 (nothing is checked: the caller's tables are)."""
    if not _flow_field(w):
        return None
    sig = types.UniTuple(types.float64, LANES)(w, ix, iy, idx, tab, p, n)

    def codegen(context, builder, signature, args):
        def weights(builder, j, rows):
            return [builder.load(builder.gep(rows[0], [j]))]

        return _lanes_of(context, builder, signature, _emit_line(context, builder, signature, args, 1, 1, weights))

    return sig, codegen


@intrinsic
def line_moments4(typingctx, w, ix, iy, idx, tabD, tabT, dist, p, n):
    """line_sums4's three chains of gather_moments' z-lines, 12 values: the sums of
    g_j w_c (g = tabD[p, 2, j]), of t_j w_c and of (t_j d_j) w_c (t = tabT[p, 2, j],
    d = dist[p, 2, j]), each over j in order, in four lanes."""
    if not _flow_field(w):
        return None
    sig = types.UniTuple(types.float64, 3 * LANES)(w, ix, iy, idx, tabD, tabT, dist, p, n)

    def codegen(context, builder, signature, args):
        def weights(builder, j, rows):
            g, t, d = (builder.load(builder.gep(r, [j])) for r in rows)
            return [g, t, builder.fmul(t, d)]

        return _lanes_of(context, builder, signature, _emit_line(context, builder, signature, args, 3, 3, weights))

    return sig, codegen


@intrinsic
def spread_line4(typingctx, w, ix, iy, idx, tabD, tabT, dist, p, n, coef, uD, uG, uT, gDxy, gTxy, dx, dy, iT2, iT4):
    """One z-line of kernels.spread_idx into the interleaved force density w (x, y, z, 4), the
    three components in four lanes: at each point j < n (z-index idx[p, 2, j]),
    f = gD F - gD (Gx dx + Gy dy + Gz dz) + gT (H lap - (Sx dx + Sy dy + Sz dz)), each term
    where its flag is set, with gD = gDxy tabD[p, 2, j], gT = gTxy tabT[p, 2, j], dz =
    dist[p, 2, j], lap = (dx² + dy² + dz²) iT4 - 3 iT2 and the coefficient rows coef[0..7] =
    F, Gx, Gy, Gz, Sx, Sy, Sz, H (each 4 lanes, the fourth zero); then w += f, added in
    float64 and rounded to w's type. The operations and their order are spread_idx's."""
    if not _flow_field(w):
        return None
    sig = types.void(w, ix, iy, idx, tabD, tabT, dist, p, n, coef, uD, uG, uT, gDxy, gTxy, dx, dy, iT2, iT4)

    def codegen(context, builder, signature, args):
        wty = signature.args[0]
        intp = context.get_value_type(types.intp)
        ixv, iyv, pv, nv = (context.cast(builder, args[i], signature.args[i], types.intp) for i in (1, 2, 7, 8))
        zero, two = ir.Constant(intp, 0), ir.Constant(intp, 2)

        def pointer(k, indices):
            return _item_pointer(context, builder, signature, args, k, indices)

        row = pointer(0, [ixv, iyv, zero, zero])
        zrow, drow, trow, xrow = (pointer(k, [pv, two, zero]) for k in (3, 4, 5, 6))
        single = wty.dtype == types.float32
        f64 = ir.DoubleType()
        vd = ir.VectorType(f64, LANES)
        vw = ir.VectorType(context.get_value_type(wty.dtype), LANES)
        rows_at = [builder.bitcast(pointer(9, [ir.Constant(intp, r), zero]), vd.as_pointer()) for r in range(8)]
        Fv, Gx, Gy, Gz, Sx, Sy, Sz, Hv = (builder.load(r, align=8) for r in rows_at)
        flagD, flagG, flagT = (context.cast(builder, args[k], signature.args[k], types.boolean) for k in (10, 11, 12))
        gDxy_, gTxy_, dx_, dy_, iT2_, iT4_ = args[13:19]
        dxs, dys = _splat(builder, dx_, vd), _splat(builder, dy_, vd)
        # the line's invariants, as LLVM hoists them from spread_idx's loop: Gx dx + Gy dy, ...
        Gxy = builder.fadd(builder.fmul(Gx, dxs), builder.fmul(Gy, dys))
        Sxy = builder.fadd(builder.fmul(Sx, dxs), builder.fmul(Sy, dys))
        dxy2 = builder.fadd(builder.fmul(dx_, dx_), builder.fmul(dy_, dy_))
        three_iT2 = builder.fmul(ir.Constant(f64, 3.0), iT2_)
        zv = ir.Constant(vd, [0.0] * LANES)
        _, loop, done, j = _open_loop(builder, intp, "spread")
        iz = builder.load(builder.gep(zrow, [j]))
        dz = builder.load(builder.gep(xrow, [j]))
        gD = builder.fmul(gDxy_, builder.load(builder.gep(drow, [j])))
        gT = builder.fmul(gTxy_, builder.load(builder.gep(trow, [j])))
        gDs, dzs = _splat(builder, gD, vd), _splat(builder, dz, vd)
        f = builder.select(flagD, builder.fadd(zv, builder.fmul(gDs, Fv)), zv)
        grad = builder.fmul(gDs, builder.fadd(Gxy, builder.fmul(Gz, dzs)))
        f = builder.select(flagG, builder.fsub(f, grad), f)
        lap = builder.fsub(builder.fmul(builder.fadd(dxy2, builder.fmul(dz, dz)), iT4_), three_iT2)
        dip = builder.fsub(builder.fmul(Hv, _splat(builder, lap, vd)), builder.fadd(Sxy, builder.fmul(Sz, dzs)))
        f = builder.select(flagT, builder.fadd(f, builder.fmul(_splat(builder, gT, vd), dip)), f)
        at = builder.bitcast(builder.gep(row, [builder.mul(iz, ir.Constant(intp, LANES))]), vw.as_pointer())
        old = builder.load(at, align=4 if single else 8)
        new = builder.fadd(builder.fpext(old, vd) if single else old, f)
        builder.store(builder.fptrunc(new, vw) if single else new, at, align=4 if single else 8)
        _close_loop(builder, intp, loop, done, j, nv)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def line_strains4(typingctx, w, ix, iy, idx, tabT, dist, p, n):
    """line_moments4 without the Δ chain, 8 values: the sums of t_j w_c and of (t_j d_j) w_c
    (the strain-only gathers of the rigidity grids need no V)."""
    if not _flow_field(w):
        return None
    sig = types.UniTuple(types.float64, 2 * LANES)(w, ix, iy, idx, tabT, dist, p, n)

    def codegen(context, builder, signature, args):
        def weights(builder, j, rows):
            t, d = (builder.load(builder.gep(r, [j])) for r in rows)
            return [t, builder.fmul(t, d)]

        return _lanes_of(context, builder, signature, _emit_line(context, builder, signature, args, 2, 2, weights))

    return sig, codegen
