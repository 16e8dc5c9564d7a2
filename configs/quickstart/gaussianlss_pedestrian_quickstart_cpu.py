# The CPU quickstart (gaussianlss_quickstart_cpu.py) for pedestrian segmentation, with the
# pedestrian config's visibility filtering (token >= 2) in the losses and the metric.
# `python tools/quickstart.py --task pedestrian`.
_base_ = './gaussianlss_quickstart_cpu.py'
model = dict(bev_head=dict(groups=('pedestrian', ), min_visibility=2))
val_evaluator = dict(classes=['pedestrian'], min_visibility=2)
test_evaluator = val_evaluator
