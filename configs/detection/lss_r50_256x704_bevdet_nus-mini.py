# lss_r50_256x704_bevdet_nus.py on nuScenes v1.0-mini (mini_train / mini_val); infos as in
# gaussianlss_r50_256x704_bevdet_nus-mini.py.
_base_ = './gaussianlss_r50_256x704_bevdet_nus-mini.py'
model = dict(view_transform=dict(type='LSSBaselineTransform', bev_scales=(128, )))
