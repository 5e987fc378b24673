"""The sample codec of trajectory sets (docs/hdf5-layout.md, Samples): lossless on a grid of
the solver's tolerance, small and fast for smooth trajectories.

A piece holds samples k0 .. k0 + c - 1 of one trajectory: the states x (c, n) and log r
(c,) as columns v (c, n + 1) (TrajectorySet). Each column j is quantised, Q = rint(v / q_j)
with q_j a power of two (``quanta``: the largest one <= 2 atol for the states, an error
q / 2 below atol; R_QUANTUM for log r, a relative error of r below 1.3e-4, the resolution
its plots need, its minimum being kept exactly in ``traj/``), so Q * q_j is exact and
|Q q_j - v| <= q_j / 2. Column j stores the d_j-th difference Delta^d Q (d_j = its
``order``, 0..5, the one with the fewest estimated bits: smooth states take a high order, the
coarse log r a low one), zig-zag mapped to unsigned integers u (0, -1, 1, -2, ... -> 0, 1, 2,
3, ...) and Rice coded with parameter k_j (``rice``, the fewest estimated bits): the low k
bits of every u in a fixed-width stream, the rest u >> k in unary (that many 0 bits, then a
1) in one stream for all columns; a u with u >> k >= ESCAPE is written as ESCAPE zeros and
a 1, and stored whole (uint64) among the piece's exceptions. The bytes of a piece: the heads
Delta^i Q[0], i < d_j, as little-endian int64 (column after column), the low-bit stream of
each column (bits most significant first, each padded to a byte), the unary stream (padded
to a byte), then the exceptions, little-endian, the first one last. Decoding sums back d
times, in integers: bit for bit the quantised values. A piece with a non-finite value,
|v / q| >= 2^50, or whose code would be longer than its raw bytes is stored raw (every
``order`` -1): c * (n + 1) float64 (x and r, not log r) little-endian. At order 5 the
residuals are largely the rounding noise (the 5th difference of a uniform rounding error has
a standard deviation of 4.6 quanta), which sets the size (docs/hdf5-layout.md, File size).
"""

from __future__ import annotations

import math

import numpy as np

from roa_cli.jit import jitted as _jitted


def jitted(fn, helpers: tuple = ()):
    """``fn`` compiled without the GIL (roa_cli.jit.jitted), None without numba (then the
    same function runs as plain Python: the same bytes, slowly)."""
    return _jitted(fn, nogil=True, helpers=helpers)


MAX_ORDER = 5
R_QUANTUM = 2.0 ** -12          # of log r (TrajectorySet)
RAW = -1
ESCAPE = 32                     # a unary part this long: the value is an exception
ORDER_PREFIX = 512              # samples of a piece that choose each column's order
_LIMIT = float(2 ** 50)


def power_of_two_below(value: float) -> float:
    """The largest power of two <= value (value > 0)."""
    return 2.0 ** math.floor(math.log2(value))


def max_bytes(count: np.ndarray, width: int) -> int:
    """An upper bound of the encoded bytes of pieces of ``count`` samples: raw at worst."""
    return int(np.sum(count)) * width * 8


def _bit_length(u):
    """The number of bits of the uint64 ``u`` (0 for 0); compiled: one count of leading
    zeros (see _compiled_bit_length)."""
    return int(u).bit_length()


def _compiled_bit_length() -> None:
    """Give compiled code its own _bit_length: 64 minus LLVM's count of leading zeros (one
    instruction instead of a cascade of branches), through numba's extension API."""
    try:
        from llvmlite import ir
        from numba import types
        from numba.extending import intrinsic, overload
    except ImportError:   # pragma: no cover - numba missing
        return

    @intrinsic
    def ctlz(typingctx, u):
        def codegen(context, builder, signature, args):
            return builder.ctlz(args[0], ir.Constant(ir.IntType(1), 0))
        return types.uint64(types.uint64), codegen

    @overload(_bit_length)
    def bit_length(u):
        return lambda u: 64 - np.int64(ctlz(np.uint64(u)))


_compiled_bit_length()


def _put_be(out, pos, word, nbytes):
    """The low ``nbytes`` bytes of the uint64 ``word`` into out[pos:], most significant
    first."""
    for b in range(nbytes):
        out[pos + b] = np.uint8((word >> np.uint64(8 * (nbytes - 1 - b))) & np.uint64(255))


