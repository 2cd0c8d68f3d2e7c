"""Memory observers g_psi: b_t, h_t = g(x_t, h_{t-1}), behind one small interface.

A config string picks one (``MembotConfig.observer``); adding a variant is one class with
``@register_observer("name")``, here or in another installed package that names it under the ``membot.observers``
entry points (``known_observers``). Every observer offers two ways to run:

* ``forward_sequence(x, lengths)`` -- a whole right-padded batch from the zero state (training);
* ``step(x, state)`` -- one step at a time (inference), which must agree with the sequence pass.

``check_observer`` tests a new one against that contract.
"""

from __future__ import annotations

import importlib.metadata
import math
from abc import ABC, abstractmethod
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

OBSERVERS: dict[str, type[Observer]] = {}
# another package's observers: [project.entry-points."membot.observers"] name = "package.module:Class"
ENTRY_POINT_GROUP = "membot.observers"
_entry_points_loaded = False


def register_observer(name: str):
    def deco(cls: type[Observer]) -> type[Observer]:
        OBSERVERS[name] = cls
        cls.name = name
        return cls

    return deco


def known_observers() -> dict[str, type[Observer]]:
    """Every observer a config may name: the built-in ones and those that installed packages declare under the
    ``membot.observers`` entry points. Those load on the first call, so every process that loads this plugin
    (lerobot-train, lerobot-eval, a sweep's workers) finds them, and one that names only built-in observers
    imports no other package's code."""
    global _entry_points_loaded
    if _entry_points_loaded:
        return OBSERVERS
    builtin = dict(OBSERVERS)
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        where = f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}, in {ep.dist.name if ep.dist else '?'})"
        try:
            cls = ep.load()
        except Exception as e:
            raise ImportError(f"observer {where} did not load: {type(e).__name__}: {e}") from e
        if not (isinstance(cls, type) and issubclass(cls, Observer)):
            raise TypeError(f"observer {where} is {cls!r}, not a subclass of lerobot_policy_membot.Observer")
        if ep.name in builtin and builtin[ep.name] is not cls:
            raise ValueError(f"observer {where} takes the name of the built-in {builtin[ep.name].__name__}: "
                             "rename the entry point")
        register_observer(ep.name)(cls)
        cls.package = ep.dist.name if ep.dist else ep.value.partition(":")[0]
    _entry_points_loaded = True
    return OBSERVERS


def make_observer(name: str, input_dim: int, hidden_dim: int, belief_dim: int, skip: bool = False) -> Observer:
    observers = OBSERVERS if name in OBSERVERS else known_observers()
    if name not in observers:
        raise ValueError(f"unknown observer {name!r}; registered observers: {sorted(observers)}")
    observer = observers[name](input_dim, hidden_dim, belief_dim)
    return SkipObserver(observer) if skip else observer


