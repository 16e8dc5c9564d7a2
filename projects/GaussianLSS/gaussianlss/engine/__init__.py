"""Training-loop pieces of the plugin: mmengine hooks, the exact-resume train loop and weight
initializers."""
from .checkpoint_match_hook import GaussianLSSCheckpointMatchHook  # noqa: F401
from .exact_resume import (GaussianLSSEpochBasedTrainLoop,  # noqa: F401
                           GaussianLSSIterCheckpointHook, GaussianLSSIterSeedHook)
from .non_finite_loss_hook import GaussianLSSNonFiniteLossHook  # noqa: F401
from .pretrained_init import GaussianLSSPretrainedInit  # noqa: F401
from .results_dir_hook import GaussianLSSResultsDirHook  # noqa: F401
from .retained_gaussians_hook import (GaussianLSSRetainedGaussiansHook,  # noqa: F401
                                      find_view_transform)
from .show_results_hook import GaussianLSSShowResultsHook  # noqa: F401
from .skipped_samples_hook import GaussianLSSSkippedSamplesHook  # noqa: F401
from .total_batch_hook import GaussianLSSTotalBatchHook  # noqa: F401
from .unwrap import unwrap_model  # noqa: F401

__all__ = ['GaussianLSSCheckpointMatchHook', 'GaussianLSSEpochBasedTrainLoop',
           'GaussianLSSIterCheckpointHook', 'GaussianLSSIterSeedHook',
           'GaussianLSSNonFiniteLossHook', 'GaussianLSSPretrainedInit',
           'GaussianLSSResultsDirHook', 'GaussianLSSRetainedGaussiansHook',
           'GaussianLSSShowResultsHook', 'GaussianLSSSkippedSamplesHook',
           'GaussianLSSTotalBatchHook', 'find_view_transform', 'unwrap_model']
