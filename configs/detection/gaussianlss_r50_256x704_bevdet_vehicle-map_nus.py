# Detection + BEV segmentation from one GaussianLSS BEV: the detector of
# gaussianlss_r50_256x704_bevdet_nus.py plus a U-Net decoder and GaussianLSSBEVSegHead
# (vehicle segmentation/centerness/offset and the four map layers) on the same view
# transformer output (128 x 128, 0.8 m; the segmentation targets are built on that grid).
# Evaluated with NuScenesMetric (NDS/mAP) and BEVIoUMetric. Needs the nuScenes map expansion
# in data/nuscenes/maps/expansion/.
_base_ = './gaussianlss_r50_256x704_bevdet_nus.py'
data_root = 'data/nuscenes/'  # as the base (a base placeholder cannot take part in '+')
camera_order = {{_base_.camera_order}}
class_names = {{_base_.class_names}}
image_size = {{_base_.image_size}}
point_cloud_range = {{_base_.point_cloud_range}}
bev_range = {{_base_.bev_range}}
bev_channels = {{_base_.bev_channels}}
bev_resolution = 0.8
map_layers = ('drivable_area', 'ped_crossing', 'walkway', 'divider')
seg_stages = [
    # before the box filters: they do not filter the category/visibility arrays
    dict(type='GaussianLSSBEVTargets', bev_range=bev_range, resolution=bev_resolution),
    dict(type='GaussianLSSMapLayers', data_root=data_root, layers=map_layers,
         bev_range=bev_range, resolution=bev_resolution),
]
train_pipeline = [
    dict(type='LoadGaussianLSSMultiViewImages', camera_order=camera_order),
    dict(type='LoadGaussianLSSAnnotations3D'),
    dict(type='GaussianLSSImageAug', final_size=image_size, resize_lim=(0.38, 0.55),
         bot_pct_lim=(0.0, 0.0), rot_lim=(-5.4, 5.4), rand_flip=True),
    dict(type='GaussianLSSBEVAug', rot_range=(-0.3927, 0.3927), scale_ratio_range=(0.95, 1.05),
         flip_x_prob=0.5, flip_y_prob=0.5),
    *seg_stages,
    dict(type='ObjectRangeFilter', point_cloud_range=point_cloud_range),
    dict(type='ObjectNameFilter', classes=class_names),
    dict(type='PackGaussianLSSInputs', keys=['img', 'gt_bboxes_3d', 'gt_labels_3d']),
]
test_pipeline = [
    dict(type='LoadGaussianLSSMultiViewImages', camera_order=camera_order),
    dict(type='LoadGaussianLSSAnnotations3D'),
    dict(type='GaussianLSSImageAug', final_size=image_size, resize_lim=None, test_mode=True),
    dict(type='GaussianLSSBEVAug', test_mode=True),
    *seg_stages,
    dict(type='PackGaussianLSSInputs', keys=['img']),
]
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
# the segmentation protocol (CVT/GaussianLSS) scores every annotated box, with or without
# LiDAR points; the detection metric reads its ground truth from the devkit instead
val_dataloader = dict(dataset=dict(pipeline=test_pipeline, with_ann_in_test=True,
                                   keep_empty_boxes=True))
test_dataloader = val_dataloader

model = dict(
    seg_decoder=dict(type='GaussianLSSUNetDecoder', in_channels=bev_channels,
                     channels=(64, 64, 128), out_channels=64, num_blocks=2),
    seg_head=dict(
        type='GaussianLSSBEVSegHead', in_channels=64, groups=('vehicle', ),
        map_layers=map_layers, with_seg=True, with_center=True, with_offset=True,
        loss_seg=dict(type='GaussianLSSFocalLoss', alpha=-1.0, gamma=2.0, loss_weight=1.0),
        loss_center=dict(type='GaussianLSSCenternessLoss', loss_weight=2.0),
        loss_offset=dict(type='GaussianLSSOffsetLoss', loss_weight=0.1),
        loss_map=dict(type='GaussianLSSFocalLoss', loss_weight=1.0)))

val_evaluator = [
    dict(type='NuScenesMetric', data_root=data_root,
         ann_file=data_root + 'nuscenes_infos_val.pkl', metric='bbox',
         jsonfile_prefix='work_dirs/{{fileBasenameNoExtension}}/results',
         modality=dict(use_camera=True, use_lidar=False, use_radar=False, use_map=False,
                       use_external=False)),
    dict(type='BEVIoUMetric', classes=['vehicle', *map_layers], min_visibility=0),
]
test_evaluator = val_evaluator
