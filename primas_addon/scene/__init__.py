"""Building and reading Blender scenes: cameras, markers, calibration objects."""
