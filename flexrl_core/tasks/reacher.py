"""The flexible Reacher (thesis §5 Fig. 6, Appendix A Tables 1 and 3, eq. 13).

A planar two-link arm in the horizontal plane (hinges about z, so gravity has no effect):
inner link 0.16 m, outer link 0.08 m, 0.1 kg each (Table 1). Each episode the target is
placed at a radius drawn from U[0.08, 0.24] m (the annulus the two-link arm can reach) and an
angle from U[0, 2π) (Table 1); the shoulder angle is drawn from U[-π, π) and the wrist angle
uniformly within its limits (dm_control's ``randomize_limited_and_rotational_joints``),
velocities start at zero. The reward is eq. 13, R = 1 − dist/0.16 for dist ≤ 0.16 and 0
otherwise, with dist the distance from the tip of the outermost link *of the current stage*
to the target (Fig. 6 caption); its single component is ``tip``.

The MDP itself is flexible (Fig. 6): while ``outer/torque`` is not controlled (stage 0 of
Table 3) the arm has only the inner link — a separate MJCF without the outer body, its
joint or its motor — and the outer link's four observation entries are 0; once the outer
torque is controlled the arm has both links. Normal DDPG (one stage controlling
everything) therefore runs the two-link arm. Observations always have the 8 entries of
Table 3: per link its joint angle (the shoulder wrapped to [-π, π), the wrist relative to
the inner link), the x and y offset from that link's tip to the target (target − tip, as
dm_control's ``to_target``) and its joint velocity. The offsets are in units of eq. 13's
reward radius (0.16 m), see below.

Choices the thesis leaves open:

* Timing as dm_control's reacher: one 0.02 s Euler step per control step, 20 s episodes
  (1000 steps). The thesis's snapshots "every 10 timesteps" fit this; it names no other.
* Motors: actions in [-1, 1] scaled by a gear. dm_control's reacher (links 0.12/0.1 m,
  ~0.04 kg) has gear 0.05 N·m and joint damping 0.01 N·m·s/rad. Table 1's arm is about 3.2
  times heavier about the shoulder, so the shoulder gear *and* damping are scaled by that
  factor (0.16 N·m, 0.032): the fully stretched arm then has dm_control's peak angular
  acceleration (~33 rad/s²), top speed (5 rad/s) and velocity time constant (~0.15 s). The
  outer link's inertia about the wrist is close to dm_control's hand's, so the wrist keeps
  dm_control's 0.05 N·m and 0.01. The wrist is limited to ±160° as in dm_control.
* Observation scaling (issue 10): Table 3 names the entries but not their units. In metres
  the offsets are small (mean |dx|, |dy| ≈ 0.13 against ≈ 1.5 for the angles and up to
  5 rad/s for the velocities), so the networks barely see where the target is. They are
  given in units of eq. 13's reward radius, 0.16 m (mean ≈ 0.8, at most 3): distance 1 is
  where the reward reaches 0. Measured (normal DDPG, 3 seeds, 25 episodes of 200 steps,
  lr 1e-3, ``actor_preact_penalty`` 0.01, ``benchmarks/reacher_learning.py``, the metre
  run with ``Reacher._DISTANCE_UNIT = 1``): evaluation return 86 ± 4 (mean ± std over
  seeds) against 53 ± 8 in metres; the zero-action policy scores 14 ± 32 (50 starts).
* Why DDPG did not learn before (issue 10) was the agent, not this task, twice over.
  First the actor's tanh saturated, here (94-98 % of actions at ±1 within 1 000-5 000
  updates, pre-tanh |z| ≈ 15-38) as on dm_control's own reacher-easy (``dmc_reacher.py``:
  99-100 %, |z| ≈ 115-210), so the arm spun at full torque; ``actor_preact_penalty``
  (every task) keeps the actor out of saturation. Then normal DDPG's critic, learning
  beside its actor at Table 4's 1e-4, overestimated (at γ = 0.99, after 10 000 updates:
  Q(s, π(s)) 56-64 against Monte-Carlo returns of 16-17, correlation -0.23..0.11; with the
  actor frozen the same critic tracked the returns, correlation 0.78-0.80), and the policy
  fell to the zero-action level. γ is not in Table 4; the Reacher presets use 0.95
  (a 20-step, 0.4 s horizon, about one reach): correlation 0.32-0.56 and 60-89 against
  the zero-action 35 in the same 40 episodes (``benchmarks/reacher_critic.py``,
  ``docs/reproduction/reacher-critic-isolation.json``).
* Gear, damping and the time step stay as they were. A 0.08 s control step (4 MuJoCo
  steps per action) was measured and not taken: at γ = 0.99 the critic overestimated
  more (Q 66-100 against 9-14), at 0.95 it scored higher (40-113) but one seed of three
  lost its critic's correlation (-0.14). Episode length: 1000 steps (20 s) stay the task's
  default; the quick presets and the medium fig8 study use 250 (5 s: a reach takes ~1 s).
* The target is a small body on two slide joints (no forces act on them, so it stays
  put): its position is part of ``qpos``, and a recorded rollout replays with the target
  in place from ``qpos`` alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np

from flexrl_core.tasks.base import StepResult, TaskSpec, register
from flexrl_core.tasks.mujoco import MujocoBatch, MujocoTask, flatten_mjcf

_SPEC = TaskSpec(
    name="reacher",
    description="Flexible Reacher: one link in stage 0, two in stage 1 (thesis §5, Fig. 6)",
    observation_names=(
        "inner/angle",
        "inner/tip_dx",
        "inner/tip_dy",
        "inner/ang_vel",
        "outer/angle",
        "outer/tip_dx",
        "outer/tip_dy",
        "outer/ang_vel",
    ),
    action_names=("inner/torque", "outer/torque"),
    action_low=(-1.0, -1.0),
    action_high=(1.0, 1.0),
    reward_components=("tip",),
    episode_steps=1000,  # dm_control reacher: 20 s at a 0.02 s control step
    control_timestep=0.02,
    # |target − tip| ≤ 0.24 + 0.24 m = 3 reward radii (the offsets' unit, see below);
    # angles wrapped (shoulder) or limited to ±160° (wrist)
    observation_low=(-np.pi, -3.0, -3.0, -np.inf, -np.pi, -3.0, -3.0, -np.inf),
    observation_high=(np.pi, 3.0, 3.0, np.inf, np.pi, 3.0, 3.0, np.inf),
    units={
        **{f"{link}/angle": "rad" for link in ("inner", "outer")},
        # in units of eq. 13's reward radius (issue 10, see the module docstring)
        # the unit is the scale, not a value: tip_dx 1.5 is 1.5 x 0.16 m (issue 41 §17)
        **{f"{link}/tip_{d}": "× 0.16 m" for link in ("inner", "outer") for d in ("dx", "dy")},
        **{f"{link}/ang_vel": "rad/s" for link in ("inner", "outer")},
        **{f"{link}/torque": "normalised" for link in ("inner", "outer")},  # × the gear
    },
)

_MJCF = """
<mujoco model="flexible reacher, {n_links} link(s)">
  <include file="./common/skybox.xml"/>
  <include file="./common/visual.xml"/>
  <include file="./common/materials.xml"/>
  <compiler angle="radian"/>
  <option timestep="{timestep}">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 0 1"/>
    <geom type="capsule" size="{radius}" material="self"/>
    <site type="sphere" size="{radius}" material="effector"/>
    <motor ctrlrange="-1 1" ctrllimited="true"/>
  </default>
  <worldbody>
    <light name="light" pos="0 0 1"/>
    <camera name="fixed" pos="0 0 .75"/>
    <geom name="ground" type="plane" size=".3 .3 .1" material="grid"/>
    <geom name="base" type="cylinder" fromto="0 0 0 0 0 .02" size=".011" material="decoration"/>
    <body name="inner" pos="0 0 .01">
      <joint name="shoulder" damping="{inner_damping}"/>
      <geom name="inner" fromto="0 0 0 {inner_length} 0 0" mass="{inner_mass}"/>
      <site name="inner/tip" pos="{inner_length} 0 0"/>{outer_link}
    </body>
    <body name="target" pos="0 0 .01">
      <joint name="target_x" type="slide" axis="1 0 0"/>
      <joint name="target_y" type="slide" axis="0 1 0"/>
      <geom name="target" type="sphere" size=".015" material="target" mass=".01"/>
      <!-- where the reward (eq. 13) is non-zero -->
      <site name="target/zone" type="cylinder" size="{reward_radius} .0005" rgba=".6 .3 .3 .15"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="inner/torque" joint="shoulder" gear="{inner_gear}"/>{outer_motor}
  </actuator>
