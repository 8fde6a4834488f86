"""Layer 3, the analyses: two-image matching (``matching``, ``refinement``), tracking through a
sequence (``tracking``), strain (``strain``), virtual gauges (``gauges``), camera calibration
(``calibration``), with their grid, image, mask and vector-filter helpers."""
