"""Model cards validated at the configured Hub endpoint, for pushes to a self-hosted or mirrored Hub.

Kept out of the model code: it patches huggingface_hub (LeRobot's Hub layer) for the duration of one push, and
``MembotPolicy.generate_model_card`` (which ``lerobot-train --policy.push_to_hub`` calls) and ``membot push``
both go through it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from huggingface_hub import RepoCard, constants
from huggingface_hub.utils import get_session, hf_raise_for_status


@contextlib.contextmanager
def card_validation_at_endpoint() -> Iterator[None]:
    """Validate cards at ``HF_ENDPOINT`` instead of always at huggingface.co.

    huggingface_hub 1.33's ``RepoCard.validate`` posts to ``https://huggingface.co/api/validate-yaml`` whatever
    ``HF_ENDPOINT`` says, so pushing to a self-hosted or mirrored Hub fails where huggingface.co is not
    reachable. Inside this block (LeRobot's dataset push and the policy card go through it) the same
    request goes to the configured endpoint. With the default endpoint nothing changes.
    """
    if constants.ENDPOINT.rstrip("/") == "https://huggingface.co":
        yield
        return
    original = RepoCard.validate

    def validate(card: RepoCard, repo_type: str | None = None) -> None:
        body = {"repoType": repo_type or card.repo_type, "content": str(card)}
        response = get_session().post(f"{constants.ENDPOINT}/api/validate-yaml", json=body,
                                      headers={"Accept": "text/plain"})
        if response.status_code == 400:
            raise ValueError(response.text)
        hf_raise_for_status(response)

    RepoCard.validate = validate
    try:
        yield
    finally:
        RepoCard.validate = original
