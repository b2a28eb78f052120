"""Camera calibration: the shared bundle adjustment, DLT, plate (SMAC) and quality figures."""
