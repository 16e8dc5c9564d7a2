# GaussianLSS in a BEVDet-style detector (paper Table: NDS 34.0 / mAP 26.6 with their fork):
# ResNet-50, 256x704, CenterHead, 24 epochs AdamW (see the _base_ files). nuScenes
# v1.0-trainval, evaluated on 'val' with mmdet3d's NuScenesMetric; the v1.0-mini variant is
# gaussianlss_r50_256x704_bevdet_nus-mini.py.
_base_ = [
    '../_base_/datasets/nuscenes_det.py', '../_base_/models/gaussianlss_bevdet_r50.py',
    '../_base_/schedules/adamw_cosine_24e_det.py', '../_base_/det_runtime.py'
]