class Observer(nn.Module, ABC):
    name: str = ""
    stateful: bool = True  # False: the belief depends on the current input only
    package: str = ""  # the installed distribution whose entry point gave it ("": built in)

    def __init__(self, input_dim: int, hidden_dim: int, belief_dim: int):
        super().__init__()
        self.input_dim, self.hidden_dim, self.belief_dim = input_dim, hidden_dim, belief_dim

    @abstractmethod
    def initial_state(self, batch_size: int, device: torch.device) -> Any: ...

    @abstractmethod
    def step(self, x: Tensor, state: Any) -> tuple[Tensor, Any]:
        """x (B, D) -> belief (B, belief_dim), next state."""

    @abstractmethod
    def forward_sequence(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        """x (B, T, D), right-padded to ``lengths`` -> beliefs (B, T, belief_dim); padded steps are junk."""


@register_observer("none")
class NoMemory(Observer):
    """Memoryless: the belief is the current input (the paper's "Memoryless Policy + MLP Encoder")."""

    stateful = False

    def __init__(self, input_dim: int, hidden_dim: int, belief_dim: int):
        super().__init__(input_dim, hidden_dim, input_dim)

    def initial_state(self, batch_size: int, device: torch.device) -> None:
        return None

    def step(self, x: Tensor, state: None) -> tuple[Tensor, None]:
        return x, None

    def forward_sequence(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        return x


class _TorchRNN(Observer):
    """LSTM / GRU from torch.nn.

    Sequences arrive right-padded (valid steps first), so the recurrence over the padded tail cannot
    change any valid output. On CUDA the padded steps are skipped with packed sequences (cuDNN runs them
    fused). On the CPU packing is slower than computing the tail: its backward pass slices the batch
    step by step and fills a full-size gradient per slice (2.5x slower for 64 x 80 steps, measured), so
    the CPU path runs the padded batch, trimmed by the policy to the longest valid length.
    """

    rnn_cls: type[nn.RNNBase]

    def __init__(self, input_dim: int, hidden_dim: int, belief_dim: int):
        super().__init__(input_dim, hidden_dim, hidden_dim)
        self.rnn = self.rnn_cls(input_dim, hidden_dim, num_layers=1, batch_first=True)

    def initial_state(self, batch_size: int, device: torch.device) -> Any:
        return None  # torch.nn RNNs start from zeros

    def _cell(self, x: Tensor, state: Any) -> Any:
        """One step with the RNN's own weights. A length-1 call of the full RNN costs ~10x more on a CPU
        (oneDNN sets up its sequence kernel on every call), and inference runs one step per env step."""
        raise NotImplementedError

    def step(self, x: Tensor, state: Any) -> tuple[Tensor, Any]:
        if state is None:
            zeros = x.new_zeros(x.shape[0], self.hidden_dim)
            state = (zeros, zeros) if isinstance(self.rnn, nn.LSTM) else zeros
        state = self._cell(x, state)
        return (state[0] if isinstance(state, tuple) else state), state

    def forward_sequence(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        if lengths is None or not x.is_cuda or bool((lengths == x.shape[1]).all()):
            return self.rnn(x)[0]
        packed = pack_padded_sequence(x, lengths.cpu(), batch_first=True, enforce_sorted=False)
        out, _ = self.rnn(packed)
        return pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])[0]


@register_observer("lstm")
class LSTMObserver(_TorchRNN):
    rnn_cls = nn.LSTM

    def _cell(self, x: Tensor, state: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
        r = self.rnn
        return torch.lstm_cell(x, state, r.weight_ih_l0, r.weight_hh_l0, r.bias_ih_l0, r.bias_hh_l0)


@register_observer("gru")
class GRUObserver(_TorchRNN):
    rnn_cls = nn.GRU

    def _cell(self, x: Tensor, state: Tensor) -> Tensor:
        r = self.rnn
        return torch.gru_cell(x, state, r.weight_ih_l0, r.weight_hh_l0, r.bias_ih_l0, r.bias_hh_l0)


@register_observer("ssm")
class TanhSSMObserver(Observer):
    """The paper's state-space observer: h_t = tanh(W_h h_{t-1} + W_o x_t + b), projected to the belief."""

    def __init__(self, input_dim: int, hidden_dim: int, belief_dim: int):
        super().__init__(input_dim, hidden_dim, belief_dim)
        self.w_o = nn.Linear(input_dim, hidden_dim)
        self.w_h = nn.Linear(hidden_dim, hidden_dim, bias=False)
        self.proj = nn.Linear(hidden_dim, belief_dim)

    def initial_state(self, batch_size: int, device: torch.device) -> Tensor:
        return torch.zeros(batch_size, self.hidden_dim, device=device)

    def step(self, x: Tensor, state: Tensor) -> tuple[Tensor, Tensor]:
        h = torch.tanh(self.w_h(state) + self.w_o(x))
        return self.proj(h), h

    def forward_sequence(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        drive = self.w_o(x)  # all input projections in one matmul; only W_h h stays in the loop
        h = x.new_zeros(x.shape[0], self.hidden_dim)
        states = []
        for t in range(x.shape[1]):
            h = torch.tanh(self.w_h(h) + drive[:, t])
            states.append(h)
        return self.proj(torch.stack(states, dim=1))


def _blocked_scan(a: Tensor, b: Tensor) -> Tensor:
    """h_t = a_t h_{t-1} + b_t (h_{-1} = 0) along dim 1 in about 2 sqrt(T) sequential steps, no autograd.

    The sequence is cut into blocks of C ~ sqrt(T) steps; the recurrence runs inside all blocks at once
    (with the running product of a), then across the block ends, and each block adds its incoming carry.
    """
    batch, steps, dim = b.shape
    c = max(1, math.isqrt(steps - 1) + 1)
    n = -(-steps // c)
    pad = n * c - steps
    a = F.pad(a, (0, 0, 0, pad), value=1.0).reshape(batch, n, c, dim)
    b = F.pad(b, (0, 0, 0, pad)).reshape(batch, n, c, dim)
    h, prod = torch.empty_like(b), torch.empty_like(a)
    h[:, :, 0], prod[:, :, 0] = b[:, :, 0], a[:, :, 0]
    for t in range(1, c):
        torch.addcmul(b[:, :, t], a[:, :, t], h[:, :, t - 1], out=h[:, :, t])
        torch.mul(prod[:, :, t - 1], a[:, :, t], out=prod[:, :, t])
    carry = b.new_zeros(batch, dim)
    incoming = torch.empty(batch, n, dim, dtype=b.dtype, device=b.device)
    for k in range(n):
        incoming[:, k] = carry
        carry = prod[:, k, -1] * carry + h[:, k, -1]
    return (h + prod * incoming.unsqueeze(2)).reshape(batch, n * c, dim)[:, :steps]


def _doubling_scan(a: Tensor, b: Tensor) -> Tensor:
    """The same recurrence in log2(T) steps (Hillis-Steele; operator (a1, b1).(a2, b2) = (a1 a2, a2 b1 + b2)).

    More arithmetic than the blocked scan but fewer, larger steps: faster while the tensors are small.
    """
    shift = 1
    while shift < b.shape[1]:
        b = b + a * F.pad(b[:, :-shift], (0, 0, shift, 0))
        a = a * F.pad(a[:, :-shift], (0, 0, shift, 0), value=1.0)
        shift *= 2
    return b


def _scan(a: Tensor, b: Tensor) -> Tensor:
    # small problems are bound by the number of steps, large ones by memory traffic (measured on a CPU)
    return _doubling_scan(a, b) if b.numel() <= 1 << 16 else _blocked_scan(a, b)


class _LinearRecurrence(torch.autograd.Function):
    """The scan with a hand-written adjoint: backward is one more scan, in reverse, instead of an
    autograd graph over every step (the graph, not the arithmetic, is what costs on a CPU)."""

    @staticmethod
    def forward(ctx, a: Tensor, b: Tensor) -> Tensor:
        h = _scan(a, b)
        ctx.save_for_backward(a, h)
        return h

    @staticmethod
    def backward(ctx, grad_h: Tensor) -> tuple[Tensor, Tensor]:
        a, h = ctx.saved_tensors
        # g_t = dL/dh_t + a_{t+1} g_{t+1}; then dL/db_t = g_t and dL/da_t = g_t h_{t-1}
        a_next = F.pad(a[:, 1:], (0, 0, 0, 1))
        g = _scan(a_next.flip(1), grad_h.contiguous().flip(1)).flip(1)
        return g * F.pad(h[:, :-1], (0, 0, 1, 0)), g


def linear_scan(decay: Tensor, drive: Tensor) -> Tensor:
    """All h_t of h_t = decay_t * h_{t-1} + drive_t (h_{-1} = 0) along dim 1, differentiable in both."""
    return _LinearRecurrence.apply(decay.contiguous(), drive.contiguous())


@register_observer("diag_ssm")
class DiagonalSSMObserver(Observer):
    """A selective diagonal linear recurrence (in the family of LRU / S5 / Mamba / minGRU).

    h_t = a_t * h_{t-1} + (1 - a_t) * v_t with a_t = sigmoid(W_a x_t + c) in (0, 1) per channel and
    v_t = W_v x_t. The input-dependent decay lets the observer hold its state through an outage (a_t -> 1
    when the availability bit says the frame is missing). Linear in h, so training runs as a blocked
    parallel scan with a hand-written backward (``linear_scan``).
    """

    parallel: bool = True  # False: the step-by-step loop (for checks and the scan benchmark)

    def __init__(self, input_dim: int, hidden_dim: int, belief_dim: int):
        super().__init__(input_dim, hidden_dim, belief_dim)
        self.gate = nn.Linear(input_dim, hidden_dim)
        self.value = nn.Linear(input_dim, hidden_dim)
        self.norm = nn.LayerNorm(hidden_dim)
        self.proj = nn.Linear(hidden_dim, belief_dim)
        nn.init.constant_(self.gate.bias, 2.0)  # start with slow decay (a ~ 0.88): long memory

    def initial_state(self, batch_size: int, device: torch.device) -> Tensor:
        return torch.zeros(batch_size, self.hidden_dim, device=device)

    def _read(self, h: Tensor) -> Tensor:
        return self.proj(F.gelu(self.norm(h)))

    def step(self, x: Tensor, state: Tensor) -> tuple[Tensor, Tensor]:
        a = torch.sigmoid(self.gate(x))
        h = a * state + (1 - a) * self.value(x)
        return self._read(h), h

    def forward_sequence(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        a = torch.sigmoid(self.gate(x))
        drive = (1 - a) * self.value(x)
        if self.parallel:
            h = linear_scan(a, drive)
        else:
            state = x.new_zeros(x.shape[0], self.hidden_dim)
            hs = []
            for t in range(x.shape[1]):
                state = a[:, t] * state + drive[:, t]
                hs.append(state)
            h = torch.stack(hs, dim=1)
        return self._read(h)


@register_observer("framestack")
class FrameStack(Observer):
    """No learned memory: the belief is the latest ``FRAMES`` inputs side by side (oldest first, zeros
    before the episode start). The classic frame-stacking baseline for partial observability."""

    frames: int = 4

    def __init__(self, input_dim: int, hidden_dim: int, belief_dim: int):
        super().__init__(input_dim, hidden_dim, input_dim * self.frames)

    def initial_state(self, batch_size: int, device: torch.device) -> Tensor:
        return torch.zeros(batch_size, self.frames - 1, self.input_dim, device=device)

    def step(self, x: Tensor, state: Tensor) -> tuple[Tensor, Tensor]:
        stacked = torch.cat([state, x.unsqueeze(1)], dim=1)
        return stacked.flatten(1), stacked[:, 1:]

    def forward_sequence(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        padded = F.pad(x, (0, 0, self.frames - 1, 0))
        steps = x.shape[1]
        return torch.cat([padded[:, i : i + steps] for i in range(self.frames)], dim=-1)


class SkipObserver(Observer):
    """b_t = g(x_t, h_{t-1}) + W x_t: the current input reaches the belief past the recurrence, so a frame that is
    present can steer the action without being squeezed through the memory's bounded state."""

    def __init__(self, inner: Observer):
        super().__init__(inner.input_dim, inner.hidden_dim, inner.belief_dim)
        self.inner, self.stateful, self.name = inner, inner.stateful, inner.name
        self.skip = nn.Linear(inner.input_dim, inner.belief_dim)

    def initial_state(self, batch_size: int, device: torch.device) -> Any:
        return self.inner.initial_state(batch_size, device)

    def step(self, x: Tensor, state: Any) -> tuple[Tensor, Any]:
        belief, state = self.inner.step(x, state)
        return belief + self.skip(x), state

    def forward_sequence(self, x: Tensor, lengths: Tensor | None = None) -> Tensor:
        return self.inner.forward_sequence(x, lengths) + self.skip(x)


def check_observer(name: str, input_dim: int = 6, hidden_dim: int = 16, belief_dim: int = 8, batch: int = 3,
                   steps: int = 9, atol: float = 1e-5, device: str = "cpu") -> None:
    """The contract the policy relies on, checked on random inputs for the observer registered as ``name`` (call
    it from a new observer's tests). Raises AssertionError saying what broke: the belief's shape, ``step`` from
    ``initial_state`` against ``forward_sequence`` on right-padded sequences (valid steps only: the padding after a
    sequence may change nothing before it), a ``stateful=False`` belief that depends on earlier inputs, or a
    parameter that gets no gradient (an unused weight also breaks multi-process training). ``device="cuda"`` runs
    it where training runs on a GPU (the LSTM and GRU take another path there)."""
    with torch.random.fork_rng(devices=[]):  # the caller's random state stays as it was
        torch.manual_seed(0)
        _check_observer(name, make_observer(name, input_dim, hidden_dim, belief_dim).to(device).eval(),
                        torch.randn(batch, steps, input_dim).to(device), atol)


def _check_observer(name: str, observer: Observer, x: Tensor, atol: float) -> None:
    batch, steps, _ = x.shape
    lengths = torch.tensor([steps] + [max(1, steps - 3 * (i + 1)) for i in range(batch - 1)], device=x.device)
    with torch.no_grad():
        _check_outputs(name, observer, x, lengths, atol)
    if not any(p.requires_grad for p in observer.parameters()):
        return  # nothing to learn (the memoryless and frame-stacking observers)
    observer.train()
    observer.forward_sequence(x, lengths).sum().backward()
    idle = [n for n, p in observer.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.any())]
    if idle:
        raise AssertionError(f"observer {name!r}: parameters {idle} get no gradient from the beliefs")


def _check_outputs(name: str, observer: Observer, x: Tensor, lengths: Tensor, atol: float) -> None:
    batch, steps, _ = x.shape
    seq = observer.forward_sequence(x, lengths)
    want = (batch, steps, observer.belief_dim)
    if tuple(seq.shape) != want:
        raise AssertionError(f"observer {name!r}: forward_sequence gave beliefs of shape {tuple(seq.shape)}, expected "
                             f"{want} (batch, steps, its belief_dim)")
    state, stepped = observer.initial_state(batch, x.device), []
    for t in range(steps):
        belief, state = observer.step(x[:, t], state)
        if tuple(belief.shape) != (batch, observer.belief_dim):
            raise AssertionError(f"observer {name!r}: step gave a belief of shape {tuple(belief.shape)}, expected "
                                 f"{(batch, observer.belief_dim)}")
        stepped.append(belief)
    stepped = torch.stack(stepped, dim=1)
    for b, n in enumerate(lengths.tolist()):
        gap = (seq[b, :n] - stepped[b, :n]).abs().amax(dim=-1)
        if bool((gap > atol).any()):
            t = int(torch.nonzero(gap > atol)[0])
            raise AssertionError(f"observer {name!r}: step and forward_sequence disagree at step {t} of sequence {b} "
                                 f"(length {n} of {steps}): max |difference| {float(gap[t]):.3g} > atol {atol}")
    if not observer.stateful:
        alone = torch.cat([observer.forward_sequence(x[:, t:t + 1]) for t in range(steps)], dim=1)
        if not torch.allclose(alone, seq, atol=atol, rtol=0):
            raise AssertionError(f"observer {name!r} says stateful=False, but its beliefs depend on earlier inputs")