def _put_le(out, pos, word):
    """The uint64 ``word`` into out[pos:pos + 8], little-endian."""
    for b in range(8):
        out[pos + b] = np.uint8((word >> np.uint64(8 * b)) & np.uint64(255))


def _piece_quanta(x, s0, c, q, rel, qp, qi):
    """Column j's quantum qp[j]: q_j, or the largest power of two <= rel_j min |x_j| over
    the piece where that is coarser; qi = 1 / qp (exact: powers of two)."""
    n = x.shape[1]
    for j in range(qp.shape[0]):
        qp[j] = q[j]
        if rel[j] > 0 and j < n and c > 0:
            low = np.inf
            for i in range(c):
                a = abs(x[s0 + i, j])
                if not (a >= low):           # NaN too: then the piece is raw anyway
                    low = a
            t = rel[j] * low
            if t > q[j] and t < 1e300:
                qp[j] = 2.0 ** np.floor(np.log2(t))
        qi[j] = 1.0 / qp[j]


def _quantise(x, r, s0, c, qi, Q):
    """Q[j, :c] = rint(v_j / q_j) of the states and log r; False (Q unusable) if a value is
    not finite or |v / q| >= 2^50 (the piece is then stored raw)."""
    n = x.shape[1]
    ok = True
    for j in range(n):
        s = qi[j]
        for i in range(c):
            sv = x[s0 + i, j] * s
            good = abs(sv) < _LIMIT              # NaN fails too
            ok = ok & good
            Q[j, i] = np.int64(np.rint(sv if good else 0.0))
    s = qi[n]
    for i in range(c):
        rv = r[s0 + i]
        sv = np.log(rv) * s if rv > 0 else -np.inf
        good = abs(sv) < _LIMIT
        ok = ok & good
        Q[n, i] = np.int64(np.rint(sv if good else 0.0))
    return ok


def _clipped(v):
    """min(|v|, 2^16): a residual's weight in the order's estimate (a jump: few values)."""
    a = -v if v < 0 else v
    return a if a < 65536 else 65536


def _choose_order(Qj, c, cost, P):
    """The difference order of the fewest estimated bits from the first ORDER_PREFIX values:
    its heads, and log2 of the mean |Delta^d Q| (each counted up to 2^16: a jump's values
    become exceptions; the sums are of integers below 2^25, exact). Level d counts from
    i = d on; after the first MAX_ORDER values every level in registers, one pass (P:
    int64 scratch of MAX_ORDER)."""
    top = min(MAX_ORDER, c - 1)
    pre = min(c, ORDER_PREFIX)
    for d in range(MAX_ORDER + 1):
        cost[d] = 0.0
    for d in range(MAX_ORDER):
        P[d] = 0
    head = min(MAX_ORDER, pre)
    for i in range(head):
        v = Qj[i]
        for d in range(top + 1):
            if d > i:
                break
            cost[d] += _clipped(v)
            old = P[d] if d < MAX_ORDER else 0
            if d < MAX_ORDER:
                P[d] = v
            v = v - old
    p0, p1, p2, p3, p4 = P[0], P[1], P[2], P[3], P[4]
    s0, s1, s2, s3, s4, s5 = 0, 0, 0, 0, 0, 0
    for i in range(head, pre):              # (levels above top are not used)
        v0 = Qj[i]
        v1 = v0 - p0
        v2 = v1 - p1
        v3 = v2 - p2
        v4 = v3 - p3
        v5 = v4 - p4
        p0, p1, p2, p3, p4 = v0, v1, v2, v3, v4
        s0 += _clipped(v0)
        s1 += _clipped(v1)
        s2 += _clipped(v2)
        s3 += _clipped(v3)
        s4 += _clipped(v4)
        s5 += _clipped(v5)
    cost[0] += s0
    cost[1] += s1
    cost[2] += s2
    cost[3] += s3
    cost[4] += s4
    cost[5] += s5
    best = 0
    best_bits = 0.0
    for d in range(top + 1):
        m = c - d
        bits = 64.0 * d + m * (2.0 + np.log2(1.0 + 2.0 * cost[d] / max(pre - d, 1)))
        if d == 0 or bits < best_bits:
            best, best_bits = d, bits
    return best