</mujoco>
"""

_MJCF_OUTER_LINK = """
      <body name="outer" pos="{inner_length} 0 0">
        <joint name="wrist" limited="true" range="-{wrist_limit} {wrist_limit}"
               damping="{outer_damping}"/>
        <geom name="outer" fromto="0 0 0 {outer_length} 0 0" mass="{outer_mass}"/>
        <site name="outer/tip" pos="{outer_length} 0 0"/>
      </body>"""

_MJCF_OUTER_MOTOR = """
    <motor name="outer/torque" joint="wrist" gear="{outer_gear}"/>"""


@register("reacher", _SPEC)
class Reacher(MujocoTask):
    """The flexible Reacher: one link until ``outer/torque`` is controlled, then two."""

    spec = _SPEC

    _INNER_LENGTH = 0.16  # m, Table 1
    _OUTER_LENGTH = 0.08  # m, Table 1
    _INNER_MASS = 0.1  # kg, Table 1
    _OUTER_MASS = 0.1  # kg, Table 1
    _TARGET_RADIUS = (0.08, 0.24)  # m, Table 1
    _TARGET_ANGLE = (0.0, 2 * np.pi)  # rad, Table 1
    _REWARD_RADIUS = 0.16  # m, eq. 13: reward falls linearly to 0 at this distance
    _LINK_RADIUS = 0.01  # m, capsule thickness as dm_control's reacher
    _WRIST_LIMIT = np.deg2rad(160.0)  # as dm_control's reacher
    _INNER_GEAR = 0.16  # N·m per unit action: dm_control's 0.05 × the inertia ratio (docstring)
    _OUTER_GEAR = 0.05  # N·m per unit action: dm_control's
    _INNER_DAMPING = 0.032  # N·m·s/rad: dm_control's 0.01 × the same ratio
    _OUTER_DAMPING = 0.01  # N·m·s/rad: dm_control's
    _TIMESTEP = 0.02  # s, dm_control's reacher
    # Observation scaling (open in the thesis; see the module docstring): the tip-to-target
    # offsets are given in units of eq. 13's reward radius, the velocities in rad/s.
    _DISTANCE_UNIT = 0.16  # m
    _OUTER_TORQUE = "outer/torque"  # the action whose control adds the outer link (Fig. 6)

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        super().__init__(num_instances, spec)
        self._build(n_links=2)  # normal DDPG: everything controlled, both links

    # -- the flexible MDP ---------------------------------------------------------------
    def _build(self, n_links: int) -> None:
        self.n_links = n_links
        self._physics = MujocoBatch(self.stage_xml(n_links), self.num_instances)
        m = self._physics.model
        arm = [m.joint(j) for j in ("shoulder", "wrist")[:n_links]]
        self._arm_qpos = np.array([j.qposadr[0] for j in arm])  # (L,) into qpos
        self._arm_dofs = np.array([j.dofadr[0] for j in arm])  # (L,) into qvel
        self._target = m.joint("target_x").qposadr[0]  # target_y follows it
        self._needs_reset = True

    def set_stage(self, stage: int, state_mask: np.ndarray, action_mask: np.ndarray) -> None:
        """One link while ``outer/torque`` is masked out (thesis Fig. 6 left), else two.

        Changing the number of links rebuilds the physics: call ``reset`` next.
        """
        outer = self.spec.action_names.index(self._OUTER_TORQUE)
        n_links = 2 if action_mask[outer] else 1
        if n_links != self.n_links:
            self._build(n_links)

    @classmethod
    @cache
    def stage_xml(cls, n_links: int) -> str:
        """Self-contained MJCF of the arm with ``n_links`` (1 or 2) links."""
        if n_links not in (1, 2):
            raise ValueError(f"reacher: n_links must be 1 or 2, got {n_links}")
        values = {
            "n_links": n_links,
            "timestep": cls._TIMESTEP,
            "radius": cls._LINK_RADIUS,
            "inner_length": cls._INNER_LENGTH,
            "inner_mass": cls._INNER_MASS,
            "inner_damping": cls._INNER_DAMPING,
            "inner_gear": cls._INNER_GEAR,
            "outer_length": cls._OUTER_LENGTH,
            "outer_mass": cls._OUTER_MASS,
            "outer_damping": cls._OUTER_DAMPING,
            "outer_gear": cls._OUTER_GEAR,
            "wrist_limit": repr(float(cls._WRIST_LIMIT)),
            "reward_radius": cls._REWARD_RADIUS,
        }
        two = n_links == 2
        values["outer_link"] = _MJCF_OUTER_LINK.format(**values) if two else ""
        values["outer_motor"] = _MJCF_OUTER_MOTOR.format(**values) if two else ""
        return _flatten_with_dm_control_assets(_MJCF.format(**values))

    # -- named accessors, (N, ...) ------------------------------------------------------
    def target_position(self) -> np.ndarray:
        """(N, 2) target x, y in the arm's plane."""
        return self._physics.qpos[:, self._target : self._target + 2]

    def joint_angles(self) -> np.ndarray:
        """(N, n_links) shoulder (absolute) and wrist (relative to the inner link) angles."""
        return self._physics.qpos[:, self._arm_qpos]

    def joint_velocities(self) -> np.ndarray:
        """(N, n_links) shoulder and wrist angular velocities."""
        return self._physics.qvel[:, self._arm_dofs]

    def tip_positions(self) -> np.ndarray:
        """(N, n_links, 2) tip of each link, by planar forward kinematics of the MJCF."""
        absolute = np.cumsum(self.joint_angles(), axis=1)  # (N, L) link angles in the world
        lengths = np.array([self._INNER_LENGTH, self._OUTER_LENGTH][: self.n_links])
        segments = lengths[:, None] * np.stack([np.cos(absolute), np.sin(absolute)], axis=2)
        return np.cumsum(segments, axis=1)

    def tip_to_target(self) -> np.ndarray:
        """(N, n_links, 2) target − tip of each link."""
        return self.target_position()[:, None, :] - self.tip_positions()

    # -- the MDP ------------------------------------------------------------------------
    def observation(self) -> np.ndarray:
        """(N, 8) in Table 3's order; the outer link's entries are 0 while it is absent."""
        obs = np.zeros((self.num_instances, 2, 4))  # (N, link, [angle, dx, dy, ang_vel])
        L = self.n_links
        angles = self.joint_angles()
        angles[:, 0] = (angles[:, 0] + np.pi) % (2 * np.pi) - np.pi  # shoulder in [-π, π)
        obs[:, :L, 0] = angles
        obs[:, :L, 1:3] = self.tip_to_target() / self._DISTANCE_UNIT
        obs[:, :L, 3] = self.joint_velocities()
        return obs.reshape(self.num_instances, 8)

    def reward(self) -> np.ndarray:
        """(N,) eq. 13 on the distance from the outermost link's tip to the target."""
        dist = np.linalg.norm(self.tip_to_target()[:, -1], axis=1)
        return np.maximum(0.0, 1.0 - dist / self._REWARD_RADIUS)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Put every instance in the given state, (N, nq) and (N, nv); returns observations."""
        for i in range(self.num_instances):
            self._physics.set_state(i, qpos[i], qvel[i])
        self._needs_reset = False
        return self.observation()

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        m = self._physics.model
        qpos, qvel = np.zeros((self.num_instances, m.nq)), np.zeros((self.num_instances, m.nv))
        for i, rng in enumerate(rngs):
            # the same four draws in either stage, so one seed gives one target and one
            # shoulder angle whatever the number of links
            shoulder = rng.uniform(-np.pi, np.pi)
            wrist = rng.uniform(-self._WRIST_LIMIT, self._WRIST_LIMIT)
            radius = rng.uniform(*self._TARGET_RADIUS)
            angle = rng.uniform(*self._TARGET_ANGLE)
            qpos[i, self._arm_qpos] = (shoulder, wrist)[: self.n_links]
            qpos[i, self._target : self._target + 2] = (
                radius * np.cos(angle),
                radius * np.sin(angle),
            )
        return self.set_state(qpos, qvel)

    def step(self, actions: np.ndarray) -> StepResult:
        if self._needs_reset:
            raise RuntimeError("reacher: reset() is needed after construction or a stage change")
        ctrl = np.clip(actions[:, : self.n_links], -1.0, 1.0)  # stage 0 has only the shoulder
        self._physics.step(ctrl)
        reward = self.reward()
        return StepResult(self.observation(), reward, reward[:, None].copy())


def _flatten_with_dm_control_assets(xml: str) -> str:
    # dm_control's common skybox, visual and materials, so the arm looks like the suite's;
    # imported lazily for the reason given in cartpole._dm_control_cartpole.
    from dm_control.suite import common

    return flatten_mjcf(xml, common.ASSETS)
