"""MembotPolicy: registration, equivalence of step-by-step and sequence inference, losses, bad input."""

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.configs.policies import PreTrainedConfig
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_policy_membot import MembotConfig, MembotPolicy
from lerobot_policy_membot.observers import OBSERVERS, linear_scan, make_observer
from lerobot_policy_membot.processor_membot import OBS_AVAILABLE

VARIANTS = [
    dict(observer="lstm"),
    dict(observer="gru"),
    dict(observer="ssm"),
    dict(observer="diag_ssm"),
    dict(observer="none"),
    dict(observer="none", use_encoder=False, observer_input_mask=False, observer_input_prev_action=False),
    dict(observer="lstm", history="partial", history_steps=10),
    dict(observer="diag_ssm", history="partial", history_steps=4),
    dict(observer="ssm", observer_input_mask=False, observer_input_prev_action=False),  # paper-faithful inputs
    dict(observer="framestack", use_encoder=False, observer_input_mask=False, observer_input_prev_action=False),
    dict(observer="framestack"),
    dict(observer="lstm", observer_skip=True),
    dict(observer="lstm", history="partial", history_steps=10, observer_skip=True),
]


def make_policy(task_names=("a", "b"), **kw) -> MembotPolicy:
    cfg = MembotConfig(device="cpu", task_names=list(task_names), **kw)
    cfg.input_features = {OBS_STATE: PolicyFeature(FeatureType.STATE, (39,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (4,))}
    torch.manual_seed(0)
    return MembotPolicy(cfg).eval()


def test_membot_is_a_registered_lerobot_policy_type():
    from lerobot.policies.factory import get_policy_class

    assert "membot" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("membot") is MembotPolicy
    assert set(OBSERVERS) >= {"lstm", "gru", "ssm", "diag_ssm", "none", "framestack"}


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: "-".join(f"{k}={x}" for k, x in v.items()))
def test_step_by_step_inference_equals_the_sequence_pass(variant):
    assert_steps_equal_sequence(make_policy(**variant))


def test_an_input_map_applies_step_by_step_as_in_the_sequence_pass():
    policy = make_policy(observer="lstm", history="partial", history_steps=4, mapped_tasks=["b"])
    frames = torch.randn(200, 39, generator=torch.Generator().manual_seed(5))
    frames[:, 7] += 50.0  # a constant offset out of range: re-centred
    frames[:, 9] *= 30.0  # a spread out of range: shrunk
    policy.fit_input_maps({"b": frames})
    scale, shift = policy.input_maps.maps[0].scale, policy.input_maps.maps[0].shift
    assert scale[9] < 0.1 and shift[7] < -45 and (scale[:7] == 1).all() and (shift[:7] == 0).all()
    seen = policy.map_inputs(frames, 1)
    assert (seen.mean(0).abs() + 3 * seen.std(0, unbiased=False) <= 10 + 1e-4).all()  # all within the range
    obs = torch.randn(2, 5, 39)
    mapped = policy.map_inputs(obs, torch.tensor([0, 1]))
    assert torch.equal(mapped[0], obs[0]) and not torch.equal(mapped[1], obs[1])  # task a has no map
    assert_steps_equal_sequence(policy)


def assert_steps_equal_sequence(policy: MembotPolicy) -> None:
    steps, envs = 40, 3
    gen = torch.Generator().manual_seed(1)
    obs = torch.randn(envs, steps, 39, generator=gen)
    available = (torch.rand(envs, steps, generator=gen) < 0.6).float()
    task = torch.tensor([0, 1, 1])
    policy.reset()
    stepped = []
    for t in range(steps):
        batch = {OBS_STATE: obs[:, t], OBS_AVAILABLE: available[:, t], "task_index": task}
        stepped.append(policy.select_action(batch))
    stepped = torch.stack(stepped, dim=1)
    prev = torch.cat([torch.zeros(envs, 1, 4), stepped[:, :-1]], dim=1)
    sequence = policy.predict_sequence(obs, available, prev, task)
    torch.testing.assert_close(stepped, sequence, atol=1e-5, rtol=0)
    # reset() forgets: the first action after it equals the first action of a fresh episode
    policy.reset()
    again = policy.select_action({OBS_STATE: obs[:, 0], OBS_AVAILABLE: available[:, 0], "task_index": task})
    torch.testing.assert_close(again, stepped[:, 0], atol=0, rtol=0)


