# Paper Table 1, GaussianLSS (EN-b4), vehicle, 224x480, visibility filtering: 42.8 IoU, as the
# authors' code trains it: gaussianlss_effb4_224x480_vehicle_official.py with visibility
# filtering (nuScenes token >= 2) in the losses and the metric. The config of the authors'
# released visibility-2 checkpoint (effb4_224_480_2.ckpt;
# tools/model_converters/convert_official_checkpoint.py converts it onto this model, which has
# the same tensors as the vehicle one).
_base_ = './gaussianlss_effb4_224x480_vehicle_official.py'
model = dict(bev_head=dict(min_visibility=2))
val_evaluator = dict(min_visibility=2)
test_evaluator = val_evaluator
