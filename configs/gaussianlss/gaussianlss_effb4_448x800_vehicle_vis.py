# As gaussianlss_effb4_448x800_vehicle, with visibility filtering (token >= 2).
_base_ = './gaussianlss_effb4_448x800_vehicle.py'
model = dict(bev_head=dict(min_visibility=2))
val_evaluator = dict(min_visibility=2)
test_evaluator = val_evaluator
