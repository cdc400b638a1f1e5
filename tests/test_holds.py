"""Where one performer pauses, the warp keeps the hold's corners: on a clean pair (the same
performance captured twice, differing only in timing: a tempo warp of 0.5-2x, a hold in each clip,
60 and 120 fps, the hand's lead-in and lead-out) no body frame shows a moment more than 100 ms off,
the point from which finger desync is seen.

Where both clips are still (cmu_138_36_story's first 0.7 s: a quiet start, as real captures have)
there is no timing to recover: the warp continues the tempo of the motion beside it, and where
that guess is more than 100 ms off, the frames are flagged low_confidence (up to ~0.35 s with
open endpoints; bench/ACCURACY.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from handsplice.pipeline import splice_motions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

CASES = [("cmu_13_26_wave", 2, "open"), ("cmu_138_35_story", 1, "open"), ("cmu_138_35_story", 1, "fixed"),
         ("cmu_01_01_jumps", 0, "fixed"), ("cmu_01_03_climb", 1, "open"), ("cmu_01_03_climb", 1, "fixed"),
         ("cmu_138_36_story", 0, "open"), ("cmu_138_36_story", 1, "fixed")]
QUIET = [("cmu_138_36_story", 0, "fixed"), ("cmu_138_36_story", 1, "open"), ("cmu_138_36_story", 2, "open")]


def _errors(clip, seed, endpoints):
    from pairs import make_pair

    pair = make_pair(clip, seed=seed, clean=True, lead_in_out=endpoints == "open")
    result = splice_motions(pair.body, pair.hand, options={"endpoints": endpoints})
    frames = np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]], float)
    return pair.motion_time_error(frames), result.alignment["low_confidence"]


@pytest.mark.parametrize("clip, seed, endpoints", CASES)
def test_no_frame_is_more_than_100_ms_off_on_a_clean_pair_with_holds(mocap_dir, clip, seed, endpoints):
    err, _ = _errors(clip, seed, endpoints)
    assert np.isnan(err).mean() < 0.05  # the body's frames are matched, not dropped
    worst = int(np.nanargmax(err))
    assert err[worst] <= 0.100, f"body frame {worst} is {err[worst] * 1000:.0f} ms off"


@pytest.mark.parametrize("clip, seed, endpoints", QUIET)
def test_where_both_clips_are_still_the_animator_is_told(mocap_dir, clip, seed, endpoints):
    """A quiet start in both clips carries no timing: every frame more than 100 ms off lies in a
    low_confidence stretch, which covers the start; outside them no frame is."""
    err, stretches = _errors(clip, seed, endpoints)
    flagged = np.zeros(len(err), bool)
    for first, last in stretches:
        flagged[first:last + 1] = True
    assert flagged[: len(err) // 20].all()  # the still start
    outside = np.where(flagged, 0.0, np.nan_to_num(err))
    worst = int(np.argmax(outside))
    assert outside[worst] <= 0.100, f"body frame {worst} is {outside[worst] * 1000:.0f} ms off and not flagged"
