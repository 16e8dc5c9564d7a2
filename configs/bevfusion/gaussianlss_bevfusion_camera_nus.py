# Paper: not in the paper. Camera-only BEVFusion (mmdetection3d v1.4.0 projects/BEVFusion) with
# GaussianLSSTransform as its view transformer: BEVFusion's camera-LiDAR nuScenes config (its
# pipeline, Swin-T + GeneralizedLSSFPN, SECOND + SECONDFPN BEV encoder, TransFusionHead and
# schedule) with the LiDAR branch and the fuser left out, on BEVFusion's 180 x 180 grid
# (+-54 m at 0.6 m: the head's 1440-voxel grid at 0.075 m // out_size_factor 8). Not tuned and
# not trained here: upstream fine-tunes this schedule from its LiDAR checkpoint, a camera-only
# run starts from the Swin-T ImageNet weights only.
#
# Needs, besides this plugin:
#   * a clone of mmdetection3d v1.4.0 (git checkout v1.4.0): its root on PYTHONPATH, so that
#     'projects.BEVFusion.bevfusion' imports, and in MMDET3D_ROOT, which this config reads to
#     inherit BEVFusion's config file;
#   * BEVFusion's compiled ops (cd $MMDET3D_ROOT && python projects/BEVFusion/setup.py
#     develop, CUDA): upstream's package imports bev_pool and voxelization unconditionally,
#     although the camera-only model calls neither. LiDAR-camera fusion (BEVFusion's own
#     config with type='GaussianLSSBEVFusionCamera') also needs CUDA sparse convolution
#     (spconv, or mmcv's sparse ops, which stop on a CPU): it cannot run on a CPU-only machine.
#   * nuScenes infos made by mmdet3d's tools/create_data.py (BEVFusion's data_root
#     data/nuscenes/).
#   MMDET3D_ROOT=~/mmdetection3d PYTHONPATH=~/mmdetection3d:$PYTHONPATH \
#       python tools/train.py configs/bevfusion/gaussianlss_bevfusion_camera_nus.py
# The pipeline is BEVFusion's, unchanged: it still loads the LiDAR points (its BEV
# augmentation transforms them and upstream's DepthLSSTransform uses them); this model passes
# them to the view transformer, which ignores them.
_base_ = ['{{$MMDET3D_ROOT:}}/projects/BEVFusion/configs/'
          'bevfusion_lidar-cam_voxel0075_second_secfpn_8xb4-cyclic-20e_nus-3d.py']
custom_imports = dict(imports=['projects.BEVFusion.bevfusion', 'projects.GaussianLSS.gaussianlss'],
                      allow_failed_imports=False)

image_size = (256, 704)  # BEVFusion's ImageAug3D final_dim
bev_range = (-54.0, -54.0, 54.0, 54.0)
bev_channels = 80  # what BEVFusion's DepthLSSTransform gives its fuser
model = dict(
    type='GaussianLSSBEVFusionCamera',
    data_preprocessor=dict(voxelize_cfg=None),
    pts_voxel_encoder=None, pts_middle_encoder=None, fusion_layer=None,
    view_transform=dict(
        _delete_=True, type='GaussianLSSTransform',
        in_channels=256,                             # GeneralizedLSSFPN out_channels
        out_channels=bev_channels, image_size=image_size,
        depth_range=(1.0, 60.0), num_depth_bins=118,  # BEVFusion's dbound: 1-60 m, 0.5 m bins
        bev_range=bev_range, bev_scales=(180, ),     # 0.6 m cells, the head's 180 x 180
        bev_layout='xy'),                            # rows along x, as TransFusionHead's targets
    pts_backbone=dict(in_channels=bev_channels))
# As in this project's other detection configs: the devkit submission under the run's work
# dir (upstream's NuScenesMetric has no prefix: a temporary folder), a NaN/Inf loss stopping
# the run with its terms (docs/reliability.md), and the metric that reports NDS 0 instead of
# crashing when no box is predicted.
default_hooks = dict(results_dir=dict(type='GaussianLSSResultsDirHook'),
                     non_finite_loss=dict(type='GaussianLSSNonFiniteLossHook', skip_step=False))
val_evaluator = dict(type='GaussianLSSNuScenesMetric')
test_evaluator = val_evaluator
