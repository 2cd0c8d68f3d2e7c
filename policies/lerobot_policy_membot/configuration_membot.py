"""MembotConfig: ``--policy.type=membot``. Defaults follow the paper (Method, Implementation Details)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from .masks import MASK_MODES
from .observers import OBSERVERS, known_observers

HISTORY_MODES = ("full", "partial")
TRAINING_MASK_MODES = (*MASK_MODES, "mixed")  # mixed: half the sequences of a batch each
BC_LIKELIHOODS = ("tanh_gaussian", "bounded_mean", "gmm")
ACTION_SELECTIONS = ("mean", "sample")
RECON_TARGETS = ("state", "environment_state")


@PreTrainedConfig.register_subclass("membot")
@dataclass
class MembotConfig(PreTrainedConfig):
    """Belief encoder (MLP encoder + memory observer), per-task tanh-Gaussian heads, observation decoder."""

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "STATE": NormalizationMode.MEAN_STD,
            # actions already live in the env's [-1, 1] box, the range of the tanh head
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    # --- architecture ---
    observer: str = "lstm"  # lstm | gru | ssm | diag_ssm | none | framestack | another package's (observers)
    observer_skip: bool = False  # belief += a linear map of the observer's input (observers.SkipObserver)
    use_encoder: bool = True  # False with observer=none: the paper's plain "Memoryless Policy" (MLP on o_t)
    encoder_dims: list[int] = field(default_factory=lambda: [256, 256, 128])  # 3 layers, ReLU + LayerNorm
    observer_dim: int = 128  # LSTM/GRU hidden size, SSM state size
    belief_dim: int = 128  # projected belief size (ssm, diag_ssm)
    head_dims: list[int] = field(default_factory=lambda: [256, 256])  # + output layer = 3 layers
    decoder_dims: list[int] = field(default_factory=lambda: [256, 256])
    observer_input_mask: bool = True  # feed the availability bit m_t to the observer
    # feed a_{t-1} to the observer: off, as in the paper's observer; a behaviour-cloned policy given its last action
    # can lean on it, and the validation splits of MetaWorld and Can chose without it
    observer_input_prev_action: bool = False
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    # --- history ---
    history: str = "full"  # full: whole episode | partial: the latest history_steps steps
    history_steps: int = 10  # K for partial history (paper: 10)
    full_history_steps: int = 150  # training window for full history: the longest episode (standard: 150)

    # --- pretraining loss ---
    recon_weight: float = 1.0  # lambda
    # what the decoder reconstructs from the belief: the state the policy observes (the paper), or the dataset's
    # observation.environment_state, a training-only target never given to the policy (a pixel dataset with
    # proprioception keeps the full simulator state there; reconstructing it makes the belief, and so the cameras'
    # encoders, carry where objects and goals are)
    recon_target: str = "state"
    # Training masks are sized by the fraction of frames masked, 1 - p (p, the probability that a frame is
    # observed, is what every env and sweep option names; docs/dropout.md): per sequence ~ U[p_mask_min, p_mask_max]
    p_mask_min: float = 0.0
    p_mask_max: float = 0.5
    mask_mode: str = "mixed"  # iid | burst | mixed (half the sequences each)
    mask_mean_outage: float = 5.0  # burst L, frames
    # the state entries an outage hides, one sensor group with its own availability bit (e.g. robosuite's object
    # state while proprioception stays); empty: the whole frame, the paper's setting
    mask_dims: list[int] = field(default_factory=list)
    p_mask_curriculum_steps: int = 0  # > 0: p_mask_max ramps up linearly from p_mask_min over these steps
    action_clip_eps: float = 1e-3  # BC targets clipped to +-(1 - eps) before atanh
    # the BC likelihood of a demo action. tanh_gaussian (the paper): a = tanh(u), u ~ N(mean, std), whose atanh makes
    # the loss and its gradient huge for actions at +-1 (robomimic's gripper). bounded_mean (robomimic's Gaussian
    # heads): a ~ N(tanh(mean), std), no atanh, bounded for any a in [-1, 1]. Both act with tanh(mean). gmm (robomimic's
    # BC-RNN heads): a mixture of gmm_modes diagonal Gaussians with tanh'd means, softplus stds + gmm_min_std and
    # mixture weights, also without atanh; it acts with the mean of its most probable mode (action_selection=mean) or
    # of a mode drawn by weight (sample), so a draw picks one of the demos' choices whole, with no noise on the arm.
    # SAC finetuning needs a tanh-Gaussian head, so a gmm policy is for behaviour cloning and evaluation
    bc_likelihood: str = "tanh_gaussian"
    gmm_modes: int = 5
    gmm_min_std: float = 1e-4
    # the heads' output layer is scaled by this at construction: 0.01 starts every head near mean 0 and the middle
    # of the log_std range (SAC implementations' small output init); 1.0 keeps PyTorch's default, where some action
    # dims start at a tiny std and the first BC gradients are thousands of times larger than later ones
    head_init_scale: float = 1.0
    # how the policy acts when its caller does not say (evaluation, lerobot-eval): mean is tanh of the head's mean;
    # sample draws from its tanh-Gaussian (as SAC's exploration does; a gmm head: see bc_likelihood). Demonstrators
    # wait a varying time before a discrete act (closing a gripper): the mean of such a choice can sit between its two
    # modes and, with the robot still and its input unchanged, stay there; a draw crosses over sooner or later
    action_selection: str = "mean"

    # --- tasks (filled from the dataset at first construction, then saved with the checkpoint) ---
    task_names: list[str] = field(default_factory=list)

    # --- adapting a pretrained policy (with --policy.path) to new tasks ---
    # heads added for these tasks when a checkpoint loads; they join task_names (and this list empties), so the
    # saved checkpoint knows them. A name the policy already has is an error.
    new_tasks: list[str] = field(default_factory=list)
    # train only the heads of the tasks in the training data: the encoder, observer and decoder keep their weights,
    # and the other tasks' heads (hence their actions) stay as they were
    freeze_belief: bool = False
    # a new task's states can lie where the pretraining data never went (MetaWorld puts each object at its own
    # orientation: a quaternion entry constant over the pretraining tasks sits hundreds of its standard deviations
    # away on another task). Each new task then gets an input map, x * scale + shift in normalized space, fitted by
    # `membot train` on its frames: an entry whose mean +- 3 std leaves [-input_map_range, input_map_range] is
    # re-centred (and shrunk to unit spread when wider); the others pass unchanged. 0: no maps.
    input_map_range: float = 10.0
    # the tasks that have an input map (filled from new_tasks when input_map_range > 0; saved with the checkpoint)
    mapped_tasks: list[str] = field(default_factory=list)

    # --- sources (filled from a `membot combine` dataset's meta/sources.json at first construction, then saved) ---
    # {source: [state_dim, action_dim]}. Each source has its own state statistics (the policy normalizes its states,
    # so LeRobot's normalizer passes them through), input adapter (its first encoder layer) and decoder output; the
    # rest of the belief is shared. Empty: one source, normalized by LeRobot's processor (every earlier checkpoint).
    sources: dict[str, list[int]] = field(default_factory=dict)
    task_sources: dict[str, str] = field(default_factory=dict)  # {task: source}
    # a multi-source policy's heads and a_{t-1} input are this wide; a task acts in its source's first action_dim
    # entries (padded as pi0 pads to its maximum action size)
    max_action_dim: int = 8
    # adapting a multi-source policy: the source of the tasks in new_tasks. A name the policy does not know adds
    # that source (statistics and sizes from the training dataset; a new adapter and decoder output that train
    # even with freeze_belief)
    new_task_source: str = ""

    # --- cameras (input features of type VISUAL, e.g. observation.images.corner2: one conv encoder each) ---
    image_channels: list[int] = field(default_factory=lambda: [32, 32, 32])  # conv trunk, the first with stride 2
    image_embedding_dim: int = 64  # per camera, after spatial-softmax keypoints; joins the state encoding
    # training only: each window's images shift by up to this many pixels (one random shift per window); 0: off
    image_shift: int = 0
    # per-sensor outages: the state and each camera have their own availability mask and bit (state first, then the
    # cameras in key order), so one camera can drop while proprioception stays and the observer knows which sensor is
    # missing. Training draws each sensor's mask on its own, or one mask for all of them in half the windows.
    # False: one bit for the whole frame (every camera goes black with the state)
    sensor_masks: bool = False

    # --- optimizer (paper: Adam, lr 1e-4) ---
    optimizer_lr: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.observer not in OBSERVERS and self.observer not in known_observers():
            raise ValueError(f"policy.observer={self.observer!r} is unknown; choose one of {sorted(OBSERVERS)} "
                             "(another package's observers: its 'membot.observers' entry points)")
        if not self.use_encoder and self.observer not in ("none", "framestack"):
            raise ValueError("policy.use_encoder=false (raw-observation policy) needs policy.observer=none "
                             f"or framestack, got {self.observer!r}")
        if self.history not in HISTORY_MODES:
            raise ValueError(f"policy.history={self.history!r} must be one of {HISTORY_MODES}")
        if self.history_steps < 1:
            raise ValueError(f"policy.history_steps={self.history_steps} (K) must be >= 1")
        if self.full_history_steps < 1:
            raise ValueError(f"policy.full_history_steps={self.full_history_steps} must be >= 1")
        if self.recon_weight < 0:
            raise ValueError(f"policy.recon_weight={self.recon_weight} (lambda) must be >= 0")
        for name in ("p_mask_min", "p_mask_max"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"policy.{name}={value} is outside [0, 1]")
        if self.p_mask_min > self.p_mask_max:
            raise ValueError(f"policy.p_mask_min={self.p_mask_min} > policy.p_mask_max={self.p_mask_max}")
        if self.mask_mode not in TRAINING_MASK_MODES:
            raise ValueError(f"policy.mask_mode={self.mask_mode!r} must be one of {TRAINING_MASK_MODES}")
        if not 0.0 < self.head_init_scale <= 1.0:
            raise ValueError(f"policy.head_init_scale={self.head_init_scale} must be in (0, 1]")
        if self.recon_target not in RECON_TARGETS:
            raise ValueError(f"policy.recon_target={self.recon_target!r} must be one of {RECON_TARGETS}")
        if self.bc_likelihood not in BC_LIKELIHOODS:
            raise ValueError(f"policy.bc_likelihood={self.bc_likelihood!r} must be one of {BC_LIKELIHOODS}")
        if self.gmm_modes < 1 or self.gmm_min_std <= 0:
            raise ValueError(f"policy.gmm_modes={self.gmm_modes} must be >= 1 and policy.gmm_min_std="
                             f"{self.gmm_min_std} > 0")
        if self.action_selection not in ACTION_SELECTIONS:
            raise ValueError(f"policy.action_selection={self.action_selection!r} must be one of {ACTION_SELECTIONS}")
        if self.mask_mean_outage < 1:
            raise ValueError(f"policy.mask_mean_outage={self.mask_mean_outage} must be >= 1 frame")
        if any(d < 0 for d in self.mask_dims) or len(set(self.mask_dims)) != len(self.mask_dims):
            raise ValueError(f"policy.mask_dims={self.mask_dims} must be distinct state indices >= 0")
        if len(set(self.new_tasks)) != len(self.new_tasks):
            raise ValueError(f"policy.new_tasks={self.new_tasks} names a task twice")
        if self.input_map_range < 0:
            raise ValueError(f"policy.input_map_range={self.input_map_range} must be >= 0 (0: no input maps)")
        if self.max_action_dim < 1:
            raise ValueError(f"policy.max_action_dim={self.max_action_dim} must be >= 1")
        for name, dims in self.sources.items():
            if not name or "." in name or len(dims) != 2 or min(dims) < 1:
                raise ValueError(f"policy.sources[{name!r}]={dims}: a source needs a name without '.' and "
                                 "[state_dim, action_dim] >= 1")
            if dims[1] > self.max_action_dim:
                raise ValueError(f"policy.sources[{name!r}] has {dims[1]} action dims > policy.max_action_dim="
                                 f"{self.max_action_dim}")
        if self.new_task_source and "." in self.new_task_source:
            raise ValueError(f"policy.new_task_source={self.new_task_source!r} must not contain '.'")
        if self.sources and self.mask_dims:
            raise ValueError("policy.mask_dims (one sensor group of one state layout) does not apply to a "
                             "multi-source policy")
        if self.sensor_masks and self.mask_dims:
            raise ValueError("policy.sensor_masks (a mask per camera and the state) and policy.mask_dims (one group "
                             "of the state) do not combine")
        if self.image_shift < 0:
            raise ValueError(f"policy.image_shift={self.image_shift} must be >= 0 pixels")
        if not self.image_channels or self.image_embedding_dim < 1:
            raise ValueError("policy.image_channels needs at least one layer and policy.image_embedding_dim >= 1")
        if not self.encoder_dims or not self.head_dims:
            raise ValueError("policy.encoder_dims and policy.head_dims need at least one layer each")

    @property
    def window(self) -> int:
        return self.history_steps if self.history == "partial" else self.full_history_steps

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.window, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        # one extra step back: a_{t-1} of the window's first step, an observer input
        return list(range(-self.window, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr, grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if OBS_STATE not in self.input_features:
            raise ValueError(
                f"membot needs a '{OBS_STATE}' input feature; the dataset provides {sorted(self.input_features)}"
            )
        if ACTION not in self.output_features:
            raise ValueError(
                f"membot needs an '{ACTION}' output feature; the dataset provides {sorted(self.output_features)}"
            )
        for key, ft in self.input_features.items():
            if ft.type is FeatureType.VISUAL and (len(ft.shape) != 3 or ft.shape[0] != 3):
                raise ValueError(f"camera feature {key!r} has shape {tuple(ft.shape)}; membot takes (3, H, W) RGB")
        if len(self.input_features[OBS_STATE].shape) != 1 or len(self.output_features[ACTION].shape) != 1:
            raise ValueError(
                f"membot takes flat vectors: '{OBS_STATE}' {self.input_features[OBS_STATE].shape}, "
                f"'{ACTION}' {self.output_features[ACTION].shape}"
            )
