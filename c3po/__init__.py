"""C3PO: goal-conditioned policy learning on ChronoGEM's goal datasets.

Built on ``chronogem`` (imports flow one way: ``c3po`` -> ``chronogem``): the goal-conditioned view of any
registered env (``goals``), the success-threshold curriculum (``curriculum``), the training regime with
checkpoints (``train``), evaluation (``evaluate``: success at thresholds, success-vs-eps curves and their
AUC, cross-validation across goal sets, EWGA) and the trained policy as a torch module (``load_policy``).
"""

import chronogem as _chronogem  # noqa: F401  (JAX's memory setting must precede any JAX import)

from c3po.config import CPU_DEFAULTS, PAPER_SAC, c3po_config, device_config, flat_settings, with_settings  # noqa: E402
from c3po.curriculum import Curriculum, curriculum_step  # noqa: E402
from c3po.crossval import EvalConfig, cross_validate  # noqa: E402
from c3po.evaluate import auc, eps_grid, evaluate_policy, evaluate_success, ewga, make_evaluator, success_curve  # noqa: E402
from c3po.report import write_report  # noqa: E402
from c3po.goals import (  # noqa: E402
    GoalLayout,
    GoalState,
    GoalTask,
    body_points,
    goal_distance,
    goal_layout,
    goal_reward,
    success,
)
from c3po.expert import ExpertConfig, ForwardReward, ForwardTask, forward_reward, load_expert  # noqa: E402
from c3po.expert import train_expert  # noqa: E402
from c3po.expert_run import DemoConfig, demonstration_summary, moves, run_expert  # noqa: E402
from c3po.imitation_diagnostics import nearest_goal_distance, support_report  # noqa: E402
from c3po.imitation import Imitation, StudyConfig, imitate, imitate_chronogem, imitation_study, imitation_table  # noqa: E402
from c3po.pursuit import Pursuit, Trajectory, expert_trajectory, pursue  # noqa: E402
from c3po.policy import GoalPolicy, load_policy  # noqa: E402
from c3po.render import goal_frames, policy_video, render_video  # noqa: E402  (light: mujoco loads on use)
# (the function c3po.train.train is not re-exported: ``c3po.train`` names the module)
from c3po.train import C3POConfig, Trainer, load_checkpoint  # noqa: E402

__all__ = [
    "C3POConfig", "CPU_DEFAULTS", "PAPER_SAC", "c3po_config", "with_settings", "flat_settings", "Curriculum", "EvalConfig", "GoalLayout", "GoalPolicy", "GoalState", "GoalTask",
    "Trainer", "auc", "body_points", "cross_validate", "curriculum_step", "device_config", "eps_grid", "evaluate_policy",
    "evaluate_success", "ewga", "goal_distance", "goal_layout", "goal_reward", "load_checkpoint", "load_policy",
    "make_evaluator", "success", "success_curve", "write_report",
    # zero-shot imitation and pictures
    "ExpertConfig", "ForwardReward", "ForwardTask", "Imitation", "Pursuit", "StudyConfig",
    "Trajectory", "expert_trajectory", "forward_reward", "goal_frames", "imitate", "imitate_chronogem", "imitation_study",
    "imitation_table",
    "load_expert", "policy_video", "pursue", "render_video", "train_expert",
    "DemoConfig", "demonstration_summary", "moves", "run_expert", "nearest_goal_distance", "support_report",
]
