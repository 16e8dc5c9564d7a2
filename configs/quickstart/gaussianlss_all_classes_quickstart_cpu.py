# The CPU quickstart of gaussianlss/gaussianlss_effb4_224x480_all_classes.py: one model for
# vehicles, pedestrians (visibility >= 2) and the four map layers, the vehicle, pedestrian and
# map quickstarts' settings in one head. `python tools/quickstart.py --task all_classes`.
_base_ = './gaussianlss_map_quickstart_cpu.py'
groups = ('vehicle', 'pedestrian')
min_visibility = dict(pedestrian=2)
# (_delete_: the base head's min_visibility is an int)
model = dict(bev_head=dict(groups=groups, min_visibility=dict(_delete_=True, **min_visibility)))
val_evaluator = dict(_delete_=True, type='BEVIoUMetric', classes=[*groups, *_base_.map_layers],
                     min_visibility=min_visibility)
test_evaluator = val_evaluator
