"""The in-memory motion model: a joint tree plus one float64 matrix of channel values.

Channel values stay exactly as the file had them (file order, degrees, file units), so a clip
written back out changes only where the splice wrote."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


def joint_depths(parents: list[int]) -> list[int]:
    """Depth of every joint (roots 0), for parents in any order, in linear time."""
    depth = [-1] * len(parents)
    for i in range(len(parents)):
        chain, j = [], i
        while j >= 0 and depth[j] < 0:
            chain.append(j)
            j = parents[j]
        d = depth[j] if j >= 0 else -1
        for k in reversed(chain):
            d += 1
            depth[k] = d
    return depth


@dataclass
class Joint:
    name: str
    parent: int  # index into Motion.joints; -1 for the root
    offset: np.ndarray  # (3,) rest offset from the parent, file units
    channels: list[str]  # e.g. ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    end_site: np.ndarray | None = None  # (3,) offset of the End Site child, if any
    first_channel: int = 0  # column of channels[0] in Motion.data

    @property
    def rotation_order(self) -> str:
        """Axes of the rotation channels in file order, e.g. 'ZXY' ('' if none)."""
        return "".join(c[0] for c in self.channels if c in ROTATION_CHANNELS)

    def column(self, channel: str) -> int | None:
        """Column of `channel` in Motion.data, or None when the joint lacks it."""
        try:
            return self.first_channel + self.channels.index(channel)
        except ValueError:
            return None


@dataclass
class Motion:
    joints: list[Joint]
    frame_time: float  # seconds per frame
    data: np.ndarray  # (frames, channels) float64
    name: str = "clip"
    _index: dict[str, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._index = {j.name: i for i, j in enumerate(self.joints)}

    @property
    def n_frames(self) -> int:
        return int(self.data.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.data.shape[1])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        return self.n_frames * self.frame_time

    def joint_index(self, name: str) -> int:
        return self._index[name]

    def has_joint(self, name: str) -> bool:
        return name in self._index

    def children(self, index: int) -> list[int]:
        return [i for i, j in enumerate(self.joints) if j.parent == index]

    def child_lists(self) -> list[list[int]]:
        """Children of every joint in one pass (file order)."""
        kids: list[list[int]] = [[] for _ in self.joints]
        for i, j in enumerate(self.joints):
            if j.parent >= 0:
                kids[j.parent].append(i)
        return kids

    def descendants(self, index: int) -> list[int]:
        """All joints below `index`, depth first, in file order."""
        kids = self.child_lists()
        out: list[int] = []
        stack = kids[index][::-1]
        while stack:
            i = stack.pop()
            out.append(i)
            stack.extend(kids[i][::-1])
        return out

    def joint_columns(self, index: int) -> list[int]:
        j = self.joints[index]
        return list(range(j.first_channel, j.first_channel + len(j.channels)))

    def copy(self) -> "Motion":
        joints = [
            Joint(j.name, j.parent, j.offset.copy(), list(j.channels),
                  None if j.end_site is None else j.end_site.copy(), j.first_channel)
            for j in self.joints
        ]
        return Motion(joints, self.frame_time, self.data.copy(), self.name)
