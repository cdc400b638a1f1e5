"""ns per DTW cell, path included, on the inputs the pipeline gives its kernels; and against
dtaidistance, tslearn, dtw-python side by side.

    python bench/kernels.py [--quick]

Pipeline: one splice_motions on each of two real pairs (bench/pairs.py: CMU 13_26, 24 s; CMU
01_03, 38 s; open ends) records every call the aligner makes to the DTW module (a wrapper around
multires.dtw, two_pass.band_cost and two_pass.dtw_cost), with its features and band; then each
recorded call is timed again on its own: the capture-frame search (dtw, "sqeuclidean", on
rotation-invariant features and then soft signs, 15 Hz), pass 1 (dtw, "l1", on signs beside
float orientations, 30 Hz), pass 2 (band_cost "sqeuclidean" + one band_cost "quat_angle" per arm,
then dtw_cost, 120 Hz, around the pass-1 path). "kernel" says which forward pass runs: the
wavefront (4 rows at a time, rows of 48+ cells) or row by row. Pass 1 is also timed with each
forced, for reference.

Peers: pass 1's real features (the 01_03 pair), both clips cut to the same length n so every
library gets the same band |i - j| <= r (r = 0.3 n, pass 1's radius): ours is lo = i - r,
hi = i + r + 1, tslearn's sakoe_chiba_radius=r and dtw-python's sakoechiba window_size=r mean the
same, dtaidistance's window=w means |i - j| < w, so it gets w = r + 1. Step pattern symmetric1
for all (D = c + min of the three neighbours). Pass 1's own cost, l1, where the library has it
(tslearn dtw_path_from_metric "cityblock", dtw-python dist_method "cityblock"; dtaidistance has
none), and squared Euclidean on the same features for all four (dtaidistance and tslearn return
the square root of the path sum; we square it back). Distances must agree to 1e-9 relative;
paths are compared too. tslearn and dtw-python build the full n x m matrix whatever the band;
their ns/cell counts band cells, the work a banded kernel does. Times are the best of several
interleaved runs (the machine is shared): ratios between columns measured side by side mean more
than absolute figures. A library that is not installed is skipped (pip install -e '.[bench]').
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from handsplice.align import dtw as kernel
from handsplice.align import multires, two_pass

KERNELS = {"wavefront": 4, "row by row": 1}  # kernel._ROWS; dtw() runs the wavefront on rows of 48+ cells
PAIRS = ("cmu_13_26_wave", "cmu_01_03_climb")


def timed(fn, reps: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def forced(kind: str, fn):
    saved, kernel._ROWS = kernel._ROWS, KERNELS[kind]
    try:
        return fn()
    finally:
        kernel._ROWS = saved


def chosen_kernel(lo, hi) -> str:
    return "wavefront" if int((hi - lo).max()) >= kernel._WAVEFRONT_MIN_WIDTH else "row by row"


def record(pair_name: str) -> list[tuple[str, tuple]]:
    """Every DTW-module call of one splice, in order: (what, arguments)."""
    from pairs import make_pair

    from handsplice.pipeline import splice_motions

    calls = []
    saved = multires.dtw, two_pass.band_cost, two_pass.dtw_cost

    def dtw_(x, y, lo, hi, metric, open_begin, open_end):
        calls.append(("capture search" if metric == "sqeuclidean" else "pass 1", (x, y, lo, hi, metric, open_begin,
                                                                                  open_end)))
        return saved[0](x, y, lo, hi, metric, open_begin, open_end)

    def band_cost_(x, y, lo, hi, metric):
        calls.append((f"pass 2 band_cost {metric}", (x, y, lo, hi, metric)))
        return saved[1](x, y, lo, hi, metric)

    def dtw_cost_(cost, lo, hi, m, open_begin, open_end):
        calls.append(("pass 2 dtw_cost", (cost.copy(), lo, hi, m, open_begin, open_end)))
        return saved[2](cost, lo, hi, m, open_begin, open_end)

    pair = make_pair(pair_name, seed=1)
    multires.dtw, two_pass.band_cost, two_pass.dtw_cost = dtw_, band_cost_, dtw_cost_
    try:
        splice_motions(pair.body, pair.hand, options={"endpoints": "open"})
    finally:
        multires.dtw, two_pass.band_cost, two_pass.dtw_cost = saved
    return calls


def pipeline_table(reps: int) -> dict:
    """ns/cell of each recorded call (the last of each kind: the final capture round's)."""
    print(f"{'pair':<16} {'stage':<28} {'n':>6} {'m':>6} {'d':>3} {'cells':>11} {'kernel':>18} {'ns/cell':>8}")
    pass1 = {}
    for name in PAIRS:
        last = {what: args for what, args in record(name)}
        for what, args in last.items():
            if what.startswith("pass 2 band_cost"):
                x, y, lo, hi, metric = args
                fn, label = (lambda a=args: kernel.band_cost(*a)), "band_cost"
                n, m, d = len(x), len(y), x.shape[1]
            elif what == "pass 2 dtw_cost":
                cost, lo, hi, m = args[:4]
                fn, label = (lambda a=args: kernel.dtw_cost(*a)), "packed " + chosen_kernel(lo, hi)
                n, d = len(lo), 0
            else:
                x, y, lo, hi = args[:4]
                fn, label = (lambda a=args: kernel.dtw(*a)), chosen_kernel(lo, hi)
                n, m, d = len(x), len(y), x.shape[1]
                if what == "pass 1":
                    pass1[name] = args
            cells = int((hi - lo).sum())
            t, _ = timed(fn, reps)
            print(f"{name:<16} {what:<28} {n:>6} {m:>6} {d:>3} {cells:>11,} {label:>18} {t / cells * 1e9:8.2f}",
                  flush=True)
    print("\npass 1 with each kernel forced (same inputs):")
    for name, args in pass1.items():
        cells = int((args[3] - args[2]).sum())
        ref = kernel.dtw(*args)
        figures = []
        for kind in KERNELS:
            t, r = timed(lambda kind=kind: forced(kind, lambda: kernel.dtw(*args)), reps)
            assert r.distance == ref.distance and np.array_equal(r.path, ref.path), kind
            figures.append(f"{kind} {t / cells * 1e9:.2f}")
        print(f"  {name:<16} ns/cell: " + ", ".join(figures))
    return pass1


# ---------------------------------------------------------------------------------------------
# peers, on equal lengths and the band |i - j| <= r


def ours(x, y, r, metric):
    n = len(x)
    i = np.arange(n)
    res = kernel.dtw(x, y, np.maximum(i - r, 0), np.minimum(i + r + 1, n), metric)
    return res.distance, res.path


def dtai(x, y, r, metric):
    from dtaidistance import dtw as ddtw
    path, dist = ddtw.warping_path(x, y, include_distance=True, use_ndim=True, use_c=True, window=r + 1)
    return dist ** 2, np.asarray(path, np.int64)


def tslearn_(x, y, r, metric):
    from tslearn.metrics import dtw_path, dtw_path_from_metric
    if metric == "l1":
        path, dist = dtw_path_from_metric(x, y, metric="cityblock", global_constraint="sakoe_chiba",
                                          sakoe_chiba_radius=r)
        return dist, np.asarray(path, np.int64)
    path, dist = dtw_path(x, y, global_constraint="sakoe_chiba", sakoe_chiba_radius=r)
    return dist ** 2, np.asarray(path, np.int64)


def dtwpython(x, y, r, metric):
    import dtw as dp
    a = dp.dtw(x, y, dist_method="cityblock" if metric == "l1" else "sqeuclidean", step_pattern=dp.symmetric1,
               window_type="sakoechiba", window_args={"window_size": r})
    return a.distance, np.stack([a.index1, a.index2], 1).astype(np.int64)


PEERS = {"dtaidistance": (dtai, "dtaidistance"), "tslearn": (tslearn_, "tslearn"), "dtw-python": (dtwpython, "dtw")}


def peer_table(x_all, y_all, sizes, reps: int) -> dict:
    installed = {name: fn for name, (fn, module) in PEERS.items() if importlib.util.find_spec(module)}
    missing = sorted(set(PEERS) - set(installed))
    if missing:
        print(f"  not installed, skipped: {', '.join(missing)} (pip install -e '.[bench]')")
    headline = {}
    for metric in ("l1", "sqeuclidean"):
        libs = {"ours": ours} | {k: v for k, v in installed.items() if metric == "sqeuclidean" or k != "dtaidistance"}
        for n in sizes:
            x, y = np.ascontiguousarray(x_all[:n]), np.ascontiguousarray(y_all[:n])
            r = int(np.ceil(0.3 * n))
            cells = int((np.minimum(np.arange(n) + r + 1, n) - np.maximum(np.arange(n) - r, 0)).sum())
            out = {name: fn(x[:64], y[:64], 20, metric) for name, fn in libs.items()}  # warm
            times = dict.fromkeys(libs, np.inf)
            for _ in range(reps):  # interleaved, best of reps
                for name, fn in libs.items():
                    t, out[name] = timed(lambda fn=fn: fn(x, y, r, metric), 1)
                    times[name] = min(times[name], t)
            ref_d, ref_p = out["ours"]
            base = times["ours"] / cells * 1e9
            for name in libs:
                dist, path = out[name]
                if abs(dist - ref_d) > 1e-9 * abs(ref_d):
                    raise SystemExit(f"{name} disagrees with ours ({metric}, n={n}): {dist} vs {ref_d}")
                same = path.shape == ref_p.shape and bool(np.array_equal(path, ref_p))
                ns = times[name] / cells * 1e9
                headline[(metric, n, name)] = ns
                print(f"  {metric:<11} n={n:<5} d={x.shape[1]} cells={cells:>10,} {name:>12} {ns:8.2f} ns/cell "
                      f"x{ns / base:6.2f} of ours  distance ok  path {'same' if same else 'DIFFERS (a tie)'}",
                      flush=True)
    return headline


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats, smaller peer inputs")
    args = ap.parse_args()
    started = time.perf_counter()
    reps = 2 if args.quick else 4
    kernel.warm_up()
    pass1 = pipeline_table(reps)
    x, y = pass1[PAIRS[-1]][:2]
    n = min(len(x), len(y))
    sizes = [min(n, 600)] if args.quick else [min(n, 600), n]
    print(f"\npeers on pass 1's features ({PAIRS[-1]}, d = {x.shape[1]}), band |i - j| <= 0.3 n, best of {reps}:")
    headline = peer_table(x, y, sizes, reps)
    print(f"\nwall {time.perf_counter() - started:.1f} s")
    big = sizes[-1]
    for metric, peer in (("l1", "tslearn"), ("sqeuclidean", "dtaidistance")):
        if (metric, big, peer) in headline:
            o, p = headline[(metric, big, "ours")], headline[(metric, big, peer)]
            print(f"kernel: pass-1 features {metric} n={big} ns/cell ours {o:.2f}, {peer} {p:.2f}, ratio {p / o:.2f}")


if __name__ == "__main__":
    main()
