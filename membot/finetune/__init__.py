"""Online recurrent SAC finetuning of pretrained MEMBOT policies under observation dropout.

Read in this order: ``config`` (hyperparameters), ``replay`` (whole episodes, sequence windows), ``critics``,
``learner`` (the update), ``loop`` (collect / update / evaluate / checkpoint). Design notes: ``docs/finetuning.md``.
"""

from membot.finetune.config import FinetuneConfig, FinetuneEnv, PolicySource
from membot.finetune.critics import CriticEnsemble, ensemble_target, n_step_returns
from membot.finetune.learner import RecurrentSAC
from membot.finetune.loop import evaluate, finetune, finetune_curve, finished_env_steps, make_env
from membot.finetune.replay import EpisodeReplay, Windows

__all__ = ["CriticEnsemble", "EpisodeReplay", "FinetuneConfig", "FinetuneEnv", "PolicySource", "RecurrentSAC",
           "Windows", "ensemble_target", "evaluate", "finetune", "finetune_curve", "finished_env_steps", "make_env",
           "n_step_returns"]
