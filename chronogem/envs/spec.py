"""Each env's facts in one record: what ChronoGEM, C3PO, the reports, the renderer and the experts do
differently per env is asked of ``spec(name)``, never branched on the name.

``SPECS`` holds one ``EnvSpec`` per registered env: the kind of world (rooms, a MuJoCo body, planar), the
coverage grid, ChronoGEM's settings and prior for it, the torso height below which C3PO counts a fall, the
thresholds of its success curves, the renderer's camera and gymnasium's forward reward (the experts' task).
Plain data: the modules that use a field own what it means.
"""

from __future__ import annotations

import dataclasses
import math

Extent = tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class GymReward:
    """The constants of one body's gymnasium v5 reward and health test (gymnasium's defaults), which
    ``c3po.expert.forward_reward`` computes."""

    forward_weight: float
    """forward_reward_weight: multiplier of the x velocity."""

    ctrl_cost_weight: float
    """ctrl_cost_weight: multiplier of the squared norm of the applied control."""

    healthy_reward: float = 0.0
    """Reward of every step that ends healthy."""

    healthy_z: tuple[float, float] | None = None
    """Range of the root's height ``qpos[z_index]`` for a healthy state; None: no height test."""

    z_index: int = 1
    """Index of the root's height in qpos."""

    healthy_angle: tuple[float, float] | None = None
    """Range of the torso's angle ``qpos[angle_index]``; None: no angle test."""

    angle_index: int = 2
    """Index of the torso's angle in qpos."""

    healthy_state_range: tuple[float, float] | None = None
    """Range of every entry of ``concat(qpos, qvel)[state_from:]``; None: no such test."""

    state_from: int = 2
    """First entry of the state vector that ``healthy_state_range`` covers."""

    finite_state: bool = False
    """Healthy requires every qpos and qvel entry finite (ant)."""

    inclusive: bool = False
    """Ranges are closed (ant's test) rather than open (hopper's and walker2d's)."""

    excluded_positions: int = 1
    """Leading qpos entries (the ground position) that gymnasium's observation leaves out: 1 for the planar
    bodies (x), 2 for ant and humanoid (x, y)."""

    x_from_com: bool = False
    """The forward term follows the x of the centre of mass (humanoid) instead of the root's ``qpos[0]``."""

    @property
    def has_health(self) -> bool:
        return (self.healthy_z is not None or self.healthy_angle is not None
                or self.healthy_state_range is not None or self.finite_state)


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """One env's facts (see the module docstring)."""

    rooms: bool
    """The env has walls and named rooms (``walls``, ``free_cell_mask``, ``room_index``, ``config.rooms``):
    reports give free-space coverage and room shares, and pictures draw the walls."""

    body: bool
    """A MuJoCo body: it can be rendered (videos, frames) and imitates demonstrations as videos."""

    planar: bool
    """The root moves along x only (a 2-D body): reports add the x histogram."""

    grid: tuple[Extent, float]
    """The fixed grid of coverage: (extent (x0, x1, y0, y1), cell). The maze is its square; the bodies a square
    around the origin wide enough for what ChronoGEM reached on the GPU (points outside are counted as
    outside, never dropped silently)."""

    explorer: tuple[tuple[str, object], ...] = ()
    """ChronoGEM's settings for this env on top of ``ExplorerConfig``'s defaults (the paper's for the bodies),
    as (field, value) pairs (``chronogem.explorer.env_config``)."""

    c3po: tuple[tuple[str, object], ...] = ()
    """C3PO's settings for this env by flat name (``c3po.config.with_settings``) over the paper's defaults and,
    on a CPU, the CPU's (``c3po.device_config``): what `c3po train --env NAME` takes without flags."""

    min_torso_height: float | None = None
    """The paper's prior of this env (humanoid: 0.8, gymnasium's failure height): ChronoGEM keeps only
    candidates whose torso is above it, and C3PO's goal task counts a step below it as a fall. None: none."""

    eps_range: tuple[float, float] = (1e-3, 1e1)
    """The success curves' thresholds (eps_min, eps_max) on the squared distance: the bodies' in squared
    metres, from 3 cm to 3.2 m; the maze's from a tenth of its largest step to about a room (0.1 to 31.6
    units)."""

    camera: tuple[float, float] | None = None
    """The renderer's free camera: (distance to the body in m with nothing else to fit in, elevation in
    degrees): a side view for the planar bodies, from above at an angle for the 3-D ones. None: not a body."""

    gym_reward: GymReward | None = None
    """gymnasium v5's forward-progress reward and health test of this body (the experts' task); None where
    gymnasium has none."""


