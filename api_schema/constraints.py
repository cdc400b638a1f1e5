"""User constraints on the alignment. Frames count from 0 in each clip's own numbering.

They are not penalties: the aligner turns them into the DTW search band (DESIGN.md step 7), so
the path honours each one exactly, within its tolerance, in both passes."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class FramePair(BaseModel):
    """Body frame `body_frame` shows the moment of hand frame `hand_frame` (± `tolerance` hand frames).

    Either frame may be given as a time in seconds instead (`body_time`, `hand_time`)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{"body_frame": 120, "hand_frame": 250}, {"body_time": 6.5, "hand_time": 13.1, "tolerance": 3}]
    })

    body_frame: int | None = Field(None, ge=0, description="Frame of the body clip (0-based).")
    hand_frame: int | None = Field(None, ge=0, description="Frame of the hand clip (0-based).")
    body_time: float | None = Field(None, ge=0, description="Seconds into the body clip, instead of body_frame.")
    hand_time: float | None = Field(None, ge=0, description="Seconds into the hand clip, instead of hand_frame.")
    tolerance: float = Field(0.0, ge=0, description="Allowed deviation, in hand-clip frames.")

    @model_validator(mode="after")
    def _one_of_each(self) -> "FramePair":
        for side in ("body", "hand"):
            frame, time = getattr(self, f"{side}_frame"), getattr(self, f"{side}_time")
            if (frame is None) == (time is None):
                raise ValueError(f"give exactly one of {side}_frame and {side}_time")
        return self


class Region(BaseModel):
    """Body frames body[0]..body[1] perform what hand frames hand[0]..hand[1] perform: the path
    enters the rectangle at its first corner, leaves it at its last, and stays inside between."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{"body": [600, 700], "hand": [1150, 1400]}]
    })

    body: tuple[int, int] = Field(description="First and last body frame of the region (inclusive).")
    hand: tuple[int, int] = Field(description="First and last hand frame of the region (inclusive).")
    tolerance: float = Field(0.0, ge=0, description="Allowed deviation of the corners, in hand-clip frames.")

    @model_validator(mode="after")
    def _ordered(self) -> "Region":
        for side in ("body", "hand"):
            a, b = getattr(self, side)
            if a < 0 or b < a:
                raise ValueError(f"{side} must be [first, last] with 0 <= first <= last, got [{a}, {b}]")
        return self


class Constraints(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{
            "pairs": [{"body_frame": 120, "hand_frame": 250}, {"body_frame": 400, "hand_frame": 790, "tolerance": 3}],
            "regions": [{"body": [600, 700], "hand": [1150, 1400]}],
        }]
    })

    pairs: list[FramePair] = Field(default_factory=list)
    regions: list[Region] = Field(default_factory=list)
