"""Options of one splice, shared by the CLI flags and the API's `options` JSON."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class JointMap(BaseModel):
    """Explicit joint names for one side of one clip; overrides the name-based guess."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    forearm: str | None = None
    hand: str | None = None
    fingers: list[str] | None = Field(None, description="Finger joints (roots of the finger chains or all of them).")


class ClipJointMap(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    left: JointMap | None = None
    right: JointMap | None = None
    torso: str | None = Field(None, description="Joint the shoulders hang from (body clip only).")


class JointMaps(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{"body": {"left": {"forearm": "LeftForeArm", "hand": "LeftHand"}},
                      "hand": {"left": {"hand": "WRIST"}}}]
    })

    body: ClipJointMap | None = None
    hand: ClipJointMap | None = None


class SpliceOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{"side": "both", "wrist": "body", "endpoints": "fixed"}]
    })

    side: Literal["left", "right", "both"] = Field(
        "both", description="Which hands to splice. A hand clip whose joints carry no side is this side.")
    wrist: Literal["body", "hand", "blend"] = Field(
        "body", description="Wrist rotation: keep the body's, take the hand clip's (relative to the forearm), or blend.")
    endpoints: Literal["fixed", "open"] = Field(
        "fixed", description="fixed: first and last frames match; open: the hand clip may have extra lead-in/lead-out.")
    per_side_warp: bool = Field(False, description="Align each hand on its own instead of one warp for both.")
    joint_map: JointMaps | None = None
    band_pass1: float | None = Field(
        None, gt=0, le=1, description="Pass-1 band half-width as a fraction of the clip length (default: automatic).")
    band_pass2: int | None = Field(
        None, ge=1, le=1000, description="Pass-2 band half-width around the pass-1 path, in frames of the common rate.")
    body_take: str | None = Field(
        None, min_length=1, max_length=512,
        description="Take of the body file (FBX stack / USD SkelAnimation): its exact name, else a unique "
                    "case-insensitive suffix. Needed when the file has several takes.")
    hand_take: str | None = Field(
        None, min_length=1, max_length=512, description="Take of the hand file, as body_take.")
    body_armature: str | None = Field(
        None, min_length=1, max_length=512,
        description="Armature (skeleton) of the body FBX: its exact name, else a unique case-insensitive suffix. "
                    "Needed when the file has several and the take animates more than one (or none).")
    hand_armature: str | None = Field(
        None, min_length=1, max_length=512, description="Armature of the hand FBX, as body_armature.")
    output_format: Literal["bvh", "fbx", "usd", "usda", "usdz"] | None = Field(
        None, description="Format of the result (usd = binary usdc). Default: the body file's format.")
    timecode: Literal["ignore", "prior", "trust"] = Field(
        "prior", description="Timecodes (the root's per-frame timecode, else the take's start), where both files "
                             "carry one: ignore them; prior: report the offset and search pass 1 within "
                             "timecode_window_s of the timecode line; trust: align by timecode alone.")
    timecode_window_s: float = Field(
        2.0, gt=0, le=3600, description="timecode=prior: half-width (s) of pass 1's search around the timecode line, "
                                        "for jam error and drift. Where it leaves no path the automatic band is "
                                        "used and the alignment's timecode report says so.")
