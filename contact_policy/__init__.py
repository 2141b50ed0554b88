"""contact_policy: ForceFlow, the force-conditioned flow-matching policy of the interaction stage.

Public surface (see docs/contact_policy.md):
    config      ForceFlowConfig, TrainConfig, PRESETS ("paper", "sim"), VARIANTS, preset()
    policy      ForceFlowPolicy (reset / observe / predict_chunk), PolicyObservation, Chunk
    train       train_policy()
    bench       benchmark_policy()
    errors      ContactPolicyError and its kinds (DatasetError, ObservationError, CheckpointError, ...)
This package imports nothing of v2f; it meets the framework through numpy arrays and these dataclasses.
"""

from contact_policy.config import PRESETS, VARIANTS, ForceFlowConfig, TrainConfig, preset
from contact_policy.errors import (
    CheckpointError,
    ContactPolicyError,
    DatasetError,
    ObservationError,
    PolicyConfigError,
)
from contact_policy.policy import Chunk, ForceFlowPolicy, PolicyObservation
from contact_policy.train import TrainResult, train_policy

__all__ = [
    "PRESETS",
    "VARIANTS",
    "CheckpointError",
    "Chunk",
    "ContactPolicyError",
    "DatasetError",
    "ForceFlowConfig",
    "ForceFlowPolicy",
    "ObservationError",
    "PolicyConfigError",
    "PolicyObservation",
    "TrainConfig",
    "TrainResult",
    "preset",
    "train_policy",
]
