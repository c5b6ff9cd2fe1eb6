"""A3C training of NavA3C (+D1 +D2 +L) on nav_maze: Hogwild worker processes, each batching K envs.

Mnih et al. 2016 (asynchronous advantage actor-critic) as Dhiman et al. 2018 trained
NavA3C+D1D2L, with every worker stepping ``envs_per_worker`` environments in lockstep and one
batched forward per step.  One module per job, each importing only those above it in this list:

* :mod:`~mjnav.train.config`: :class:`A3CConfig`, every hyperparameter with its reason, and
  the named configs (``"mjnav"``, ``"paper"``);
* :mod:`~mjnav.train.optim`: shared-memory Adam and RMSprop;
* :mod:`~mjnav.train.rollout`: :class:`~mjnav.train.rollout.BatchedActor`, K environments
  acted on with one forward per step;
* :mod:`~mjnav.train.learner`: GAE returns, the weighted loss, the gradient hand-off;
* :mod:`~mjnav.train.checkpoint`: atomic checkpoints that refuse NaN weights;
* :mod:`~mjnav.train.worker`: the worker process;
* :mod:`~mjnav.train.progress`: progress.csv, TensorBoard, the progress bar;
* :mod:`~mjnav.train.supervisor`: :func:`train`, which starts, watches and restarts workers.
"""

from mjnav.train.checkpoint import (CHECKPOINT_NAME, CheckpointError, NonFiniteWeights, load_checkpoint,
                                    save_checkpoint)
from mjnav.train.config import NAMED_CONFIGS, A3CConfig, named_config
from mjnav.train.supervisor import WorkerFailure, read_saved_config, train

__all__ = ["A3CConfig", "CHECKPOINT_NAME", "CheckpointError", "NAMED_CONFIGS", "NonFiniteWeights",
           "WorkerFailure", "load_checkpoint", "named_config", "read_saved_config",
           "save_checkpoint", "train"]