def _residuals(Qj, c, best, heads, Uj, hist_n, hist_s, hist_i, P):
    """Delta^best of Qj[:c] (heads[d] = Delta^d Q[0]), zig-zag mapped into Uj[:c - best],
    and the histogram of their bit lengths: counts hist_n[b] and sums hist_s[b] (added up
    in integers where they are exact, which is every bin below 2^40: the same sums as
    adding them as floats; hist_i (8, 66): four interleaved partial histograms of each, so
    that consecutive values do not wait for each other). One pass, the differences of each
    level in registers (P: int64 scratch of MAX_ORDER). Returns the largest bit length."""
    for d in range(MAX_ORDER):
        P[d] = 0
    for i in range(min(best, c)):        # level d is Delta^d Q[i - d] from i = d on
        v = Qj[i]
        for d in range(best):
            if d == i:
                heads[d] = v
            old = P[d]
            P[d] = v
            v = v - old
    p0, p1, p2, p3, p4 = P[0], P[1], P[2], P[3], P[4]
    for b in range(66):
        hist_s[b] = 0.0
        for lane in range(8):
            hist_i[lane, b] = 0
    nbit = 0
    for i in range(best, c):
        v = Qj[i]                        # (the levels unrolled: they stay in registers)
        if best >= 1:
            t = v - p0
            p0 = v
            v = t
        if best >= 2:
            t = v - p1
            p1 = v
            v = t
        if best >= 3:
            t = v - p2
            p2 = v
            v = t
        if best >= 4:
            t = v - p3
            p3 = v
            v = t
        if best >= 5:
            t = v - p4
            p4 = v
            v = t
        u = np.uint64((v << 1) ^ (v >> 63))
        Uj[i - best] = u
        b = _bit_length(u)
        lane = i & 3
        hist_i[lane, b] += np.uint64(1)
        if b <= 40:
            hist_i[lane + 4, b] += u
        else:
            hist_s[b] += float(u)
        nbit = max(nbit, b)
    for b in range(66):
        hist_n[b] = float(hist_i[0, b] + hist_i[1, b] + hist_i[2, b] + hist_i[3, b])
        if b <= 40:
            hist_s[b] = float(hist_i[4, b] + hist_i[5, b] + hist_i[6, b] + hist_i[7, b])
    return nbit


def _choose_rice(m, nbit, hist_n, hist_s):
    """The Rice parameter k of the fewest estimated bits (escaped values: ESCAPE + 64)."""
    k_best = 0
    b_best = 0.0
    for k in range(nbit + 1):
        bits = m * (k + 1.0)
        for b in range(k + 1, nbit + 1):
            if 2.0 ** (b - 1 - k) >= ESCAPE:
                bits += hist_n[b] * (ESCAPE + 64.0)
            else:
                bits += hist_s[b] / 2.0 ** k
        if k == 0 or bits < b_best:
            k_best, b_best = k, bits
    return k_best


def _push_bits(out, pos, acc, nacc, value, bits):
    """Append the ``bits`` (<= 32) low bits of ``value`` to the bit accumulator (acc, nacc
    bits in it, < 32), writing out each 32 bits complete. Returns (pos, acc, nacc)."""
    acc = (acc << np.uint64(bits)) | value
    nacc += bits
    if nacc >= 32:
        nacc -= 32
        _put_be(out, pos, acc >> np.uint64(nacc), 4)
        pos += 4
    return pos, acc, nacc


def _put_low_bits(out, pos, Uj, m, k):
    """The low k bits of Uj[:m], most significant first, padded to a byte, at out[pos:];
    returns the position after them."""
    if k == 0:
        return pos
    acc = np.uint64(0)
    nacc = 0
    mask = (np.uint64(1) << np.uint64(k)) - np.uint64(1) if k < 64 else \
        np.uint64(0xFFFFFFFFFFFFFFFF)
    low32 = np.uint64(0xFFFFFFFF)
    if k > 32:                                # long values: the high part first
        for i in range(m):
            u = Uj[i] & mask
            pos, acc, nacc = _push_bits(out, pos, acc, nacc, u >> np.uint64(32), k - 32)
            pos, acc, nacc = _push_bits(out, pos, acc, nacc, u & low32, 32)
    else:                                     # the usual case, inline
        kk = np.uint64(k)
        for i in range(m):
            acc = (acc << kk) | (Uj[i] & mask)
            nacc += k
            if nacc >= 32:
                nacc -= 32
                _put_be(out, pos, acc >> np.uint64(nacc), 4)
                pos += 4
    while nacc >= 8:
        nacc -= 8
        out[pos] = np.uint8((acc >> np.uint64(nacc)) & np.uint64(255))
        pos += 1
    if nacc > 0:
        out[pos] = np.uint8((acc << np.uint64(8 - nacc)) & np.uint64(255))
        pos += 1
    return pos


