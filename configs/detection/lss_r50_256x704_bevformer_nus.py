# The LSS baseline (depth x context, sum pooling) in the BEVFormer-style query detector: the
# same backbone, BEV grid, BEV encoder, query head, data and schedule as
# gaussianlss_r50_256x704_bevformer_nus.py; only the view transformer differs (one 0.8 m grid,
# no multi-scale fusion, as LSS/BEVDet and lss_r50_256x704_bevdet_nus.py;
# `--cfg-options model.view_transform.type=LSSBaselineTransform` alone swaps the transformer
# and keeps the three fused grids).
_base_ = './gaussianlss_r50_256x704_bevformer_nus.py'
model = dict(view_transform=dict(type='LSSBaselineTransform', bev_scales=(128, )))
