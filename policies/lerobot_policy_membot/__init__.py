"""LeRobot plugin for the ``membot`` policy type.

lerobot-train / lerobot-eval import every installed distribution named ``lerobot_policy_*``; importing this
package registers ``MembotConfig`` under ``--policy.type=membot``. The factory then finds
``modeling_membot.MembotPolicy`` and ``processor_membot.make_membot_pre_post_processors`` by naming convention.
"""

from .configuration_membot import MembotConfig
from .modeling_membot import (
    MembotPolicy,
    bounded_mean_log_prob,
    gmm_action,
    gmm_log_prob,
    right_align,
    take,
    tanh_gaussian_log_prob,
    tanh_gaussian_sample,
)
from .observers import OBSERVERS, Observer, check_observer, known_observers, register_observer
from .processor_membot import OBS_AVAILABLE, make_membot_pre_post_processors

__all__ = ["OBSERVERS", "OBS_AVAILABLE", "MembotConfig", "MembotPolicy", "Observer", "bounded_mean_log_prob",
           "check_observer", "gmm_action", "gmm_log_prob", "known_observers", "make_membot_pre_post_processors",
           "register_observer", "right_align", "take", "tanh_gaussian_log_prob", "tanh_gaussian_sample"]
