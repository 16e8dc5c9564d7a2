# Depth ablation: camera depth 1-61 m in 128 bins.
_base_ = './gaussianlss_effb4_224x480_vehicle.py'
model = dict(view_transform=dict(depth_range=(1.0, 61.0), num_depth_bins=128))
