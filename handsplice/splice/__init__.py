"""Splice: sample the hand clip at warped times and write its fingers onto the body clip."""

from handsplice.splice.rotations import slerp_sample
from handsplice.splice.splice import WRIST_MODES, finger_pairs, splice_hand

__all__ = ["WRIST_MODES", "finger_pairs", "slerp_sample", "splice_hand"]