def _encode_loop(x, r, starts, counts, q, rel, out, orders, rices, qexp, nbytes, Q, U):
    """Encode pieces p (rows starts[p] .. + counts[p] of x (N, n) and r (N,)) one after the
    other into ``out`` from 0; per piece its orders, Rice parameters, quanta (log2) and
    bytes. Q (n + 1, C) int64 and U (n + 1, C) uint64 are scratch for the longest piece
    (C). Returns the bytes written."""
    n = x.shape[1]
    w = n + 1
    qp = np.empty(w)
    qi = np.empty(w)
    cost = np.zeros(MAX_ORDER + 1)
    heads = np.zeros((w, MAX_ORDER), dtype=np.int64)
    ks = np.zeros(w, dtype=np.int64)
    ds = np.zeros(w, dtype=np.int64)
    hi = np.zeros(w, dtype=np.int64)             # sum of the unary parts per column
    hist_n = np.zeros(66)
    hist_s = np.zeros(66)
    hist_i = np.zeros((8, 66), dtype=np.uint64)
    levels = np.zeros(MAX_ORDER, dtype=np.int64)
    fbuf = np.zeros(1)
    ubuf = fbuf.view(np.uint64)
    esc = np.uint64(ESCAPE)
    pos = 0
    for p in range(starts.shape[0]):
        s0 = starts[p]
        c = counts[p]
        _piece_quanta(x, s0, c, q, rel, qp, qi)
        raw = not _quantise(x, r, s0, c, qi, Q)
        size = 0
        n_exc = 0
        if not raw:
            low_bytes = 0
            unary_bits = 0
            for j in range(w):
                best = _choose_order(Q[j], c, cost, levels)
                ds[j] = best
                m = c - best
                nbit = _residuals(Q[j], c, best, heads[j], U[j], hist_n, hist_s, hist_i, levels)
                k_best = _choose_rice(m, nbit, hist_n, hist_s)
                h = 0
                ne = 0
                kk = np.uint64(k_best)
                for i in range(m):                # the unary bits, escapes as ESCAPE
                    hv = U[j, i] >> kk
                    e = hv >= esc
                    h += ESCAPE if e else np.int64(hv)
                    ne += 1 if e else 0
                ks[j] = k_best
                hi[j] = h
                n_exc += ne
                low_bytes += (m * k_best + 7) // 8
                unary_bits += h + m
                size += 8 * best
            size += low_bytes + (unary_bits + 7) // 8 + 8 * n_exc
            if size >= c * w * 8:
                raw = True
        if raw:
            for i in range(c):
                for j in range(w):
                    fbuf[0] = x[s0 + i, j] if j < n else r[s0 + i]
                    _put_le(out, pos, ubuf[0])
                    pos += 8
            for j in range(w):
                orders[p, j] = RAW
                rices[p, j] = 0
                qexp[p, j] = 0
            nbytes[p] = c * w * 8
            continue
        start = pos
        for j in range(w):                            # heads, int64 little-endian
            for d in range(ds[j]):
                _put_le(out, pos, np.uint64(heads[j, d]))
                pos += 8
        for j in range(w):                            # the low bits, most significant first
            pos = _put_low_bits(out, pos, U[j], c - ds[j], ks[j])
        ubytes = 0
        for j in range(w):
            ubytes += hi[j] + (c - ds[j])
        ubytes = (ubytes + 7) // 8
        end = pos + ubytes + 8 * n_exc                # exceptions: backwards from the end
        e = 0
        acc = np.uint64(0)                            # the unary parts: zeros, then a 1
        nacc = 0                                      # (64 bits at a time, MSB first)
        for j in range(w):
            kk = np.uint64(ks[j])
            for i in range(c - ds[j]):
                hv = U[j, i] >> kk
                if hv >= esc:
                    hv = esc
                    e += 1
                    _put_le(out, end - 8 * e, U[j, i])
                nacc += np.int64(hv)
                if nacc >= 64:
                    _put_be(out, pos, acc, 8)
                    pos += 8
                    acc = np.uint64(0)
                    nacc -= 64
                acc |= np.uint64(1) << np.uint64(63 - nacc)
                nacc += 1
                if nacc == 64:
                    _put_be(out, pos, acc, 8)
                    pos += 8
                    acc = np.uint64(0)
                    nacc = 0
        if nacc > 0:
            nb = (nacc + 7) // 8
            _put_be(out, pos, acc >> np.uint64(64 - 8 * nb), nb)
            pos += nb
        pos = end
        for j in range(w):
            orders[p, j] = ds[j]
            rices[p, j] = ks[j]
            qexp[p, j] = np.int64(np.log2(qp[j]))
        nbytes[p] = pos - start
    return pos


