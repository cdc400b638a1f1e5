"""Motion data: the skeleton/motion model, BVH I/O, forward kinematics, joint roles."""

from handsplice.motion.skeleton import Joint, Motion

__all__ = ["Joint", "Motion"]
