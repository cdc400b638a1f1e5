"""Time alignment of a hand clip to a body clip: banded DTW kernels, search bands, warps."""