def test_memory_carries_information_across_outages():
    # same frames after an outage, different frames before it: a memory observer acts differently,
    # the memoryless one identically
    for observer, differs in (("lstm", True), ("diag_ssm", True), ("none", False)):
        policy = make_policy(task_names=["a"], observer=observer)
        obs = torch.randn(2, 6, 39, generator=torch.Generator().manual_seed(3))
        obs[1, :3] = -obs[0, :3]
        obs[1, 3:] = obs[0, 3:]
        available = torch.tensor([[1, 1, 1, 0, 0, 0]] * 2, dtype=torch.float32)
        prev = torch.zeros(2, 6, 4)
        acts = policy.predict_sequence(obs, available, prev, torch.zeros(2, dtype=torch.long))
        assert (not torch.allclose(acts[0, -1], acts[1, -1])) == differs, observer


def test_diag_ssm_parallel_scan_equals_its_sequential_loop():
    torch.manual_seed(0)
    obs = make_observer("diag_ssm", 20, 32, 16)
    x = torch.randn(5, 150, 20)
    obs.parallel = True
    parallel = obs.forward_sequence(x)
    obs.parallel = False
    sequential = obs.forward_sequence(x)
    torch.testing.assert_close(parallel, sequential, atol=1e-5, rtol=1e-5)
    a, b = torch.rand(2, 37, 3), torch.randn(2, 37, 3)
    h, ref = torch.zeros(2, 3), []
    for t in range(37):
        h = a[:, t] * h + b[:, t]
        ref.append(h)
    torch.testing.assert_close(linear_scan(a, b), torch.stack(ref, 1), atol=1e-5, rtol=1e-5)


def test_padded_windows_cost_nothing_and_change_nothing():
    policy = make_policy(task_names=["a"], observer="gru", full_history_steps=12)
    gen = torch.Generator().manual_seed(4)
    obs, act = torch.randn(1, 8, 39, generator=gen), torch.rand(1, 9, 4, generator=gen) * 2 - 1
    # the same 8 real steps, once alone and once at the end of a 12-step window padded in front
    padded_obs = torch.cat([obs[:, :1].expand(1, 4, 39), obs], dim=1)
    padded_act = torch.cat([act[:, :1].expand(1, 4, 4), act], dim=1)
    pad = torch.tensor([[True] * 4 + [False] * 8])
    pad_act = torch.tensor([[True] * 5 + [False] * 8])
    plain = {OBS_STATE: obs, ACTION: act, f"{ACTION}_is_pad": torch.tensor([[True] + [False] * 8])}
    windowed = {OBS_STATE: padded_obs, ACTION: padded_act, f"{OBS_STATE}_is_pad": pad, f"{ACTION}_is_pad": pad_act}
    loss_plain, info_plain = policy.forward(plain)
    loss_win, info_win = policy.forward(windowed)
    assert info_plain["valid_steps"] == info_win["valid_steps"] == 8
    torch.testing.assert_close(loss_plain, loss_win, atol=1e-5, rtol=1e-5)


def test_training_forward_masks_frames_and_reports_losses():
    policy = make_policy(task_names=["a"], p_mask_min=0.5, p_mask_max=0.5, mask_mode="iid").train()
    batch = {OBS_STATE: torch.randn(64, 10, 39), ACTION: torch.rand(64, 11, 4) * 2 - 1}
    loss, info = policy.forward(batch)
    loss.backward()
    assert abs(info["masked_fraction"] - 0.5) < 0.05
    assert all(p.grad is not None for p in policy.encoder.parameters())
    assert int(policy.train_steps) == 1


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("observer", "transformer", "policy.observer='transformer' is unknown"),
        ("history_steps", 0, r"history_steps=0 \(K\) must be >= 1"),
        ("recon_weight", -0.1, r"recon_weight=-0.1 \(lambda\) must be >= 0"),
        ("p_mask_max", 1.5, r"p_mask_max=1.5 is outside \[0, 1\]"),
        ("p_mask_min", -0.2, r"p_mask_min=-0.2 is outside \[0, 1\]"),
        ("history", "some", "policy.history='some'"),
    ],
)
def test_bad_config_values_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        MembotConfig(device="cpu", **{field: value})


