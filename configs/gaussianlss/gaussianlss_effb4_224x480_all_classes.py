# Paper: not in the paper. The authors train one model per class (vehicle, pedestrian, map);
# this is one model for all of them: one lifting, one decoder, and one head with the vehicle
# and pedestrian groups (segmentation, centerness, offset each) plus the four map layers of
# the map config. The losses and metric keep each task's own rules: vehicles unfiltered,
# pedestrians with visibility filtering (token >= 2, as the pedestrian config), map layers
# never filtered. Needs the nuScenes map expansion in data/nuscenes/maps/expansion/.
_base_ = './gaussianlss_effb4_224x480_map.py'
groups = ('vehicle', 'pedestrian')
min_visibility = dict(pedestrian=2)
model = dict(bev_head=dict(
    _delete_=True, type='GaussianLSSBEVSegHead', in_channels=128, groups=groups,
    map_layers=_base_.map_layers, with_seg=True, with_center=True, with_offset=True,
    min_visibility=min_visibility, offset_region='all', seg_prior=None,
    loss_seg=dict(type='GaussianLSSFocalLoss', alpha=-1.0, gamma=2.0, loss_weight=1.0),
    loss_center=dict(type='GaussianLSSCenternessLoss', loss_weight=2.0),
    loss_offset=dict(type='GaussianLSSOffsetLoss', loss_weight=0.1),
    loss_map=dict(type='GaussianLSSFocalLoss', loss_weight=1.0)))
val_evaluator = dict(_delete_=True, type='BEVIoUMetric', classes=[*groups, *_base_.map_layers],
                     min_visibility=min_visibility)
test_evaluator = val_evaluator
