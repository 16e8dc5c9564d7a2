"""Camera-only 3D detectors that wire a view transformer into a detection head."""
