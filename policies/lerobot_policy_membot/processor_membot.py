"""Pre/post processors: availability bit from the raw observation, then LeRobot's normalization.

The availability step runs before normalization on purpose: an outage is an all-zero *raw* observation
(what ``membot.dropout.ObservationDropout`` emits), which normalization would turn into -mean/std. The
policy then zeroes missing frames in normalized space, so the encoder sees the same input for an outage
in training and in the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
)
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.utils.constants import OBS_STATE

from .configuration_membot import MembotConfig

OBS_AVAILABLE = "observation.available"


@dataclass
@ProcessorStepRegistry.register("membot_observation_availability")
class ObservationAvailabilityStep(ObservationProcessorStep):
    """Adds ``observation.available`` (1.0 / 0.0): 0 where the raw state vector is all zeros (with ``dims``: where
    those entries, the group that drops, are all zeros). With ``cameras`` (a policy with per-sensor masks) it is one
    bit per sensor, stacked last: the state's, then each camera's (0 where that image is all black).

    An availability bit already in the observation (e.g. from an env) is combined with it (logical and).
    """

    key: str = OBS_STATE
    dims: list[int] | None = None
    cameras: list[str] | None = None

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        state = observation[self.key]
        if self.dims:
            state = state[..., list(self.dims)]
        available = (state != 0).any(dim=-1).to(torch.float32)
        if self.cameras:
            missing = [k for k in self.cameras if k not in observation]
            if missing:
                raise ValueError(f"the observation has no camera(s) {missing}; it has {sorted(observation)}")
            bits = [torch.as_tensor(observation[k]).flatten(-3).ne(0).any(-1).to(available) for k in self.cameras]
            available = torch.stack([available, *bits], dim=-1)
        if OBS_AVAILABLE in observation:
            given = torch.as_tensor(observation[OBS_AVAILABLE], dtype=torch.float32, device=available.device)
            # one given bit per step is every sensor's
            given = given.reshape(*available.shape[:-1], -1) if self.cameras else given.reshape(available.shape)
            available = available * given
        return {**observation, OBS_AVAILABLE: available}

    def get_config(self) -> dict[str, Any]:
        return {"key": self.key, **({"dims": list(self.dims)} if self.dims else {}),
                **({"cameras": list(self.cameras)} if self.cameras else {})}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def make_membot_pre_post_processors(
    config: MembotConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    s = make_default_policy_processor_steps(config, dataset_stats)
    cameras = sorted(k for k, ft in config.input_features.items() if ft.type is FeatureType.VISUAL) \
        if config.sensor_masks else None
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim,
                     ObservationAvailabilityStep(dims=list(config.mask_dims) or None, cameras=cameras), s.to_device,
                     s.normalize],
        output_steps=[s.unnormalize, s.to_cpu],
    )
