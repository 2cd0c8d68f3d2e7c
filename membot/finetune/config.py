"""``membot finetune``'s hyperparameters, in one dataclass (draccus: ``--key=value``, ``--env.dropout.p=0.5``).

Why each default is what it is, with the runs that chose it: ``docs/finetuning.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from membot.dropout import DropoutConfig, take_deprecated_dropout_fields
from membot.envs.metaworld import validate_task
from membot.protocols import SPLITS, get_protocol


@dataclass
class FinetuneEnv:
    task: str = "reach-v3"  # MetaWorld MT1 task, or the robosuite env name of --env.robosuite_dataset
    protocol: str = "standard"  # horizon (standard 150, paper 50) and seeds
    dropout: DropoutConfig = field(default_factory=lambda: DropoutConfig(p=0.5))  # p: probability a frame is seen
    p_max: float | None = None  # with it, each training episode draws p ~ U[dropout.p, p_max]
    position_seed: int = 0  # training positions MT1(task, seed=0): the demos'; evaluation uses 1000 + s
    # Training episodes run to the horizon: ending them at success forfeits the dense reward still to come, which
    # teaches SAC to put success off. Evaluation ends at success, as in the sweep.
    terminate_on_success: bool = False
    horizon: int | None = None  # training episode length; None: the protocol's (MetaWorld) or the task's (robosuite)
    # robosuite instead of MetaWorld: a dataset converted by `membot convert robomimic`; its env_args rebuild
    # the env and `task` must be its env name (e.g. Lift)
    robosuite_dataset: str | None = None
    # deprecated spellings, accepted for one release: --env.dropout.p / .mode / .mean_outage and --env.p_max
    obs_prob: float | None = None
    dropout_mode: str | None = None
    mean_outage: float | None = None
    obs_prob_max: float | None = None

    def __post_init__(self) -> None:
        take_deprecated_dropout_fields(self, "env")
        if self.obs_prob_max is not None:
            import warnings

            warnings.warn("--env.obs_prob_max is deprecated: use --env.p_max", FutureWarning, stacklevel=2)
            self.p_max, self.obs_prob_max = self.obs_prob_max, None


@dataclass
class PolicySource:
    path: str = ""  # pretrained membot checkpoint: a pretrained_model folder or a Hub repo id
    # add a head for env.task, a task the checkpoint does not know (online adaptation); its input map is fitted on the
    # demos when given. --joint_encoder=false keeps the belief frozen, so only the new head learns.
    new_task: bool = False


@dataclass
class FinetuneConfig:
    policy: PolicySource = field(default_factory=PolicySource)
    env: FinetuneEnv = field(default_factory=FinetuneEnv)
    output_dir: str = "outputs/finetune"
    demo_repo_id: str | None = None  # BC data; None: the checkpoint's training data is unknown -> no BC
    demo_root: str | None = None
    demo_episodes: list[int] | None = None  # BC on these demo episodes only (LeRobot's dataset.episodes); None: all
    total_env_steps: int = 100_000  # paper: 100,000
    learning_starts: int = 1_000  # env steps collected (by the pretrained policy itself) before the first update
    actor_starts: int = 1_000  # updates of the critics alone first: a fresh critic would steer the actor anywhere
    utd: float = 1.0  # gradient updates per env step
    batch_size: int = 8  # sequence windows per update: 8 whole episodes ~ 1,200 steps (the paper's 256 were steps)
    seq_len: int = 16  # steps of each window that carry losses (whole_episodes=False)
    burn_in: int = 8  # steps that only warm the belief up (whole_episodes=False)
    # Windows are whole episodes: every belief is then the one the policy had when it acted, computed from the
    # episode start (a burn-in from the zero state is far from it under dropout).
    whole_episodes: bool = True
    buffer_steps: int = 100_000
    gamma: float = 0.99
    n_step: int = 8  # n-step TD targets inside each window (R2D2): value travels back n steps per target update
    # Rewards are multiplied by this in the TD targets (logs keep raw returns), so that the critic can reach the
    # returns within the updates it gets. None: 0.1 / the env's largest per-step reward (MetaWorld 0.01, robosuite 0.1)
    reward_scale: float | None = None
    tau: float = 0.005
    lr: float = 1e-4  # critics, temperature and BC steps (paper: 1e-4)
    actor_lr: float | None = 1e-5  # None: lr. 10x below: the actor follows a critic still far from the returns
    num_critics: int = 2
    critic_subset: int = 2  # min over this many randomly chosen critics (REDQ when < num_critics)
    critic_dims: list[int] = field(default_factory=lambda: [256, 256])
    init_alpha: float = 1e-3  # small: a BC-pretrained policy is nearly deterministic; a large entropy bonus erases it
    target_entropy: float | None = None  # None: -action_dim
    joint_encoder: bool = True  # actor gradients reach encoder + observer; False freezes the belief
    bc_every: int = 2  # a BC + reconstruction step on the demos every this many updates (0: never)
    bc_batch_size: int = 64
    # TD3+BC's anchor in the actor's own step: (alpha log pi - Q) / mean|Q| + weight x the deterministic action's
    # squared error on a demo batch (TD3+BC's alpha = 2.5 is weight 0.4). 0: the actor follows Q alone.
    actor_bc_weight: float = 2.0
    recon_weight: float = 0.1  # lambda online
    priority_eta: float = 0.9  # window priority: eta max + (1 - eta) mean |TD error| over its steps (R2D2)
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    eval_every: int = 5_000  # env steps; 0: no periodic eval
    eval_episodes: int = 20  # deterministic episodes per evaluation; eval_success is their success (%)
    # test: positions MT1(task, seed=1000) as results report; validation (2000): the split to choose settings on
    eval_split: str = "test"
    save_every: int = 5_000  # env steps (at the next episode end)
    seed: int = 0
    resume: bool = False
    progress: bool = True
    wandb: bool = False

    def __post_init__(self) -> None:
        if not self.policy.path:
            raise ValueError("--policy.path (a pretrained membot checkpoint) is required")
        if self.env.robosuite_dataset is None:
            validate_task(self.env.task)
        get_protocol(self.env.protocol)
        for name, p in (("env.dropout.p", self.env.dropout.p), ("env.p_max", self.env.p_max)):
            if p is not None and not 0.0 < p <= 1.0:
                raise ValueError(f"observation probability {name}={p} is outside (0, 1]")
        if self.env.horizon is not None and self.env.horizon < 1:
            raise ValueError(f"env.horizon={self.env.horizon} must be >= 1")
        if self.eval_split not in SPLITS:
            raise ValueError(f"eval_split={self.eval_split!r} must be one of {SPLITS}")
        if self.critic_subset < 1 or self.critic_subset > self.num_critics:
            raise ValueError(f"critic_subset={self.critic_subset} must be in [1, num_critics={self.num_critics}]")
        for name in ("total_env_steps", "batch_size", "seq_len", "buffer_steps", "n_step"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 1")

    @property
    def robosuite(self) -> bool:
        return self.env.robosuite_dataset is not None
