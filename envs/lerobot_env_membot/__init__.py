"""LeRobot env plugin: ``--env.type=membot_metaworld``, MetaWorld MT1 with 39-dim states and dropout.

LeRobot's own ``--env.type=metaworld`` gives pixels and a 4-dim ``agent_pos`` only; MEMBOT policies read
the full 39-dim state. This env type builds the same envs as ``make eval-dropout``
(``membot.envs.metaworld``: evaluation positions, 150-step limit, episode end at success, dropout
outermost) and presents them the way ``lerobot-eval`` reads envs: a dict observation with ``agent_pos``,
``info['is_success']``, ``task`` / ``task_description`` attributes, and ``render()`` frames::

    lerobot-eval --policy.path=CKPT --env.type=membot_metaworld --env.task=push-v3 --env.dropout.p=0.5

``--env.type=membot_robosuite --env.dataset=ROOT`` does the same for a converted robomimic dataset's robosuite env.
"""

from .configuration_membot_env import MembotMetaWorldEnv
from .robosuite_env import MembotRobosuiteEnv
from .wrappers import LeRobotEnvView

__all__ = ["LeRobotEnvView", "MembotMetaWorldEnv", "MembotRobosuiteEnv"]
