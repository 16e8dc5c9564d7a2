# nuScenes camera-only 3D detection data (BEVDet-style): six cameras at 256x704, the ten
# detection classes with velocity, BEV +-51.2 m, evaluation with mmdet3d's NuScenesMetric
# (devkit NDS/mAP; v1.0-trainval -> 'val', v1.0-mini -> 'mini_val', chosen by the info
# files' metainfo version) in the plugin's GaussianLSSNuScenesMetric, which reports NDS 0
# instead of crashing when no box is predicted. The ten classes are in mmdet3d's order; the
# CenterHead tasks of the model config follow it. Dataset, data root, cameras and loaders:
# nuscenes.py.
_base_ = './nuscenes.py'
camera_order = _base_.camera_order
class_names = ['car', 'truck', 'trailer', 'bus', 'construction_vehicle', 'bicycle',
               'motorcycle', 'pedestrian', 'traffic_cone', 'barrier']
image_size = (256, 704)
point_cloud_range = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]

train_pipeline = [
    dict(type='LoadGaussianLSSMultiViewImages', camera_order=camera_order),
    dict(type='LoadGaussianLSSAnnotations3D'),
    # BEVDet's image augmentation: scale 0.38-0.55 of 1600x900, random crop keeping the
    # bottom rows, rotation +-5.4 deg, horizontal flip
    dict(type='GaussianLSSImageAug', final_size=image_size, resize_lim=(0.38, 0.55),
         bot_pct_lim=(0.0, 0.0), rot_lim=(-5.4, 5.4), rand_flip=True),
    # BEV augmentation: rotation +-22.5 deg, scale 0.95-1.05, x/y flips (rotates velocities)
    dict(type='GaussianLSSBEVAug', rot_range=(-0.3927, 0.3927), scale_ratio_range=(0.95, 1.05),
         flip_x_prob=0.5, flip_y_prob=0.5),
    dict(type='ObjectRangeFilter', point_cloud_range=point_cloud_range),
    dict(type='ObjectNameFilter', classes=class_names),
    dict(type='PackGaussianLSSInputs', keys=['img', 'gt_bboxes_3d', 'gt_labels_3d']),
]
test_pipeline = [
    dict(type='LoadGaussianLSSMultiViewImages', camera_order=camera_order),
    # BEVDet's test view: fit the width (1600 -> 704, scale 0.44), keep the bottom 256 rows
    dict(type='GaussianLSSImageAug', final_size=image_size, resize_lim=None, test_mode=True),
    dict(type='GaussianLSSBEVAug', test_mode=True),
    dict(type='PackGaussianLSSInputs', keys=['img']),
]

metainfo = dict(classes=class_names)
train_dataloader = dict(dataset=dict(
    pipeline=train_pipeline, metainfo=metainfo,
    # mmdet3d's detection convention: drop boxes without LiDAR/radar points (the devkit does
    # not evaluate them either)
    keep_empty_boxes=False))
val_dataloader = dict(dataset=dict(pipeline=test_pipeline, metainfo=metainfo,
                                   with_ann_in_test=False))
test_dataloader = val_dataloader

# jsonfile_prefix stays None here: the default runtime's GaussianLSSResultsDirHook sets it to
# <work_dir>/results when the loop starts, so results_nusc.json lands at
# <work_dir>/results/pred_instances_3d/results_nusc.json under any runner (ours, mmdet3d's
# tools/test.py, mim). A prefix set explicitly (config, --cfg-options) is kept.
# GaussianLSSNuScenesMetric: mmdet3d's NuScenesMetric that reports NDS 0 / mAP 0 with a
# warning when no box was predicted (the devkit itself stops on an empty submission)
val_evaluator = dict(
    type='GaussianLSSNuScenesMetric', data_root=_base_.data_root,
    ann_file=_base_.data_root + 'nuscenes_infos_val.pkl', metric='bbox', jsonfile_prefix=None,
    backend_args=_base_.backend_args,
    # the submission's meta block (the devkit's required fields): camera only
    modality=dict(use_camera=True, use_lidar=False, use_radar=False, use_map=False,
                  use_external=False))
test_evaluator = val_evaluator
