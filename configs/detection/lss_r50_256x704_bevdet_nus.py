# The LSS baseline (depth x context, sum pooling) in the same BEVDet-style detector: only the
# view transformer differs from gaussianlss_r50_256x704_bevdet_nus.py (one 0.8 m grid, no
# multi-scale fusion, as LSS/BEVDet).
_base_ = './gaussianlss_r50_256x704_bevdet_nus.py'
model = dict(view_transform=dict(type='LSSBaselineTransform', bev_scales=(128, )))
