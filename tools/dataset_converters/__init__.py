"""Dataset converters: the synthetic nuScenes generator's command line and the info files of a
nuScenes root (mmdet3d v2 format plus the GaussianLSS keys)."""
