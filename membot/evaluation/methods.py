"""The methods a sweep compares: the paper's six ablation rows plus ours, each a set of ``MembotConfig`` fields.

Every method is a MEMBOT policy trained by the same loop on the same demos with the same frame masking,
so rows differ only in what the table says. MEMBOT rows feed the observer the encoded frame, the availability
bit m_t and the previous action a_{t-1}: the recipe of the committed sweeps, kept as a row default that a run's
``policy_overrides`` may change (the policy's own default leaves a_{t-1} out, as the paper's observer does). The
memoryless rows see the current zeroed frame only (no m_t, no a_{t-1}: an a_{t-1} input would give them a one-step
memory through their own actions), as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

MEMORYLESS_INPUTS = {"observer_input_mask": False, "observer_input_prev_action": False}
# what the committed MEMBOT rows were trained with; a recipe's overrides may change it (the no-a_{t-1} candidates)
PREV_ACTION = {"observer_input_prev_action": True}


@dataclass(frozen=True)
class Method:
    name: str
    label: str  # the row name in tables (the paper's wording for its rows)
    policy: dict[str, Any] = field(default_factory=dict)  # what makes the row what it is: no override changes it
    paper_row: bool = False
    lerobot_type: str | None = None  # a LeRobot policy of this type, trained elsewhere (lerobot-train): acted only
    defaults: dict[str, Any] = field(default_factory=dict)  # the row's recipe where a run's overrides say nothing

    def policy_settings(self, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """The ``MembotConfig`` fields this row trains with: its defaults, then a run's ``overrides``, then the
        settings that make the row (which win)."""
        return {**self.defaults, **(overrides or {}), **self.policy}


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("membot_ssm", "MEMBOT - State Space", {"observer": "ssm", "history": "full"}, True,
               defaults=PREV_ACTION),
        Method("membot_lstm_full", "MEMBOT - LSTM (Full)", {"observer": "lstm", "history": "full"}, True,
               defaults=PREV_ACTION),
        Method("membot_lstm_partial10", "MEMBOT - LSTM (Partial-10)",
               {"observer": "lstm", "history": "partial", "history_steps": 10}, True, defaults=PREV_ACTION),
        # a window that outlasts the outages burst dropout makes over a long episode: a window of missing frames
        # only leaves the belief nothing to go on (scripts/outage_lengths.py; docs/evaluation-notes.md, robosuite)
        Method("membot_lstm_partial30", "MEMBOT - LSTM (Partial-30)",
               {"observer": "lstm", "history": "partial", "history_steps": 30}, defaults=PREV_ACTION),
        Method("membot_lstm_norecon", "MEMBOT - LSTM (No Recon)",
               {"observer": "lstm", "history": "full", "recon_weight": 0.0}, True, defaults=PREV_ACTION),
        Method("memoryless_encoder", "Memoryless Policy + MLP Encoder",
               {"observer": "none", "history": "partial", "history_steps": 1, **MEMORYLESS_INPUTS}, True),
        Method("memoryless", "Memoryless Policy",
               {"observer": "none", "use_encoder": False, "history": "partial", "history_steps": 1,
                **MEMORYLESS_INPUTS}, True),
        # the same policy trained on unmasked frames only: what a memoryless MLP does without masked-frame targets
        Method("memoryless_clean", "Memoryless Policy (clean frames)",
               {"observer": "none", "use_encoder": False, "history": "partial", "history_steps": 1,
                "p_mask_max": 0.0, **MEMORYLESS_INPUTS}),
        Method("membot_gru", "MEMBOT - GRU (Full)", {"observer": "gru", "history": "full"}, defaults=PREV_ACTION),
        Method("membot_diag_ssm", "MEMBOT - Diagonal SSM (Full)", {"observer": "diag_ssm", "history": "full"},
               defaults=PREV_ACTION),
        Method("framestack4", "Frame stack (4) MLP",
               {"observer": "framestack", "use_encoder": False, "history": "full", **MEMORYLESS_INPUTS}),
    )
}
# robomimic's Gaussian-head likelihood and a small head initialisation: well-conditioned for actions at exactly +-1
# (robomimic's grippers; MetaWorld's experts too). The defaults stay the paper's (docs/evaluation-notes.md)
BOUNDED_LIKELIHOOD = {"bc_likelihood": "bounded_mean", "head_init_scale": 0.01}
EXPERT = "expert"  # the scripted MetaWorld expert, memoryless (harness checks; no training)


LEROBOT_PREFIX = "lerobot_"  # lerobot_<type>: a checkpoint of LeRobot's own policy <type> (act, diffusion, ...)
# membot_observer_<name>: MEMBOT with the full history and any registered observer, another package's included
# (lerobot_policy_membot.observers.known_observers), trained like the other full-history rows
OBSERVER_PREFIX = "membot_observer_"


def lerobot_label(name: str) -> str:
    """The label of a ``lerobot_<type>`` row, spelled without LeRobot: a report of rows already run (the README's,
    a light Ray driver's) needs no policy registry to name them."""
    kind = name.removeprefix(LEROBOT_PREFIX)
    return f"LeRobot {kind.upper() if len(kind) <= 4 else kind} (trained by lerobot-train)"


def get_method(name: str) -> Method:
    """A registered method; ``membot_observer_<name>`` for MEMBOT with any registered observer; or
    ``lerobot_<type>`` for any policy type LeRobot knows: a reference row a sweep acts from the checkpoint it is
    given (``--checkpoints``) and does not train, since its recipe is LeRobot's."""
    if name in METHODS:
        return METHODS[name]
    if name.startswith(OBSERVER_PREFIX) and name != OBSERVER_PREFIX:  # the name is checked where jobs run
        observer = name.removeprefix(OBSERVER_PREFIX)
        return Method(name, f"MEMBOT - {observer} (Full)", {"observer": observer, "history": "full"},
                      defaults=PREV_ACTION)
    if name.startswith(LEROBOT_PREFIX):
        import lerobot.policies  # noqa: F401  (registers LeRobot's policy types)
        from lerobot.configs.policies import PreTrainedConfig

        kind = name.removeprefix(LEROBOT_PREFIX)
        known = PreTrainedConfig.get_known_choices()
        if kind not in known or kind == "membot":
            raise ValueError(f"method {name!r}: {kind!r} is not a LeRobot policy type other than membot; LeRobot "
                             f"knows {sorted(set(known) - {'membot'})}")
        return Method(name, lerobot_label(name), lerobot_type=kind)
    raise ValueError(f"unknown method {name!r}; choose from {sorted(METHODS)}, {EXPERT!r}, "
                     f"{OBSERVER_PREFIX}<observer> for MEMBOT with any registered observer, or "
                     f"{LEROBOT_PREFIX}<type> for a LeRobot policy's checkpoint")