_HELPERS = ("_put_be", "_put_le", "_piece_quanta", "_quantise", "_clipped",
            "_choose_order", "_residuals", "_choose_rice", "_push_bits", "_put_low_bits")


def encode(x: np.ndarray, r: np.ndarray, starts: np.ndarray, counts: np.ndarray,
           q: np.ndarray, rel: np.ndarray | None = None):
    """Encode the pieces (rows starts[p] .. starts[p] + counts[p] - 1 of the states x (N, n)
    and r (N,)) into one byte string. Column j's quantum is q_j, or the largest power of two
    <= rel_j min |v_j| over the piece if that is larger (rel: the relative tolerance of the
    states, 0 for log r). Returns (bytes uint8, orders (P, n + 1) int8, rices (P, n + 1)
    int8, qexp (P, n + 1) int8: the quanta's log2, nbytes (P,) int64); piece p is
    bytes[sum(nbytes[:p]) ...][:nbytes[p]]."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    r = np.ascontiguousarray(r, dtype=np.float64)
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    counts = np.ascontiguousarray(counts, dtype=np.int64)
    P, w = counts.size, x.shape[1] + 1
    rel = np.zeros(w) if rel is None else np.ascontiguousarray(rel, dtype=np.float64)
    C = int(counts.max()) if P else 0
    out = np.empty(max_bytes(counts, w), dtype=np.uint8)
    orders = np.empty((P, w), dtype=np.int8)
    rices = np.empty((P, w), dtype=np.int8)
    qexp = np.empty((P, w), dtype=np.int8)
    nbytes = np.empty(P, dtype=np.int64)
    fn = jitted(_encode_loop, _HELPERS) or _encode_loop
    used = fn(x, r, starts, counts, np.ascontiguousarray(q, dtype=np.float64), rel, out,
              orders, rices, qexp, nbytes, np.empty((w, C), dtype=np.int64),
              np.empty((w, C), dtype=np.uint64))
    return out[:used], orders, rices, qexp, nbytes


def _decode_loop(buf, count, order, rice, q, out, D):
    """The compiled :func:`decode` of a coded piece (order >= 0) into out (count, w); D
    (count,) int64 scratch. Returns the bytes read, or -1 if ``buf`` is too short."""
    w = q.shape[0]
    pos = 0
    hpos = 0
    nh = 0
    for j in range(w):
        nh += order[j]
    pos = 8 * nh
    if pos > buf.shape[0]:
        return -1
    lows = pos                                   # start of column j's low bits
    ustart = pos
    for j in range(w):
        ustart += ((count - order[j]) * rice[j] + 7) // 8
    if ustart > buf.shape[0]:
        return -1
    bit = 0
    e = 0
    L = buf.shape[0]
    nbits = (L - ustart) * 8
    for j in range(w):
        m = count - order[j]
        k = rice[j]
        lbit = 0
        for i in range(m):
            h = 0
            while True:                          # the unary part: zeros up to a 1
                if bit >= nbits:
                    return -1
                if (buf[ustart + (bit >> 3)] >> (7 - (bit & 7))) & 1:
                    bit += 1
                    break
                h += 1
                bit += 1
            low = np.uint64(0)
            for b in range(k):
                byte = buf[lows + ((lbit + b) >> 3)]
                low = (low << np.uint64(1)) | np.uint64((byte >> (7 - ((lbit + b) & 7))) & 1)
            lbit += k
            if h >= ESCAPE:                          # an exception, from the end backwards
                e += 1
                if L - 8 * e < ustart:
                    return -1
                u = np.uint64(0)
                for byte in range(8):
                    u |= np.uint64(buf[L - 8 * e + byte]) << np.uint64(8 * byte)
            else:
                u = (np.uint64(h) << np.uint64(k)) | low
            D[i] = np.int64(u >> np.uint64(1)) ^ -np.int64(u & np.uint64(1))
        lows += (m * k + 7) // 8
        for d in range(order[j] - 1, -1, -1):   # sum back, Delta^d Q from Delta^d+1 Q
            hv = np.int64(0)
            for byte in range(8):
                hv |= np.int64(buf[8 * (hpos + d) + byte]) << np.int64(8 * byte)
            acc = hv
            for i in range(m, 0, -1):
                D[i] = D[i - 1]
            D[0] = acc
            for i in range(1, m + 1):
                acc += D[i]
                D[i] = acc
            m += 1
        hpos += order[j]
        for i in range(count):
            out[i, j] = D[i] * q[j]
    return ustart + (bit + 7) // 8 + 8 * e


def decode(buf: np.ndarray, count: int, order: np.ndarray, rice: np.ndarray,
           q: np.ndarray) -> np.ndarray:
    """The columns v (count, n + 1) of one piece from its bytes: exactly the quantised values
    Q * q (log r in the last column), or the raw x and r of a raw piece (order -1)."""
    buf = np.ascontiguousarray(buf, dtype=np.uint8)
    w = q.size
    order = np.asarray(order, dtype=np.int64)
    rice = np.asarray(rice, dtype=np.int64)
    if order[0] == RAW:
        if buf.size < count * w * 8:
            raise ValueError(f"{buf.size} bytes for a raw piece of {count} samples")
        return buf[:count * w * 8].view("<f8").reshape(count, w).astype(np.float64)
    fn = jitted(_decode_loop)
    if fn is not None and count > 0:
        out = np.empty((count, w))
        used = fn(buf, count, order, rice, np.ascontiguousarray(q, dtype=np.float64), out,
                  np.empty(count + 1, dtype=np.int64))
        if used != buf.size:
            raise ValueError(f"{buf.size} bytes do not hold a piece of {count} samples")
        return out
    return decode_numpy(buf, count, order, rice, q)


def decode_numpy(buf: np.ndarray, count: int, order: np.ndarray, rice: np.ndarray,
                 q: np.ndarray) -> np.ndarray:
    """:func:`decode` of a coded piece in numpy (the steps of docs/hdf5-layout.md)."""
    w = q.size
    order = np.asarray(order, dtype=np.int64)
    rice = np.asarray(rice, dtype=np.int64)
    nh = int(order.sum())
    heads = buf[:8 * nh].view("<i8")
    pos = 8 * nh
    m = count - order
    lows = []
    for j in range(w):
        k, nb = int(rice[j]), (int(m[j]) * int(rice[j]) + 7) // 8
        if k == 0:
            lows.append(np.zeros(int(m[j]), dtype=np.uint64))
            continue
        bits = np.unpackbits(buf[pos:pos + nb])[:m[j] * k].reshape(int(m[j]), k)
        lows.append(bits.astype(np.uint64) @ (np.uint64(1) << np.arange(k - 1, -1, -1,
                                                                       dtype=np.uint64)))
        pos += nb
    ones = np.flatnonzero(np.unpackbits(buf[pos:]))[:int(m.sum())]
    high = np.diff(ones, prepend=-1) - 1
    escaped = high >= ESCAPE
    exc = buf[buf.size - 8 * int(escaped.sum()):].view("<u8")[::-1]   # stored backwards
    out = np.empty((count, w), dtype=np.float64)
    at, h, e = 0, 0, 0
    for j in range(w):
        u = (high[at:at + m[j]].astype(np.uint64) << np.uint64(rice[j])) | lows[j]
        hit = escaped[at:at + m[j]]
        u[hit] = exc[e:e + int(hit.sum())]
        e += int(hit.sum())
        at += int(m[j])
        D = (u >> np.uint64(1)).view(np.int64) ^ -(u & np.uint64(1)).view(np.int64)
        for i in range(int(order[j]) - 1, -1, -1):     # sum back: Delta^i Q from Delta^i+1
            D = np.concatenate(([heads[h + i]], heads[h + i] + np.cumsum(D)))
        h += int(order[j])
        out[:, j] = D * q[j]
    return out
