"""The two measurement protocols of ``docs/protocol.md``, as data.

Collection, evaluation and finetuning read their horizons and seeds from here, so a number labelled
``standard`` or ``paper`` always means the same setting.
"""

from __future__ import annotations

from dataclasses import dataclass

METAWORLD_TASKS = ("drawer-close-v3", "handle-press-v3", "plate-slide-v3", "push-v3", "reach-v3")
PAPER_TASKS = ("drawer-close-v3", "handle-press-v3", "plate-slide-v3")
OBS_PROB_GRID = tuple(round(0.5 + 0.05 * i, 2) for i in range(11))
SPLITS = ("test", "validation")  # validation chooses hyperparameters; test is what results report
TRAIN_SEED = 1000  # the training seed of every run not told otherwise (lerobot-train's default is 1000 too)
# what a reach expert steers onto the goal: hand (MetaWorld's policies as shipped) | tcp (the point success measures)
EXPERT_AIMS = ("hand", "tcp")


def check_aim(aim: str) -> None:
    if aim not in EXPERT_AIMS:
        raise ValueError(f"expert aim {aim!r} must be one of {EXPERT_AIMS}: hand (MetaWorld's reach experts as "
                         "shipped) or tcp (they steer the tool centre point, which success measures)")


@dataclass(frozen=True)
class Protocol:
    name: str
    demo_episodes: int  # per task
    demo_max_steps: int
    demo_stop_on_success: bool  # end a demo at first success
    eval_max_steps: int
    demo_position_seed: int = 0  # metaworld.MT1(task, seed=...) for demos
    eval_position_seed_base: int = 1000  # test split: evaluation seed s uses MT1(task, seed=1000 + s)
    validation_position_seed_base: int = 2000  # validation split: MT1(task, seed=2000 + s)
    eval_episodes: int = 100  # per evaluation seed
    eval_seeds: tuple[int, ...] = (0, 1, 2)
    finetune_mask_seed_base: int = 500  # finetuning seed f draws its training masks from seed 500 + f
    robosuite_train_placement_seed_base: int = 0  # training episode k: placement seed k (the recorder's, seed 0)

    def eval_position_seed(self, eval_seed: int, split: str = "test") -> int:
        """MetaWorld positions MT1(task, seed=1000 + s) of evaluation seed s (validation: 2000 + s); also its mask
        seed, so the two splits share neither positions nor masks."""
        if split not in SPLITS:
            raise ValueError(f"split={split!r} must be one of {SPLITS}")
        base = self.eval_position_seed_base if split == "test" else self.validation_position_seed_base
        return base + eval_seed

    def finetune_mask_seed(self, finetune_seed: int) -> int:
        return self.finetune_mask_seed_base + finetune_seed

    def robosuite_eval_placement_seed_base(self, eval_seed: int, split: str = "test") -> int:
        """Evaluation seed s, episode k: robosuite placement seed (1000 + s) * 1000 + k (validation: (2000 + s) *
        1000 + k), far from the demos' seeds (recorder seed r, episode k: r * 100003 + k) and the training
        episodes' (k)."""
        return self.eval_position_seed(eval_seed, split) * 1000


PROTOCOLS: dict[str, Protocol] = {
    "standard": Protocol("standard", demo_episodes=60, demo_max_steps=150, demo_stop_on_success=True,
                         eval_max_steps=150),
    "paper": Protocol("paper", demo_episodes=60, demo_max_steps=40, demo_stop_on_success=False,
                      eval_max_steps=50),
}


def get_protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; choose one of {sorted(PROTOCOLS)}")
    return PROTOCOLS[name]
