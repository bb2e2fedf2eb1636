"""Hierarchical video planning (coarse + temporal SR) and the inverse-dynamics policy."""
from unipi_jax.planning.planner import HostPlanner, PlannerModels, SampleConfig, sample_plan
from unipi_jax.planning.policy import (EpisodeFns, ExecutionConfig, control_targets,
                                       execute_actions, frame_pairs, infer_actions, run_policy,
                                       segment_lengths)

__all__ = [
    "EpisodeFns", "ExecutionConfig", "HostPlanner", "PlannerModels", "SampleConfig",
    "control_targets", "execute_actions", "frame_pairs", "infer_actions", "run_policy",
    "sample_plan", "segment_lengths",
]
