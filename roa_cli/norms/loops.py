"""The compiled loops of the streaming sliding-window norm (SlidingState.push, sup kinds).

Plain Python over arrays for numba, each the numpy path's operations in its order (tests pin
them bit for bit against roa_cli.norms.sliding's numpy path). The helpers that the loops call
live in this one module: numba compiles them by name here (_HELPERS), and its disk cache of a
loop is renewed when this file changes.
"""

from __future__ import annotations

import numpy as np

from roa_cli.expr.hypot import hypot_into as _hypot_into

#: the loop over rows of the parallel loop: numba.prange once it is compiled (compile_loop)
_prange = range
#: module functions that the compiled loops call: compiled first, by name (a numba dispatcher
#: is callable from Python too, so the numpy paths are unaffected)
HELPERS = ("_np_maximum", "_np_fmax", "_hypot_into", "_euclid_row",
           "_block_suffix_max", "_window_max_row_clean", "_window_max_row")


def _np_maximum(a, b):
    """np.maximum of two floats: NaN propagates (a + b), ties keep a."""
    if a != a or b != b:
        return a + b
    return b if b > a else a


def _np_fmax(a, b):
    """np.fmax of two floats: a NaN is ignored, ties keep a."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a >= b else b


def _euclid_row(x, b, idx, m, fast, dst, tmp_a, tmp_b):
    """dst[k] = euclid of x[b, k, idx] for k < m: 0 for no index, |x| for one, np.hypot
    folded left to right (as np.hypot.reduce) for several, by _hypot_into (``fast`` as
    there). tmp_a and tmp_b: (m,) scratch."""
    c = idx.shape[0]
    if c == 0:
        for k in range(m):
            dst[k] = 0.0
        return
    if c == 1:
        for k in range(m):
            dst[k] = abs(x[b, k, idx[0]])
        return
    for k in range(m):
        tmp_a[k] = x[b, k, idx[0]]
    for q in range(1, c):
        for k in range(m):
            tmp_b[k] = x[b, k, idx[q]]
        _hypot_into(tmp_a, tmp_b, dst, m, fast)
        if q < c - 1:
            for k in range(m):
                tmp_a[k] = dst[k]


def _window_max_row(vals, prev_suffix, cur, cur_len, running, b, out):
    """Row b of _TrailingWindow.push for op "max", operation for operation: the block prefix
    is np.maximum.accumulate (NaN propagates), joined with np.fmax (NaN ignored) to the
    running prefix and to the previous block's suffix, which is again np.maximum. vals (m,)
    -> out (m,); prev_suffix (w + 1,) and cur (w,) are the row's, running[b] its running
    prefix, all updated in place. Returns the row's new cur_len."""
    m = vals.shape[0]
    w = cur.shape[0]
    nan = 0                      # NaN in what this call reads: then the rules above, else max
    for i in range(m):
        nan += 1 if vals[i] != vals[i] else 0
    for i in range(w + 1):
        nan += 1 if prev_suffix[i] != prev_suffix[i] else 0
    for i in range(cur_len):
        nan += 1 if cur[i] != cur[i] else 0
    if nan == 0:
        return _window_max_row_clean(vals, prev_suffix, cur, cur_len, running, b, out)
    cl = cur_len
    run = running[b]
    pos = 0
    while pos < m:
        take = m - pos
        if w - cl < take:
            take = w - cl
        acc = 0.0
        for i in range(take):
            v = vals[pos + i]
            acc = v if i == 0 else _np_maximum(acc, v)
            pref = _np_fmax(run, acc)
            out[pos + i] = _np_fmax(pref, prev_suffix[cl + i + 1])
            cur[cl + i] = v
            if i == take - 1:
                run = pref
        cl += take
        pos += take
        if cl == w:
            _block_suffix_max(cur, prev_suffix)
            cl = 0
            run = -np.inf
    running[b] = run
    return cl


def _window_max_row_clean(vals, prev_suffix, cur, cur_len, running, b, out):
    """_window_max_row where nothing it reads is NaN: np.maximum and np.fmax are then both
    the plain max that keeps the first argument on ties, so the same values come out of
    short compare-and-select chains without the NaN branches (faster: `python
    bench/micro.py window-max`)."""
    m = vals.shape[0]
    w = cur.shape[0]
    cl = cur_len
    run = running[b]
    pos = 0
    while pos < m:
        take = m - pos
        if w - cl < take:
            take = w - cl
        acc = vals[pos]
        for i in range(take):
            v = vals[pos + i]
            acc = v if v > acc else acc
            pref = run if run >= acc else acc
            s = prev_suffix[cl + i + 1]
            out[pos + i] = pref if pref >= s else s
            cur[cl + i] = v
        run = run if run >= acc else acc
        cl += take
        pos += take
        if cl == w:
            _block_suffix_max(cur, prev_suffix)
            cl = 0
            run = -np.inf
    running[b] = run
    return cl


def _block_suffix_max(cur, prev_suffix):
    """prev_suffix[:w] = np.maximum.accumulate(cur[::-1])[::-1] for a full block cur (w,)."""
    w = cur.shape[0]
    a = cur[w - 1]
    prev_suffix[w - 1] = a
    for i in range(w - 2, -1, -1):
        a = _np_maximum(a, cur[i])
        prev_suffix[i] = a


def trailing_max_loop(vals, prev_suffix, cur, cur_len, running, out):
    """_TrailingWindow.push for op "max", compiled (_window_max_row for every row): vals
    (B, m) -> out (B, m); updates prev_suffix (B, w + 1), cur (B, w), running (B,) in place
    and returns the new cur_len (the same for every row)."""
    cl = cur_len
    for b in range(vals.shape[0]):
        cl = _window_max_row(vals[b], prev_suffix[b], cur[b], cur_len, running, b, out[b])
    return cl


def sup_push_loop(samples, hidx, pidx, outer, init_sup, K, k_first, prev_suffix, cur, cur_len,
                   running, fast, out):
    """SlidingState.push for sup kinds, compiled, rows in parallel: the numpy path's
    operations in its order. ||x^I|| (_euclid_row), its trailing max (_window_max_row),
    np.fmax with the initial window's part (0 from k = K on), ||x^P|| and the outer norm as
    outer_norm (outer 1, 2, or 3 for inf). samples (B, m, n) -> out (B, m); prev_suffix, cur,
    running updated in place (every row's block position moves from cur_len to
    (cur_len + m) % w). ``fast``: the vectorised hypot (roa_cli.expr.hypot) where it was checked
    to equal np.hypot, else libm's."""
    B, m, _ = samples.shape
    for b in _prange(B):
        hv = np.empty(m)
        av = np.empty(m)
        pv = np.empty(m)
        tmp = np.empty(m)
        _euclid_row(samples, b, hidx, m, fast, hv, av, tmp)
        _window_max_row(hv, prev_suffix[b], cur[b], cur_len, running, b, out[b])
        for k in range(m):
            g = k_first + k
            av[k] = _np_fmax(out[b, k], init_sup[b, g] if g < K else 0.0)
        _euclid_row(samples, b, pidx, m, fast, pv, hv, tmp)
        if outer == 1:
            for k in range(m):
                out[b, k] = av[k] + pv[k]
        elif outer == 2:
            _hypot_into(av, pv, out[b], m, fast)
        else:
            for k in range(m):
                out[b, k] = _np_maximum(av[k], pv[k])
