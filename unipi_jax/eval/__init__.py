"""Evaluation: jit-compiled batched rollouts, success tables, reports, plan/rollout videos."""
from unipi_jax.eval.harness import evaluate
from unipi_jax.eval.metrics import Rate, results_table, success_rate, table_markdown
from unipi_jax.eval.policies import Options, evaluate_tasks, evaluate_workdir, options_from_config
from unipi_jax.eval.rollout import (Rollout, UniPiAgent, encode_goals, episode_keys,
                                    oracle_episodes, run_batches, sample_goals, unipi_episodes)
from unipi_jax.eval.trained import Trained, load_trained

__all__ = [
    "Options", "Rate", "Rollout", "Trained", "UniPiAgent",
    "encode_goals", "episode_keys", "evaluate", "evaluate_tasks", "evaluate_workdir",
    "load_trained", "options_from_config", "oracle_episodes", "results_table", "run_batches",
    "sample_goals", "success_rate", "table_markdown", "unipi_episodes",
]
