# Runtime of the GaussianLSS configs (mmengine Runner): hooks, logging, environment.
default_scope = 'mmdet3d'
# Importing the plugin package registers all of its modules in mmdet3d's registries.
custom_imports = dict(
    imports=['projects.GaussianLSS.gaussianlss'],
    allow_failed_imports=False)

default_hooks = dict(
    timer=dict(type='IterTimerHook'),
    logger=dict(type='LoggerHook', interval=50),
    param_scheduler=dict(type='ParamSchedulerHook'),
    checkpoint=dict(type='CheckpointHook', interval=1, max_keep_ckpts=3),
    # iter_<N>.pth every 1000 iterations (about a quarter of a nuScenes epoch at batch 8),
    # the last 2 kept, beside the epoch checkpoints: a crash costs at most 1000 iterations
    # (tools/train.py --resume takes the newest of either kind; docs/reliability.md).
    # Off: interval=-1 (mmengine does not take None for a hook it does not define).
    iter_checkpoint=dict(type='GaussianLSSIterCheckpointHook', interval=1000, max_keep_ckpts=2),
    # Python/numpy/torch seeded from (seed, iteration) before every training iteration: the
    # main process's draws (GridMask, dropout) repeat exactly after a resume
    train_seed=dict(type='GaussianLSSIterSeedHook'),
    sampler_seed=dict(type='DistSamplerSeedHook'),
    visualization=dict(type='Det3DVisualizationHook'),
    # NuScenesMetric's jsonfile_prefix, when unset, becomes <work_dir>/results (the plugin's
    # hook): the submission follows --work-dir under any runner, mmdet3d's and mim's included
    results_dir=dict(type='GaussianLSSResultsDirHook'),
    # a NaN/Inf loss stops the run before its step reaches the weights, naming the iteration
    # and the loss terms; skip such steps instead with
    # --cfg-options default_hooks.non_finite_loss.skip_step=True (docs/reliability.md)
    non_finite_loss=dict(type='GaussianLSSNonFiniteLossHook', skip_step=False),
    # per epoch, the training samples that the dataset's skip_bad_samples left out (nothing
    # while it is off, the default)
    skipped_samples=dict(type='GaussianLSSSkippedSamplesHook'),
    # when training starts: a loud warning when GPUs x train_dataloader.batch_size is not the
    # recipe's total batch (auto_scale_lr.base_batch_size, 8 in the nuScenes configs)
    total_batch=dict(type='GaussianLSSTotalBatchHook'))

env_cfg = dict(
    cudnn_benchmark=False,
    mp_cfg=dict(mp_start_method='fork', opencv_num_threads=0),
    # timeout (s): how long a rank waits in a collective for a peer that hangs before it
    # stops with an error (a peer that dies is stopped by torchrun within seconds); longer
    # than the longest wait of a healthy run (rank 0's nuScenes evaluation)
    dist_cfg=dict(backend='nccl', timeout=1800))

log_processor = dict(type='LogProcessor', window_size=50, by_epoch=True)
log_level = 'INFO'
load_from = None
resume = False
randomness = dict(seed=0)

vis_backends = [dict(type='LocalVisBackend')]
visualizer = dict(type='Det3DLocalVisualizer', vis_backends=vis_backends, name='visualizer')
