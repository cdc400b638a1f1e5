"""handsplice: align separately captured hand motion to body motion and splice the fingers in."""

__version__ = "0.1.0"