_BODY = dict(rooms=False, body=True)
SPECS: dict[str, EnvSpec] = {
    "maze": EnvSpec(
        rooms=True, body=False, planar=False, grid=((-100.0, 100.0, -100.0, 100.0), 2.0), eps_range=(1e-2, 1e3),
        # Measured on the default layout (docs/maze.md): a smoothed histogram fitted in closed form each step
        # is the exact density of two coordinates at a fraction of a flow's cost (9.7 to 15.6 s on 2 cores
        # against 167 to 233 s for nflows' NSF), and N = 4096 lets the population through the corridors within
        # the paper's T = 1000 (room shares within 0.012 of the free space's in total variation on each of 5
        # seeds); systematic
        # resampling and bounded log-weights stop the population collapsing.
        explorer=(("num_states", 4096), ("branching", 4), ("horizon", 1000), ("resampling", "systematic"),
                  ("max_log_weight_ratio", 3.0), ("min_ess_fraction", None), ("density", "grid"),
                  ("density_hparams", (("cells", 128), ("bandwidth", 1.0))), ("compile_density", False)),
        # C3PO in the maze's units (docs/c3po.md, "The maze"): the reward minus the length of the shortest
        # path around the walls (c3po.geodesic; the straight -d^2 leads every goal behind a wall to the
        # wall's near face), scaled by 0.1 with a discount of 0.9 (the most progress behind the walls of the
        # scales and discounts measured), tolerances of 20, 10 and 5 units (squared), episodes long enough
        # to cross two rooms (about 350 units at up to 1.4 a step), more episodes per env step (128 envs)
        # and a shorter success window, an eps that anneals once half the episodes succeed (a goal behind a
        # wall is far harder than one in the start room), and an entropy weight starting at 0.1 (at 1 the
        # entropy bonus drowns the rewards near the goal); 3840 + 128 goals leave room for the copies that
        # resampling leaves in the 4096 states of the default run. Three layers of 128 and 2 updates a
        # vectorised step: learning here is limited by env steps more than by updates (8 updates a step
        # are level with 4 by 2.5M env steps), so a 20-minute budget on one core goes further in cheaper
        # updates (7M env steps against 2.5M for 2 x 256 at 4: goals reached in all three rooms), and bf16
        # products (1.09-1.15x the iteration on a CPU with AVX512-BF16: docs/c3po.md, "bf16 updates on the CPU").
        c3po=(("num_envs", 128), ("episode_length", 500), ("reward_distance", "path"), ("reward_scale", 0.1),
              ("gamma", 0.9), ("hidden", (128, 128, 128)), ("updates_per_step", 2.0), ("precision", "bf16"),
              ("initial_eps", 400.0), ("eps_threshold", 0.5), ("eps_multiplier", 0.95), ("success_window", 256.0),
              ("eval_eps", (400.0, 100.0, 25.0)), ("num_train_goals", 3840), ("num_eval_goals", 128),
              ("init_alpha", 0.1))),
    "hopper": EnvSpec(
        **_BODY, planar=True, grid=((-20.0, 20.0, -20.0, 20.0), 0.25), camera=(3.0, -10.0),
        gym_reward=GymReward(1.0, 1e-3, healthy_reward=1.0, healthy_z=(0.7, math.inf), healthy_angle=(-0.2, 0.2),
                             healthy_state_range=(-100.0, 100.0))),
    "walker2d": EnvSpec(
        **_BODY, planar=True, grid=((-20.0, 20.0, -20.0, 20.0), 0.25), camera=(3.5, -10.0),
        gym_reward=GymReward(1.0, 1e-3, healthy_reward=1.0, healthy_z=(0.8, 2.0), healthy_angle=(-1.0, 1.0))),
    "halfcheetah": EnvSpec(
        **_BODY, planar=True, grid=((-40.0, 40.0, -40.0, 40.0), 0.5), camera=(4.0, -10.0),
        gym_reward=GymReward(1.0, 0.1)),
    "ant": EnvSpec(
        **_BODY, planar=False, grid=((-40.0, 40.0, -40.0, 40.0), 0.5), camera=(6.0, -35.0),
        gym_reward=GymReward(1.0, 0.5, healthy_reward=1.0, healthy_z=(0.2, 1.0), z_index=2, finite_state=True,
                             inclusive=True, excluded_positions=2)),
    "humanoid": EnvSpec(
        **_BODY, planar=False, grid=((-20.0, 20.0, -20.0, 20.0), 0.25), camera=(5.0, -15.0),
        explorer=(("num_states", 2**15), ("branching", 64), ("step_chunk", 2**17)), min_torso_height=0.8,
        gym_reward=GymReward(1.25, 0.1, healthy_reward=5.0, healthy_z=(1.0, 2.0), z_index=2, excluded_positions=2,
                             x_from_com=True)),
}


def spec(name: str) -> EnvSpec:
    """``SPECS[name]``; an unknown name is a ValueError naming the valid ones."""
    if name not in SPECS:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(SPECS)}")
    return SPECS[name]


__all__ = ["EnvSpec", "Extent", "GymReward", "SPECS", "spec"]
