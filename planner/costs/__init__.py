"""One definition of each cost / reward term, shared by the optimizer, rewards and labels."""

from .terms import (  # noqa: F401
    BETA_KAPPA,
    D_MAX,
    EPS,
    EPS_C,
    LAMBDA_KAPPA,
    base_deltas,
    collision_penalty,
    collision_penalty_gn_weight,
    curvature,
    curvature_penalty,
    goal_distance,
    goal_reward,
    joint_violation,
    slip_terms,
    sphere_second_difference_sum,
    sphere_second_differences,
)
