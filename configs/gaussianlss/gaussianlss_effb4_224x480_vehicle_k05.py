# k sweep (error tolerance: each Gaussian spans mu +- k sigma): k = 0.5.
_base_ = './gaussianlss_effb4_224x480_vehicle.py'
model = dict(view_transform=dict(error_tolerance=0.5))
