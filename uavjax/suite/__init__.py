"""The evaluation suite: conditions, policy discovery, the policy, PD and limit rows of one condition,
and the matrix of policies × references × disturbances, e.g.
``suite.evaluate_condition("runs/quick", c) for c in suite.paper_conditions(train_env)``.
"""
from uavjax.suite.conditions import (DEFAULT_NOISE_SEEDS, Condition, condition, condition_name,
                                     limit_note, normal_condition, paper_conditions, paper_key,
                                     steps_for_duration)
from uavjax.suite.matrix import DISTURBANCES, Disturbance, evaluate_matrix, references, register_disturbance
from uavjax.suite.rows import (AXES, QUANTITIES, REFERENCE_LABELS, REFERENCE_ROWS, STATS,
                               evaluate_algorithm, evaluate_condition, evaluate_controller, evaluate_limit, evaluate_pd,
                               evaluate_policies, label, leaves_mean, leaves_std, load_episodes,
                               median_seed_index, solve_limit)
from uavjax.suite.runs import discover_policies, evaluation_inputs, same_inputs, seed_number, training_env

__all__ = [
    "AXES", "Condition", "DEFAULT_NOISE_SEEDS", "DISTURBANCES", "Disturbance", "QUANTITIES",
    "REFERENCE_LABELS", "REFERENCE_ROWS", "STATS", "condition", "condition_name", "discover_policies",
    "evaluate_algorithm", "evaluate_condition", "evaluate_controller", "evaluate_limit", "evaluate_matrix", "evaluate_pd",
    "evaluate_policies", "evaluation_inputs", "label", "leaves_mean", "leaves_std", "limit_note",
    "load_episodes", "median_seed_index", "normal_condition", "paper_conditions", "paper_key",
    "references", "register_disturbance", "same_inputs", "seed_number", "solve_limit", "steps_for_duration", "training_env",
]
