"""ns per DTW cell, path included: our banded kernel against dtaidistance, tslearn, dtw-python.

    python bench/kernels.py [--quick]

Every library gets the same inputs, the same step pattern (symmetric1: D = c + min of the three
neighbours, no diagonal weight) and the same band. Window definitions differ and are matched:
ours is |i - j| <= r (lo = i - r, hi = i + r + 1), tslearn's sakoe_chiba_radius=r and
dtw-python's sakoechiba window_size=r mean the same on equal lengths, dtaidistance's window=w
means |i - j| < w, so it gets w = r + 1. Local cost: squared Euclidean for all (dtaidistance and
tslearn return the square root of the path sum; we square it back; dtw-python runs with
dist_method="sqeuclidean" and returns the sum). Distances must agree to 1e-9 relative and paths
exactly (random real inputs have no ties). tslearn and dtw-python build the full n x m matrix
whatever the band, so they run at n = 4000 only; their ns/cell counts band cells, the work a
banded kernel does. Times are the best of several interleaved runs (the machine is shared):
ratios between columns measured side by side mean more than absolute figures.

"ours" is what dtw() runs: on these bands (monotone, long anti-diagonals) the anti-diagonal
kernel. Reference rows: "wavefront" forces the 4-row wavefront (bands that are not monotone),
"row-major" one row at a time (the wavefront's edge code); "chain floor" is a textbook two-row
numba loop (cost inline, no path), i.e. the latency of one min+add chain per cell. "signs" is pass 1's cost, l1 over ternary signs,
bit-packed (XOR + popcount) against the same values through the float kernel.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from handsplice.align import dtw as kernel

PEER_N = 4000  # tslearn / dtw-python allocate n x m: 128 MB here, 3.2 GB at n = 20000


@njit(cache=True)
def chain_floor(x, y, r):
    """Plain row-major banded DTW distance, |i - j| <= r, d = 1, two rows, no path."""
    n = x.shape[0]
    prev = np.full(n + 1, np.inf)
    cur = np.full(n + 1, np.inf)
    prev[0] = 0.0  # prev[j + 1] holds D[i - 1, j]; prev[0] is the virtual start
    for i in range(n):
        lo = max(i - r, 0)
        hi = min(i + r + 1, n)
        cur[lo] = np.inf
        left = np.inf
        for j in range(lo, hi):
            e = x[i] - y[j]
            u = prev[j + 1]
            g = prev[j]
            best = u if u < g else g
            if left < best:
                best = left
            left = e * e + best
            cur[j + 1] = left
        if hi < n:
            cur[hi + 1] = np.inf
        prev, cur = cur, prev
        prev[0] = np.inf
    return prev[n]


def band(n: int, r: int | None):
    if r is None:
        return kernel.full_band(n, n)
    i = np.arange(n)
    return np.maximum(i - r, 0), np.minimum(i + r + 1, n)


def timed(fn, reps: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


KERNELS = {"default": (4, True), "wavefront": (4, False), "row-major": (1, False)}


def ours(x, y, r, kind="default"):
    lo, hi = band(len(x), r)
    kernel._ROWS, kernel._DIAGONAL = KERNELS[kind]
    try:
        res = kernel.dtw(x, y, lo, hi)
    finally:
        kernel._ROWS, kernel._DIAGONAL = KERNELS["default"]
    return res.distance, res.path


def dtai(x, y, r):
    from dtaidistance import dtw as ddtw
    w = 0 if r is None else r + 1  # window=w allows |i - j| < w; 0 means no window
    path, dist = ddtw.warping_path_fast(x if x.shape[1] > 1 else x[:, 0].copy(),
                                        y if y.shape[1] > 1 else y[:, 0].copy(),
                                        include_distance=True, window=w or None)
    return dist ** 2, np.asarray(path, np.int64)


def tslearn_(x, y, r):
    from tslearn.metrics import dtw_path
    if r is None:
        path, dist = dtw_path(x, y)
    else:
        path, dist = dtw_path(x, y, global_constraint="sakoe_chiba", sakoe_chiba_radius=r)
    return dist ** 2, np.asarray(path, np.int64)


def dtwpython(x, y, r):
    import dtw as dp
    kw = {} if r is None else {"window_type": "sakoechiba", "window_args": {"window_size": r}}
    a = dp.dtw(x, y, dist_method="sqeuclidean", step_pattern=dp.symmetric1, **kw)
    return a.distance, np.stack([a.index1, a.index2], 1).astype(np.int64)


LIBS = {"ours": ours, "dtaidistance": dtai, "tslearn": tslearn_, "dtw-python": dtwpython}


def run_case(label, d, n, r, libs, reps, rng, table):
    x, y = rng.normal(size=(n, d)), rng.normal(size=(n, d))
    lo, hi = band(n, r)
    cells = int((hi - lo).sum())
    results = {name: LIBS[name](x[:64], y[:64], None if r is None else min(r, 63)) for name in libs}  # warm
    times = {name: np.inf for name in libs}
    for _ in range(reps):  # interleaved, best of reps
        for name in libs:
            t, results[name] = timed(lambda name=name: LIBS[name](x, y, r), 1)
            times[name] = min(times[name], t)
    ref_dist, ref_path = results["ours"]
    for name in libs:
        dist, path = results[name]
        dist_ok = abs(dist - ref_dist) <= 1e-9 * abs(ref_dist)
        path_ok = path.shape == ref_path.shape and bool(np.array_equal(path, ref_path))
        ns = times[name] / cells * 1e9
        table.append((label, d, n, cells, name, ns, times["ours"] / cells * 1e9, dist_ok, path_ok))
        print(f"{label:>14} d={d:<2} n={n:<6} cells={cells:>10,} {name:>12} {ns:7.2f} ns/cell "
              f"x{ns / (times['ours'] / cells * 1e9):5.2f} of ours  distance {'ok' if dist_ok else 'DIFFERS'}"
              f"  path {'ok' if path_ok else 'DIFFERS'}", flush=True)
        if not (dist_ok and path_ok):
            raise SystemExit(f"{name} disagrees with ours on {label} d={d}: {dist} vs {ref_dist}")
    return times, cells


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller inputs, fewer repeats")
    args = ap.parse_args()
    started = time.perf_counter()
    rng = np.random.default_rng(0)
    reps = 2 if args.quick else 3
    big = 8000 if args.quick else 20000
    table = []
    headline = {}
    everyone = list(LIBS)
    for d in (12, 1):
        run_case("full", d, 2000, None, everyone, reps, rng, table)
        run_case("band 5%", d, PEER_N, PEER_N // 20, everyone, reps, rng, table)
        run_case("band 10 fr", d, PEER_N, 10, everyone, reps, rng, table)
        times, cells = run_case("band 5%", d, big, big // 20, ["ours", "dtaidistance"], reps, rng, table)
        headline[d] = (times["ours"] / cells * 1e9, times["dtaidistance"] / cells * 1e9)
        run_case("band 10 fr", d, 10 * big, 10, ["ours", "dtaidistance"], reps, rng, table)

    print(f"\nreferences (n = {big}, band 5%, interleaved, best of {reps + 2}):")
    r = big // 20
    lo, hi = band(big, r)
    cells = int((hi - lo).sum())
    floors = {}
    for d in (12, 1):
        x, y = rng.normal(size=(big, d)), rng.normal(size=(big, d))
        x1, y1 = x[:, 0].copy(), y[:, 0].copy()
        chain_floor(x1[:50], y1[:50], 5)
        best = {"default": np.inf, "wavefront": np.inf, "row-major": np.inf, "chain floor": np.inf}
        for _ in range(reps + 2):
            for kind in KERNELS:
                best[kind] = min(best[kind], timed(lambda kind=kind, x=x, y=y: ours(x, y, r, kind), 1)[0])
            if d == 1:
                best["chain floor"] = min(best["chain floor"], timed(lambda x1=x1, y1=y1: chain_floor(x1, y1, r), 1)[0])
        if d == 1:
            assert abs(chain_floor(x1, y1, r) - ours(x, y, r)[0]) <= 1e-9 * ours(x, y, r)[0]
            floors["chain"] = best["chain floor"] / cells * 1e9
        for name, t in best.items():
            if np.isfinite(t):
                print(f"  d={d:<2} {name:>12} {t / cells * 1e9:6.2f} ns/cell")
        floors[d] = {k: v / cells * 1e9 for k, v in best.items()}
    chain = floors["chain"]
    for d in (12, 1):
        print(f"  d={d:<2} / chain floor: default {floors[d]['default'] / chain:.2f}, wavefront "
              f"{floors[d]['wavefront'] / chain:.2f}, row-major {floors[d]['row-major'] / chain:.2f}")

    print("\nsigns (pass 1: l1 over ternary signs, d = 48, band 5%):")
    x = np.sign(np.round(rng.normal(size=(big, 48))))
    y = np.sign(np.round(rng.normal(size=(big, 48))))
    bits = float_ = np.inf
    for _ in range(reps):
        t, rb = timed(lambda: kernel.dtw(x, y, lo, hi, "l1"), 1)
        bits = min(bits, t)
        t, rf = timed(lambda: kernel.dtw(2.0 * x, 2.0 * y, lo, hi, "l1"), 1)  # not ternary: float path
        float_ = min(float_, t)
    same = rf.distance == 2.0 * rb.distance and np.array_equal(rf.path, rb.path)
    print(f"  bit-packed {bits / cells * 1e9:.2f} ns/cell, float l1 {float_ / cells * 1e9:.2f} ns/cell, "
          f"ratio {float_ / bits:.2f}; identical distance and path: {same}")
    if not same:
        raise SystemExit("bit-packed signs disagree with the float kernel")

    print(f"\nwall {time.perf_counter() - started:.1f} s")
    x_ns, y_ns = headline[12]
    print(f"kernel: banded d=12 ns/cell ours {x_ns:.2f}, dtaidistance {y_ns:.2f}, ratio {y_ns / x_ns:.2f}")


if __name__ == "__main__":
    main()
