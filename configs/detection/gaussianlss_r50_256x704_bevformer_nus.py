# GaussianLSS in a BEVFormer-style query detector (paper Table: NDS 34.0 / mAP 26.6 is the
# BEVDet-style result; BEVFormer itself reports 35.4 / 25.2): ResNet-50, 256x704, the
# rendered BEV decoded by 900 object queries (deformable attention, Hungarian matching,
# NMS-free top-300), 24 epochs AdamW (see the _base_ files). nuScenes v1.0-trainval,
# evaluated on 'val' with mmdet3d's NuScenesMetric. The LSS baseline in the same detector is
# lss_r50_256x704_bevformer_nus.py.
_base_ = [
    '../_base_/datasets/nuscenes_det.py', '../_base_/models/gaussianlss_bevformer_r50.py',
    '../_base_/schedules/adamw_cosine_24e_det.py', '../_base_/det_runtime.py'
]