def test_features_without_state_or_action_are_rejected():
    cfg = MembotConfig(device="cpu")
    cfg.input_features = {"observation.environment_state": PolicyFeature(FeatureType.ENV, (10,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (4,))}
    with pytest.raises(ValueError, match="needs a 'observation.state' input feature"):
        MembotPolicy(cfg)
    cfg.input_features = {OBS_STATE: PolicyFeature(FeatureType.STATE, (39,))}
    cfg.output_features = {}
    with pytest.raises(ValueError, match="needs an 'action' output feature"):
        MembotPolicy(cfg)


def test_checkpoint_of_another_policy_type_is_refused(tmp_path):
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    cfg = ACTConfig(device="cpu")
    cfg.input_features = {"observation.environment_state": PolicyFeature(FeatureType.ENV, (39,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (4,))}
    ACTPolicy(cfg).save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="needs a MembotConfig.*got ACTConfig"):
        MembotPolicy.from_pretrained(tmp_path)


def test_p_mask_curriculum_ramps_the_masked_fraction():
    policy = make_policy(task_names=["a"], p_mask_min=0.0, p_mask_max=0.8, p_mask_curriculum_steps=100,
                         mask_mode="iid").train()
    batch = {OBS_STATE: torch.randn(512, 10, 39), ACTION: torch.rand(512, 11, 4) * 2 - 1}
    _, first = policy.forward(batch)
    policy.train_steps.fill_(100)
    _, late = policy.forward(batch)
    assert first["masked_fraction"] < 0.02  # the range starts at [0, 0]
    assert abs(late["masked_fraction"] - 0.4) < 0.05  # then U[0, 0.8]: mean 0.4


def test_linear_scan_gradients_match_autograd_of_the_loop():
    a = torch.rand(3, 23, 4, dtype=torch.float64).requires_grad_()
    b = torch.randn(3, 23, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(linear_scan, (a, b))
    for steps, width in ((1, 3), (2, 3), (9, 3), (150, 3), (150, 512)):  # block edges; both scan paths
        a, b = torch.rand(2, steps, width), torch.randn(2, steps, width)
        h, ref = torch.zeros(2, width), []
        for t in range(steps):
            h = a[:, t] * h + b[:, t]
            ref.append(h)
        torch.testing.assert_close(linear_scan(a, b), torch.stack(ref, 1), atol=1e-5, rtol=1e-5)
    big_a = torch.rand(2, 150, 512, dtype=torch.float64).requires_grad_()  # the blocked path's adjoint
    big_b = torch.randn(2, 150, 512, dtype=torch.float64, requires_grad=True)
    (linear_scan(big_a, big_b) * torch.linspace(0, 1, 512, dtype=torch.float64)).sum().backward()
    ref_a, ref_b = big_a.detach().clone().requires_grad_(), big_b.detach().clone().requires_grad_()
    h, hs = torch.zeros(2, 512, dtype=torch.float64), []
    for t in range(150):
        h = ref_a[:, t] * h + ref_b[:, t]
        hs.append(h)
    (torch.stack(hs, 1) * torch.linspace(0, 1, 512, dtype=torch.float64)).sum().backward()
    torch.testing.assert_close(big_a.grad, ref_a.grad)
    torch.testing.assert_close(big_b.grad, ref_b.grad)


@pytest.mark.parametrize("variant", [dict(observer="lstm"), dict(observer="diag_ssm"),
                                     dict(observer="gru", history="partial", history_steps=5)],
                         ids=lambda v: "-".join(f"{k}={x}" for k, x in v.items()))
def test_public_belief_api_gives_what_select_action_acts_on(variant):
    """beliefs + action_distribution on valid-first padded sequences = the step-by-step policy's actions."""
    policy = make_policy(**variant)
    gen = torch.Generator().manual_seed(3)
    lengths = torch.tensor([12, 7])
    obs = torch.randn(2, 12, 39, generator=gen)
    available = (torch.rand(2, 12, generator=gen) < 0.6).float()
    valid = torch.arange(12)[None] < lengths[:, None]
    stepped = []
    for row in range(2):
        policy.reset()
        acts = [policy.select_action({OBS_STATE: obs[row : row + 1, t], OBS_AVAILABLE: available[row : row + 1, t],
                                      "task_index": torch.tensor([1])}) for t in range(int(lengths[row]))]
        stepped.append(torch.cat(acts))
    prev = torch.zeros(2, 12, 4)
    for row, acts in enumerate(stepped):
        prev[row, 1 : len(acts)] = acts[:-1]
    beliefs = policy.beliefs(obs, available, prev, valid)
    assert beliefs.shape == (2, 12, policy.belief_dim)
    mean, log_std = policy.action_distribution(beliefs[valid], policy.task_index("b"))
    torch.testing.assert_close(torch.tanh(mean), torch.cat(stepped), atol=1e-5, rtol=0)
    assert (log_std >= policy.config.log_std_min).all() and (log_std <= policy.config.log_std_max).all()


def test_param_groups_partition_the_parameters_and_task_index_names_unknown_tasks():
    policy = make_policy()
    groups = policy.param_groups()
    assert list(groups) == ["encoder", "observer", "heads", "decoder"]
    ids = [id(p) for group in groups.values() for p in group]
    assert len(ids) == len(set(ids)) and set(ids) == {id(p) for p in policy.parameters()}
    assert policy.task_index("b") == 1
    with pytest.raises(ValueError, match="task 'c' has no head"):
        policy.task_index("c")
    assert make_policy(task_names=("a",)).task_index("anything") == 0


def test_bc_losses_take_their_own_reconstruction_weight_without_touching_the_config():
    policy = make_policy(task_names=("a",))
    gen = torch.Generator().manual_seed(0)
    batch = {OBS_STATE: torch.randn(4, 6, 39, generator=gen), ACTION: torch.rand(4, 7, 4, generator=gen) * 2 - 1}
    base = policy.bc_losses(batch)
    heavy = policy.bc_losses(batch, recon_weight=10.0)
    torch.testing.assert_close(heavy["loss"], base["bc_nll"] + 10.0 * base["recon"])
    torch.testing.assert_close(base["loss"], base["bc_nll"] + policy.config.recon_weight * base["recon"])
    assert policy.config.recon_weight == 1.0


def test_bad_likelihood_and_head_init_name_the_field():
    with pytest.raises(ValueError, match="policy.bc_likelihood='mdn' must be one of"):
        MembotConfig(device="cpu", bc_likelihood="mdn")
    with pytest.raises(ValueError, match="policy.gmm_modes=0 must be >= 1"):
        MembotConfig(device="cpu", bc_likelihood="gmm", gmm_modes=0)
    with pytest.raises(ValueError, match=r"policy.head_init_scale=0.0 must be in \(0, 1\]"):
        MembotConfig(device="cpu", head_init_scale=0.0)


def saturated_batch(steps: int = 10, batch: int = 64) -> dict:
    """Windows whose gripper dimension is always exactly -1 or +1, as in every robomimic file."""
    gen = torch.Generator().manual_seed(3)
    action = torch.rand(batch, steps + 1, 4, generator=gen) * 1.2 - 0.6
    action[..., 3] = torch.where(torch.rand(batch, 1, generator=gen) < 0.5, -1.0, 1.0)
    return {OBS_STATE: torch.randn(batch, steps, 39, generator=gen), ACTION: action}


def first_step(**kw) -> tuple[float, float]:
    """(bc_nll, gradient norm) of the first training step on saturated actions."""
    policy = make_policy(task_names=["a"], history="partial", history_steps=10, **kw).train()
    loss, info = policy.forward(saturated_batch())
    loss.backward()
    grad = torch.sqrt(sum(p.grad.pow(2).sum() for p in policy.parameters() if p.grad is not None))
    return info["bc_nll"], float(grad)


def test_actions_at_the_bounds_keep_the_first_bc_step_well_conditioned():
    paper_nll, paper_grad = first_step()
    nll, grad = first_step(bc_likelihood="bounded_mean", head_init_scale=0.01)
    assert torch.isfinite(torch.tensor([paper_nll, nll, paper_grad, grad])).all()
    # atanh(1 - 1e-3) = 3.8 with some heads' std near exp(-5): the paper's loss starts huge
    assert paper_nll > 100 and paper_grad > 5_000
    assert nll < 20 and grad < 1_000 and grad < paper_grad / 20
    # bounded for any action in [-1, 1]: the likelihood never takes atanh, even of exactly +-1
    from lerobot_policy_membot import bounded_mean_log_prob

    lp = bounded_mean_log_prob(torch.zeros(2, 4), torch.zeros(2, 4), torch.tensor([[1.0, -1.0, 1.0, -1.0]] * 2))
    assert torch.allclose(lp, torch.full((2,), -4 * (0.5 + 0.5 * 1.8378770664093453)))


def test_a_masked_group_hides_only_its_entries():
    policy = make_policy(task_names=["a"], mask_dims=[0, 1, 2])
    obs = torch.randn(2, 5, 39)
    prev = torch.zeros(2, 5, 4)
    enc = policy.config.encoder_dims[-1]
    hidden = policy.observer_input(obs, torch.zeros(2, 5), prev)[..., :enc]
    group_zeroed = obs.clone()
    group_zeroed[..., :3] = 0
    torch.testing.assert_close(hidden, policy.observer_input(group_zeroed, torch.ones(2, 5), prev)[..., :enc])
    assert not torch.allclose(hidden, make_policy(task_names=["a"]).observer_input(obs, torch.zeros(2, 5), prev)
                              [..., :enc])
    with pytest.raises(ValueError, match="index past the 39-dim state"):
        make_policy(mask_dims=[39])
    with pytest.raises(ValueError, match="must be distinct state indices"):
        MembotConfig(device="cpu", mask_dims=[1, 1])


def test_action_selection_says_how_the_policy_acts_when_the_caller_does_not():
    obs = torch.randn(64, 39, generator=torch.Generator().manual_seed(3))
    batch = {OBS_STATE: obs, OBS_AVAILABLE: torch.ones(64), "task_index": torch.zeros(64, dtype=torch.long)}

    def first_action(policy, seed, **kw):
        policy.reset()
        torch.manual_seed(seed)
        return policy.select_action(dict(batch), **kw)

    mean_policy = make_policy(observer="lstm")
    task = batch["task_index"]
    inputs = mean_policy.observer_input(obs, torch.ones(64, 1), torch.zeros(64, 4), task=task)
    belief = mean_policy.observer.step(inputs, mean_policy.observer.initial_state(64, "cpu"))[0]
    torch.testing.assert_close(first_action(mean_policy, 0), torch.tanh(mean_policy.heads(belief, task)[0]))
    assert torch.equal(first_action(mean_policy, 0), first_action(mean_policy, 1))  # the mean draws nothing

    sampler = make_policy(observer="lstm", action_selection="sample")
    a, b, c = first_action(sampler, 0), first_action(sampler, 0), first_action(sampler, 1)
    assert torch.equal(a, b)  # torch's generator, seeded: the same draw
    assert (a - c).abs().mean() > 0.05  # another seed, another draw
    assert (a - first_action(mean_policy, 0)).abs().mean() > 0.05  # same weights (seed 0), not the mean
    assert a.abs().max() < 1  # tanh-squashed
    torch.testing.assert_close(first_action(sampler, 0, sample=False), first_action(mean_policy, 0))  # caller wins
    with pytest.raises(ValueError, match="policy.action_selection='mode' must be one of"):
        MembotConfig(action_selection="mode")


def test_the_mixture_likelihood_is_torchs_gaussian_mixture():
    from lerobot_policy_membot import gmm_log_prob
    from torch import distributions as D

    gen = torch.Generator().manual_seed(5)
    means = torch.rand(6, 3, 4, generator=gen) * 2 - 1
    stds = torch.rand(6, 3, 4, generator=gen) + 0.05
    logits = torch.randn(6, 3, generator=gen)
    action = torch.rand(6, 4, generator=gen) * 2 - 1
    action[:, 3] = 1.0  # a gripper at the bound is an ordinary point: no atanh
    ref = D.MixtureSameFamily(D.Categorical(logits=logits), D.Independent(D.Normal(means, stds), 1))
    torch.testing.assert_close(gmm_log_prob(means, stds, logits, action), ref.log_prob(action))
    # a multi-source row scores only its own action entries
    dims = torch.tensor([[1.0, 1.0, 0.0, 0.0]]).expand(6, 4)
    part = D.MixtureSameFamily(D.Categorical(logits=logits), D.Independent(D.Normal(means[..., :2], stds[..., :2]), 1))
    torch.testing.assert_close(gmm_log_prob(means, stds, logits, action, dims), part.log_prob(action[:, :2]))


def test_a_mixture_head_keeps_the_first_bc_step_well_conditioned():
    nll, grad = first_step(bc_likelihood="gmm")
    paper_nll, paper_grad = first_step()
    assert torch.isfinite(torch.tensor([nll, grad])).all()
    assert nll < 20 and grad < 200 and grad < paper_grad / 100  # softplus stds start near 0.7, means inside (-1, 1)


def test_a_mixture_head_acts_with_its_most_probable_mode_or_a_drawn_mode_whole():
    from lerobot_policy_membot import gmm_action

    means = torch.tensor([[[0.1, 0.2], [-0.5, 0.9], [0.7, -0.3]]]).expand(20_000, 3, 2)
    logits = torch.log(torch.tensor([[0.2, 0.5, 0.3]])).expand(20_000, 3)
    torch.testing.assert_close(gmm_action(means, logits, sample=False), means[:, 1])
    torch.manual_seed(0)
    drawn = gmm_action(means, logits, sample=True)
    hits = torch.stack([(drawn == means[0, k]).all(-1) for k in range(3)])
    assert hits.any(0).all()  # every draw is one mode's mean exactly: no noise on any dim
    assert torch.allclose(hits.float().mean(1), torch.tensor([0.2, 0.5, 0.3]), atol=0.015)

    obs = torch.randn(64, 39, generator=torch.Generator().manual_seed(3))
    batch = {OBS_STATE: obs, OBS_AVAILABLE: torch.ones(64), "task_index": torch.zeros(64, dtype=torch.long)}
    policy = make_policy(observer="lstm", bc_likelihood="gmm", gmm_modes=4)
    assert policy.heads.heads[0][-1].out_features == 4 * (2 * 4 + 1)
    task = batch["task_index"]
    inputs = policy.observer_input(obs, torch.ones(64, 1), torch.zeros(64, 4), task=task)
    belief = policy.observer.step(inputs, policy.observer.initial_state(64, "cpu"))[0]
    modes, _, mode_logits = policy.heads.mixture(belief, task)
    policy.reset()
    torch.testing.assert_close(policy.select_action(dict(batch)), gmm_action(modes, mode_logits, sample=False))
    policy.reset()
    torch.manual_seed(1)
    sampled = policy.select_action(dict(batch), sample=True)
    assert ((sampled[:, None] - modes).abs().amax(-1) < 1e-6).any(-1).all()
    with pytest.raises(ValueError, match="SAC finetuning needs the tanh-Gaussian heads"):
        policy.action_distribution(belief, 0)


def test_a_mixture_policy_saves_and_loads_with_its_heads(tmp_path):
    policy = make_policy(observer="gru", bc_likelihood="gmm", gmm_modes=3, action_selection="sample")
    policy.save_pretrained(tmp_path)
    loaded = MembotPolicy.from_pretrained(tmp_path).eval()
    assert (loaded.config.bc_likelihood, loaded.config.gmm_modes) == ("gmm", 3)
    batch = {OBS_STATE: torch.randn(8, 39), OBS_AVAILABLE: torch.ones(8), "task_index": torch.ones(8, dtype=torch.long)}
    actions = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(4)
        actions.append(p.select_action(dict(batch)))
    torch.testing.assert_close(actions[0], actions[1], rtol=0, atol=0)
