# Runtime of the nuScenes detection configs: default_runtime.py, keeping the checkpoint of
# the best NDS beside the epoch checkpoints.
_base_ = './default_runtime.py'
default_hooks = dict(checkpoint=dict(
    save_best='NuScenes metric/pred_instances_3d_NuScenes/NDS', rule='greater'))
