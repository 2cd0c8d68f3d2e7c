"""Observers: the contract every one keeps (check_observer), and one from another installed package, found by its
entry point, trained, saved, loaded in a fresh process and named as a sweep's method."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot_policy_membot import observers
from lerobot_policy_membot.observers import OBSERVERS, Observer, check_observer, known_observers
from torch import nn

ROOT = Path(__file__).resolve().parent.parent

# a package of its own: an exponential moving average of a learned projection, h_t = a h_{t-1} + (1 - a) W x_t
TOY_PACKAGE = '''
import torch
from torch import nn

from lerobot_policy_membot import Observer


class MovingAverage(Observer):
    def __init__(self, input_dim, hidden_dim, belief_dim):
        super().__init__(input_dim, hidden_dim, belief_dim)
        self.value = nn.Linear(input_dim, belief_dim)
        self.logit = nn.Parameter(torch.zeros(belief_dim))

    def initial_state(self, batch_size, device):
        return torch.zeros(batch_size, self.belief_dim, device=device)

    def step(self, x, state):
        a = torch.sigmoid(self.logit)
        h = a * state + (1 - a) * self.value(x)
        return h, h

    def forward_sequence(self, x, lengths=None):
        h, out = self.initial_state(x.shape[0], x.device), []
        for t in range(x.shape[1]):
            h = self.step(x[:, t], h)[1]
            out.append(h)
        return torch.stack(out, dim=1)
'''


def install_toy_package(where: Path, entry: str = "ema = membot_toy_observer:MovingAverage") -> Path:
    """The package and the metadata pip would write for it (a dist-info with its entry points), on ``where``."""
    (where / "membot_toy_observer").mkdir(parents=True)
    (where / "membot_toy_observer" / "__init__.py").write_text(TOY_PACKAGE)
    info = where / "membot_toy_observer-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: membot-toy-observer\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[membot.observers]\n{entry}\n")
    return where


@pytest.fixture
def toy_package(tmp_path, monkeypatch):
    """The toy package importable here, its entry points not yet read; the registry as it was afterwards."""
    before = dict(OBSERVERS)
    where = install_toy_package(tmp_path / "site")
    monkeypatch.syspath_prepend(str(where))
    monkeypatch.setattr(observers, "_entry_points_loaded", False)
    yield where
    OBSERVERS.clear()
    OBSERVERS.update(before)
    sys.modules.pop("membot_toy_observer", None)


@pytest.mark.parametrize("name", sorted(OBSERVERS))
def test_every_built_in_observer_keeps_the_contract(name):
    check_observer(name)


class _Broken(Observer):
    def __init__(self, input_dim, hidden_dim, belief_dim):
        super().__init__(input_dim, hidden_dim, belief_dim)
        self.value = nn.Linear(input_dim, belief_dim)

    def initial_state(self, batch_size, device):
        return torch.zeros(batch_size, self.belief_dim, device=device)

    def step(self, x, state):
        h = state + self.value(x)
        return h, h

    def forward_sequence(self, x, lengths=None):
        return self.value(x).cumsum(dim=1)


class _Acausal(_Broken):  # the sequence pass sums the future too
    def forward_sequence(self, x, lengths=None):
        return self.value(x).flip(1).cumsum(dim=1).flip(1)


class _WrongWidth(_Broken):
    def forward_sequence(self, x, lengths=None):
        return torch.cat([super().forward_sequence(x), x[..., :1]], dim=-1)


class _Unused(_Broken):
    def __init__(self, input_dim, hidden_dim, belief_dim):
        super().__init__(input_dim, hidden_dim, belief_dim)
        self.spare = nn.Linear(input_dim, belief_dim)


class _SaysStateless(_Broken):
    stateful = False


@pytest.mark.parametrize("cls, match", [
    (_Broken, None),
    (_Acausal, r"step and forward_sequence disagree at step 0 of sequence 0"),
    (_WrongWidth, r"forward_sequence gave beliefs of shape \(3, 9, 9\), expected \(3, 9, 8\)"),
    (_Unused, r"parameters \['spare.weight', 'spare.bias'\] get no gradient"),
    (_SaysStateless, r"says stateful=False, but its beliefs depend on earlier inputs"),
])
def test_the_contract_check_names_what_an_observer_breaks(cls, match, monkeypatch):
    monkeypatch.setitem(OBSERVERS, "under_test", cls)
    state = torch.get_rng_state()
    if match is None:
        check_observer("under_test")  # a running sum keeps the contract
    else:
        with pytest.raises(AssertionError, match=match):
            check_observer("under_test")
    assert torch.equal(torch.get_rng_state(), state)  # the caller's random state is left alone


def test_an_observer_of_another_package_trains_saves_and_loads_by_its_entry_point(toy_package, small_dataset,
                                                                                tmp_path):
    from lerobot_policy_membot import MembotConfig

    from membot.evaluation.report import label
    from membot.evaluation.sweep_config import EvalDropoutConfig
    from membot.evaluation.sweep_training import _pretrain_config
    from membot.training.train import main as membot_train

    assert "ema" not in OBSERVERS and "membot_toy_observer" not in sys.modules  # nothing loaded it yet
    assert MembotConfig(observer="ema").observer == "ema"  # the config's check reads the entry points
    assert known_observers()["ema"].__module__ == "membot_toy_observer"
    check_observer("ema")

    cfg, root = small_dataset
    out = tmp_path / "run"
    membot_train([f"--config_path={ROOT / 'train.yaml'}", f"--dataset.repo_id={cfg.repo_id}",
                  f"--dataset.root={root}", "--policy.observer=ema", "--policy.history=full", "--steps=2",
                  "--batch_size=4", "--save_freq=2", f"--output_dir={out}"], progress=False)
    model = out / "checkpoints" / "last" / "pretrained_model"
    # a fresh process that never names the package: loading the checkpoint finds the observer by its entry point
    loaded = subprocess.run([sys.executable, "-c", (
        "import sys, numpy as np\n"
        "from membot.checkpoints import act, load_pretrained\n"
        f"policy, pre, post = load_pretrained({str(model)!r})\n"
        "print(type(policy.observer).__module__, act(policy, pre, post, np.zeros((2, 39), np.float32), "
        "'reach-v3').shape)\n")],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(toy_package)})
    assert loaded.returncode == 0, loaded.stderr[-2000:]
    assert loaded.stdout.split() == ["membot_toy_observer", "(2,", "4)"]

    # its Hub card names the package a downloader needs
    from membot.checkpoints import load_pretrained

    card = load_pretrained(model)[0].card_section("local/mw_small")
    assert "Observer `ema`" in card and "The observer comes from the `membot-toy-observer` package" in card
    assert OBSERVERS["lstm"].package == ""  # a built-in observer's card says nothing of the kind

    # where the package is not installed, loading names the checkpoint and the observer it lacks
    OBSERVERS.pop("ema")
    sys.path.remove(str(toy_package))
    observers._entry_points_loaded = False
    with pytest.raises(ValueError, match=rf"checkpoint {model}: policy.observer='ema' is unknown"):
        load_pretrained(model)
    assert "ema" not in known_observers()  # nothing of the package's is left to find
    sys.path.insert(0, str(toy_package))
    observers._entry_points_loaded = False

    # a sweep's row: MEMBOT with the full history and that observer, like the other full-history rows
    sweep = EvalDropoutConfig(preset="small", methods=["membot_observer_ema", "memoryless"], tasks=["reach-v3"],
                              obs_probs=[1.0], dataset_repo_id=cfg.repo_id, dataset_root=str(root),
                              output_dir=str(tmp_path / "o"), work_dir=str(tmp_path / "w"), progress=False)
    policy = _pretrain_config(sweep, "membot_observer_ema", None).policy
    assert (policy.observer, policy.history, policy.observer_input_prev_action) == ("ema", "full", True)
    assert label("membot_observer_ema") == "MEMBOT - ema (Full)"


def test_bad_observer_entry_points_and_names_are_clear_errors(tmp_path, monkeypatch):
    from membot.evaluation.sweep_config import EvalDropoutConfig

    before = dict(OBSERVERS)
    try:
        for i, (entry, error, match) in enumerate([
            ("ema = membot_toy_observer:Missing", ImportError,
             r"observer entry point ema = membot_toy_observer:Missing \(membot.observers, in membot-toy-observer\) "
             r"did not load: AttributeError"),
            ("ema = membot_toy_observer:nn", TypeError, r"is <module 'torch.nn'.*not a subclass of"),
            ("lstm = membot_toy_observer:MovingAverage", ValueError, r"takes the name of the built-in LSTMObserver"),
        ]):
            where = install_toy_package(tmp_path / f"site{i}", entry)
            monkeypatch.syspath_prepend(str(where))
            monkeypatch.setattr(observers, "_entry_points_loaded", False)
            with pytest.raises(error, match=match):
                known_observers()
            monkeypatch.undo()
            sys.modules.pop("membot_toy_observer", None)
    finally:
        OBSERVERS.clear()
        OBSERVERS.update(before)
    with pytest.raises(ValueError, match=r"method 'membot_observer_nope': no observer 'nope' is registered; "
                                         r"registered: \['diag_ssm', 'framestack', 'gru', 'lstm', .*'ssm'"):
        EvalDropoutConfig(preset="small", methods=["membot_observer_nope"], tasks=["reach-v3"], progress=False)
    with pytest.raises(ValueError, match=r"unknown method 'membot_observer_'"):
        EvalDropoutConfig(preset="small", methods=["membot_observer_"], tasks=["reach-v3"], progress=False)

