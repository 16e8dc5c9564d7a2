# The LSS baseline (depth x context, sum pooling) in the BEVFormer-style query detector: the
# same backbone, BEV grid, BEV encoder, query head, data and schedule as
# gaussianlss_r50_256x704_bevformer_nus.py; only the view transformer differs (the one line
# `--cfg-options model.view_transform.type=LSSBaselineTransform` gives the same model).
_base_ = './gaussianlss_r50_256x704_bevformer_nus.py'
model = dict(view_transform=dict(type='LSSBaselineTransform'))
val_evaluator = dict(jsonfile_prefix='work_dirs/{{fileBasenameNoExtension}}/results')
test_evaluator = val_evaluator
