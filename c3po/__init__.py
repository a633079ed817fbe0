"""C3PO: goal-conditioned policy learning on ChronoGEM's goal datasets.

Built on ``chronogem`` (imports flow one way: ``c3po`` -> ``chronogem``): the goal-conditioned view of any
registered env (``goals``), the success-threshold curriculum (``curriculum``), the training regime with
checkpoints (``train``), evaluation at fixed thresholds (``evaluate``) and the trained policy as a torch
module (``load_policy``).
"""

import chronogem as _chronogem  # noqa: F401  (JAX's memory setting must precede any JAX import)

from c3po.curriculum import Curriculum, curriculum_step  # noqa: E402
from c3po.evaluate import evaluate_success, make_evaluator  # noqa: E402
from c3po.goals import (  # noqa: E402
    FALL_HEIGHT,
    GoalLayout,
    GoalState,
    GoalTask,
    body_points,
    goal_distance,
    goal_layout,
    goal_reward,
    success,
)
from c3po.policy import GoalPolicy, load_policy  # noqa: E402
# (the function c3po.train.train is not re-exported: ``c3po.train`` names the module)
from c3po.train import C3POConfig, Trainer, load_checkpoint  # noqa: E402

__all__ = [
    "C3POConfig", "Curriculum", "FALL_HEIGHT", "GoalLayout", "GoalPolicy", "GoalState", "GoalTask", "Trainer",
    "body_points", "curriculum_step", "evaluate_success", "goal_distance", "goal_layout", "goal_reward",
    "load_checkpoint", "load_policy", "make_evaluator", "success",
]
