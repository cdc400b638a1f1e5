"""Plots a person can judge an alignment by at a glance: the pass-1 cost matrix with its band,
the constraints and both paths; and the warp curve (hand time against body time)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from handsplice.align.two_pass import pass1_features  # noqa: E402

PLOT_CELLS = 400  # longest side of the plotted cost matrix


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def _cost_matrix(result, warp) -> bytes:
    body, hand = result.alignment["body"], result.alignment["hand"]
    sides = warp.sides
    duration = max((body["frames"] - 1) / body["fps"], (hand["frames"] - 1) / hand["fps"])
    rate = min(warp.pass1.fps, PLOT_CELLS / max(duration, 1e-6))
    fb, fh = pass1_features([result.body_tracks[s] for s in sides], [result.hand_tracks[s] for s in sides],
                            body["frames"], hand["frames"], warp.capture_rotation, rate, result.settings)
    cost = np.abs(fb[:, None, :] - fh[None, :, :]).sum(axis=-1)
    fig, ax = plt.subplots(figsize=(7, 6))
    extent = (0, (len(fh) - 1) / rate, (len(fb) - 1) / rate, 0)
    image = ax.imshow(cost, aspect="auto", cmap="viridis", extent=extent, interpolation="nearest")
    fig.colorbar(image, ax=ax, label="pass-1 cost (sign mismatches)")
    for p, colour, label in ((warp.pass1, "white", "pass-1 band"), (warp.pass2, "orange", "pass-2 band")):
        rows = np.arange(p.n_rows) / p.fps
        ax.plot(p.lo / p.fps, rows, color=colour, lw=0.6, ls="--", label=label)
        ax.plot((p.hi - 1) / p.fps, rows, color=colour, lw=0.6, ls="--")
    ax.plot(warp.pass1.path[:, 1] / warp.pass1.fps, warp.pass1.path[:, 0] / warp.pass1.fps, color="red", lw=1,
            label="pass-1 path")
    ax.plot(warp.pass2.path[:, 1] / warp.pass2.fps, warp.pass2.path[:, 0] / warp.pass2.fps, color="magenta",
            lw=0.8, label="pass-2 path")
    _constraints(ax, result, swap=True)
    ax.set_xlabel("hand clip time (s)")
    ax.set_ylabel("body clip time (s)")
    ax.set_title(f"cost matrix and DTW paths ({'+'.join(sides)})")
    ax.legend(loc="lower left", fontsize=7)
    return _png(fig)


def _constraints(ax, result, swap: bool) -> None:
    tc = result.time_constraints
    for b, lo, hi in tc.pins:
        mid = 0.5 * (lo + hi)
        x, y, xerr, yerr = (mid, b, [[mid - lo], [hi - mid]], None) if swap else (b, mid, None, [[mid - lo], [hi - mid]])
        ax.errorbar(x, y, xerr=xerr, yerr=yerr, fmt="o", color="cyan", ms=4, capsize=3)
    for b0, b1, h0, h1, _ in tc.regions:
        xs, ys = ([h0, h1, h1, h0, h0], [b0, b0, b1, b1, b0]) if swap else ([b0, b1, b1, b0, b0], [h0, h0, h1, h1, h0])
        ax.plot(xs, ys, color="cyan", lw=1)


def _warp_curve(result) -> bytes:
    doc = result.alignment
    body_t = np.array(doc["body_frame_time"])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    curves = {k: v["hand_frame_for_body_frame"] for k, v in doc["warps"].items() if "hand_frame_for_body_frame" in v}
    curves = curves or {"both": doc["hand_frame_for_body_frame"]}
    fps = doc["hand"]["fps"]
    for key, frames in curves.items():
        hand_t = np.array([np.nan if v is None else v / fps for v in frames])
        ax.plot(body_t, hand_t, lw=1.2, label=f"warp ({key})")
    ax.plot(body_t, body_t * ((doc["hand"]["frames"] - 1) / fps) / max(body_t[-1], 1e-9), color="grey", lw=0.6,
            ls=":", label="uniform scaling")
    _constraints(ax, result, swap=False)
    ax.set_xlabel("body clip time (s)")
    ax.set_ylabel("hand clip time (s)")
    ax.set_title("time warp")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _png(fig)


def render_report(result) -> dict[str, bytes]:
    """PNG plots of one splice: {'cost_matrix.png' (or one per side), 'warp.png'}."""
    out = {}
    for key, warp in result.warps.items():
        name = "cost_matrix.png" if key == "both" else f"cost_matrix_{key}.png"
        out[name] = _cost_matrix(result, warp)
    out["warp.png"] = _warp_curve(result)
    return out
