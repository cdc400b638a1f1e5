"""Pydantic models shared by the CLI, the service and the workers."""

from api_schema.constraints import Constraints, FramePair, Region
from api_schema.options import SpliceOptions

__all__ = ["Constraints", "FramePair", "Region", "SpliceOptions"]
