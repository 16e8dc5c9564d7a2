"""Analysis tools: the model and op benchmarks, the k sweep, IoU against distance, depth
uncertainty against LiDAR, retained Gaussians, training-log plots, the quickstart ablation grid
and the detection-geometry check. The code they share is
``projects.GaussianLSS.gaussianlss_tools``."""
