"""Helmer et al.'s planar quadcopter (the thesis's starting point: its summary, Part I §1,
ch. 10), in an MJCF of flexrl's own.

The thesis cites Helmer et al. (2018), whose flexible heuristic dynamic programming learned
a 2D quadcopter in fewer iterations than the normal set-up (stage 0: altitude and its rate,
the altitude action; stage 1: adds pitch, its rate and the pitch action), but never runs
flexible DDPG on it. This file is that task.

**Body.** A rigid body on two slide joints (world x, world z) and a hinge about y (pitch),
under gravity, so ``qpos = (x, z, θ)`` and the mass matrix is ``diag(m, m, I_yy)``. Mass,
inertia, arm and thrust limit are those of the Crazyflie 2.0 nano quadrotor (J. Förster,
*System Identification of the Crazyflie 2.0 Nano Quadrocopter*, ETH Zürich 2015:
m = 0.027 kg, I_xx = I_yy = 1.4e-5 kg·m², arm 0.0397 m; thrust-to-weight 2.25 as the
planar Crazyflie of safe-control-gym): the planar model's two rotors stand for the
quadrotor's front and back pairs, each at ±arm along the body's x axis, each pushing along
the body's z axis with 0 to 2.25·m·g/2 N. Contacts are off: the floor is drawn, never hit,
since the crash bound ends an episode first.

**Actions are mixed, as Helmer's:** ``altitude/thrust`` (collective thrust T, normalised:
-1 → 0 N, 0 → hover m·g, 1 → 2·m·g) and ``pitch/moment`` (normalised: ±1 → ±M_max =
arm·m·g/4). The rotor thrusts are f_back = T/2 + M/(2·arm) and f_front = T/2 − M/(2·arm),
clipped to the rotors' range (so the mix saturates only at extreme commands). Why mixed:
with the two rotor thrusts as actions the altitude stage would need both of them and a
zero difference between them, so no action could stay closed in stage 0; mixed, the
altitude stage controls exactly one action and a zero moment keeps the pitch where it is.

**Entries** are grouped by sub-task: ``altitude/z`` (height above the target, m),
``altitude/z_dot``, ``pitch/theta`` (rad; one angle, not cos/sin: the crash bound keeps
|θ| < π/2, so it never wraps and a critic sees a smooth, signed quantity),
``pitch/theta_dot``, ``horizontal/x`` (m from the target) and ``horizontal/x_dot``.

**Reward.** Helmer's negative quadratic error to the target state, bounded per step and
shifted by that bound so that every step's reward lies in [0, 1] (returns then compare
across episode lengths, and a crash, which ends the reward stream, costs rather than
pays): for each sub-task g, r_g = w_g · (1 − min(1, e_g)) with e_g = Σ (error/scale)² over
its entries, scales ``_ERROR_SCALE``; weights altitude 0.5, pitch 0.25, horizontal 0.25.
The three terms are the reward components ``altitude``, ``pitch``, ``horizontal``.

**Stages.** While a curriculum has not opened ``pitch/moment``, the pitch is held level
(``set_stage``): Helmer's stage 0 is the altitude sub-task alone.

**Ending.** Starts are drawn around the target (``_START``). Leaving the crash bound
(|z| > 1.4 m, |x| > 2 m or |θ| > π/2) ends the episode as a *true terminal*: the learner
must not bootstrap through it (``Task.terminated``). An ended instance is absorbing until
the next reset: it is not stepped, its observation stays the crash state and its reward
is 0, so the batched trainer keeps its lockstep while that instance contributes nothing.
The time limit (5 s, 250 control steps of 0.02 s, four 0.005 s RK4 physics steps each) is a
truncation as in every other task.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from flexrl_core.tasks.base import StepResult, TaskSpec, register
from flexrl_core.tasks.mujoco import MujocoBatch, MujocoTask

MASS = 0.027  # kg, Crazyflie 2.0 (Förster 2015)
INERTIA_YY = 1.4e-5  # kg·m², Crazyflie 2.0 (Förster 2015)
ARM = 0.0397  # m, centre to rotor (Förster 2015)
GRAVITY = 9.81  # m/s²
ROTOR_MAX = 2.25 * MASS * GRAVITY / 2  # N per planar rotor (thrust-to-weight 2.25)
THRUST_MAX = 2.0 * MASS * GRAVITY  # N, collective thrust at altitude/thrust = 1
MOMENT_MAX = ARM * MASS * GRAVITY / 4  # N·m at pitch/moment = ±1
TARGET_Z = 1.5  # m above the floor

_XML = f"""
<mujoco model="quadcopter2d">
  <compiler angle="radian"/>
  <option timestep="0.005" integrator="RK4" gravity="0 0 {-GRAVITY}">
    <flag contact="disable"/>
  </option>
  <visual><global offwidth="640" offheight="480"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3" rgb2=".2 .3 .4"
             width="300" height="300" mark="edge" markrgb=".2 .3 .4"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance=".2"/>
    <material name="frame" rgba=".3 .3 .35 1"/>
    <material name="rotor" rgba=".9 .5 .1 .8"/>
    <material name="target" rgba=".2 .8 .2 .4"/>
  </asset>
  <worldbody>
    <light name="light" pos="0 0 6"/>
    <camera name="fixed" pos="0 -4 {TARGET_Z}" xyaxes="1 0 0 0 0 1"/>
    <geom name="floor" type="plane" size="3 1 .1" material="grid"/>
    <site name="target" type="sphere" pos="0 0 {TARGET_Z}" size=".03" material="target"/>
    <body name="quad" pos="0 0 {TARGET_Z}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="{MASS}" diaginertia="{INERTIA_YY} {INERTIA_YY} 2.17e-5"/>
      <!-- drawn at 3x its size, to show beside the viewer's surfaces: the geoms have no
           mass and no contacts, so the physics is the inertial's and the sites' alone -->
      <geom name="frame" type="box" size="{3 * ARM} .036 .018" material="frame" mass="0"/>
      <geom name="rotor_back" type="cylinder" pos="{-3 * ARM} 0 .03" size=".066 .009"
            material="rotor" mass="0"/>
      <geom name="rotor_front" type="cylinder" pos="{3 * ARM} 0 .03" size=".066 .009"
            material="rotor" mass="0"/>
      <site name="back" pos="{-ARM} 0 0"/>
      <site name="front" pos="{ARM} 0 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="back" site="back" gear="0 0 1 0 0 0" ctrlrange="0 {ROTOR_MAX}"
           ctrllimited="true"/>
    <motor name="front" site="front" gear="0 0 1 0 0 0" ctrlrange="0 {ROTOR_MAX}"
           ctrllimited="true"/>
  </actuator>
</mujoco>
"""

_OBSERVATIONS = (
    "altitude/z",
    "altitude/z_dot",
    "pitch/theta",
    "pitch/theta_dot",
    "horizontal/x",
    "horizontal/x_dot",
)
_SUBTASKS = ("altitude", "pitch", "horizontal")

_SPEC = TaskSpec(
    name="quadcopter2d",
    description="Helmer et al.'s planar quadcopter (Crazyflie 2.0 sizes): hover at the "
    "target; altitude, pitch and horizontal sub-tasks, mixed thrust and moment actions, "
    "a crash ends the episode",
    observation_names=_OBSERVATIONS,
    action_names=("altitude/thrust", "pitch/moment"),
    action_low=(-1.0, -1.0),
    action_high=(1.0, 1.0),
    reward_components=_SUBTASKS,
    episode_steps=250,  # 5 s at 50 Hz
    control_timestep=0.02,
    # no declared observation bounds: the crash bound (|z| 1.4 m, |θ| π/2, |x| 2 m) is where
    # an episode ends, and the crash state itself lies a step beyond it
    # the reward's three terms by their entries: what the coupling index groups by (pitch
    # action on altitude states and back). The sub-tasks are coupled, not independent: the
    # horizontal one owns no action (x moves only by pitching), so decentralized DDPG,
    # one learner per sub-task, does not apply and is refused (config.py)
    subtasks={"altitude": ("altitude/*",), "pitch": ("pitch/*",), "horizontal": ("horizontal/*",)},
    units={
        "altitude/z": "m",
        "altitude/z_dot": "m/s",
        "pitch/theta": "rad",
        "pitch/theta_dot": "rad/s",
        "horizontal/x": "m",
        "horizontal/x_dot": "m/s",
        "altitude/thrust": "normalised",
        "pitch/moment": "normalised",
    },
)


@register("quadcopter2d", _SPEC)
class Quadcopter2D(MujocoTask):
    """A planar quadrotor hovering at (x, z) = (0, 1.5 m), θ = 0."""

    spec = _SPEC

    # crash bound on (z − target, θ, x), as |value| > bound
    _CRASH: ClassVar[dict[str, float]] = {"z": 1.4, "theta": np.pi / 2, "x": 2.0}
    # start: every entry uniform within ± this, around the target (still, level, centred)
    _START: ClassVar[dict[str, float]] = {
        "z": 0.5,
        "z_dot": 0.5,
        "theta": 0.1,
        "theta_dot": 0.1,
        "x": 0.5,
        "x_dot": 0.1,
    }
    # error scales of the reward: e_g = Σ (entry / scale)²; 1 is where a term reaches 0
    _ERROR_SCALE: ClassVar[dict[str, float]] = {
        "z": 1.0,
        "z_dot": 2.0,
        "theta": np.pi / 4,
        "theta_dot": 4.0,
        "x": 1.5,
        "x_dot": 2.0,
    }
    _WEIGHTS = np.array([0.5, 0.25, 0.25])  # altitude, pitch, horizontal; sum 1
    _SUBSTEPS = 4  # 0.005 s physics steps per 0.02 s control step

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        super().__init__(num_instances, spec)
        self._physics = MujocoBatch(_XML, num_instances, n_substeps=self._SUBSTEPS)
        self._ended = np.zeros(num_instances, dtype=bool)  # (N,) crashed this episode
        self._rotors = np.zeros((num_instances, 2))  # (N, 2) back, front thrust [N]
        self._level = False  # pitch held level (stage 0 of a curriculum): set_stage

    # -- named accessors, (N,) ------------------------------------------------------------
    def horizontal_position(self) -> np.ndarray:
        return self._physics.qpos[:, 0]

    def altitude(self) -> np.ndarray:
        """Height above the target, m."""
        return self._physics.qpos[:, 1]

    def pitch(self) -> np.ndarray:
        return self._physics.qpos[:, 2]

    def velocities(self) -> np.ndarray:
        """(N, 3): ẋ, ż, θ̇."""
        return self._physics.qvel

    @staticmethod
    def rotor_thrusts(actions: np.ndarray) -> np.ndarray:
        """Normalised (thrust, moment) (N, 2) -> rotor thrusts (back, front) in N, (N, 2)."""
        a = np.clip(actions, -1.0, 1.0)
        thrust = (a[:, 0] + 1.0) * (THRUST_MAX / 2)  # -1 -> 0, 0 -> m·g, 1 -> 2·m·g
        moment = a[:, 1] * MOMENT_MAX
        half = moment / (2 * ARM)
        rotors = np.stack([thrust / 2 + half, thrust / 2 - half], axis=1)
        return np.clip(rotors, 0.0, ROTOR_MAX)

    # -- the MDP --------------------------------------------------------------------------
    def observation(self) -> np.ndarray:
        """(N, 6) in the spec's order."""
        q, v = self._physics.qpos, self._physics.qvel
        return np.stack([q[:, 1], v[:, 1], q[:, 2], v[:, 2], q[:, 0], v[:, 0]], axis=1)

    def subtask_rewards(self) -> np.ndarray:
        """(N, 3): each sub-task's bounded quadratic term, weighted (sums to the reward)."""
        s, sc = self.observation(), self._ERROR_SCALE
        errors = np.stack(
            [
                (s[:, 0] / sc["z"]) ** 2 + (s[:, 1] / sc["z_dot"]) ** 2,
                (s[:, 2] / sc["theta"]) ** 2 + (s[:, 3] / sc["theta_dot"]) ** 2,
                (s[:, 4] / sc["x"]) ** 2 + (s[:, 5] / sc["x_dot"]) ** 2,
            ],
            axis=1,
        )
        return self._WEIGHTS * (1.0 - np.minimum(1.0, errors))

    def crashed(self) -> np.ndarray:
        """(N,) outside the crash bound now."""
        c = self._CRASH
        return (
            (np.abs(self.altitude()) > c["z"])
            | (np.abs(self.pitch()) > c["theta"])
            | (np.abs(self.horizontal_position()) > c["x"])
        )

    def terminated(self) -> np.ndarray:
        return self._ended.copy()

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Put every instance in the given state, (N, 3) each; returns observations."""
        for i in range(self.num_instances):
            self._physics.set_state(i, qpos[i], qvel[i])
        self._ended[:] = self.crashed()
        self._rotors[:] = 0.0
        return self.observation()

    def set_stage(self, stage: int, state_mask: np.ndarray, action_mask: np.ndarray) -> None:
        """While ``pitch/moment`` is not controlled, the pitch is held level: starts have
        θ = θ̇ = 0, and with no moment the symmetric rotors keep it exactly there. This is
        Helmer et al.'s stage 0 (the altitude sub-task alone) and the analogue of the
        Reacher's one-link stage (thesis Fig. 6): an unobserved, uncontrolled pitch drawn
        around level would tilt the thrust and crash sideways within about 2 s, a task no
        altitude policy can learn. Takes effect at the next ``reset``."""
        self._level = not bool(action_mask[self.spec.action_names.index("pitch/moment")])

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        n, st = self.num_instances, self._START
        qpos, qvel = np.zeros((n, 3)), np.zeros((n, 3))
        for i, rng in enumerate(rngs):
            z, z_dot, theta, theta_dot, x, x_dot = rng.uniform(-1.0, 1.0, size=6) * np.array(
                [st["z"], st["z_dot"], st["theta"], st["theta_dot"], st["x"], st["x_dot"]]
            )
            if self._level:  # the same draws, so a seed's altitude start is the same
                theta = theta_dot = 0.0
            qpos[i] = (x, z, theta)
            qvel[i] = (x_dot, z_dot, theta_dot)
        return self.set_state(qpos, qvel)

    def step(self, actions: np.ndarray) -> StepResult:
        alive = ~self._ended
        self._rotors[alive] = self.rotor_thrusts(actions[alive])
        self._physics.step(self._rotors, only=alive)  # an ended instance is absorbing
        parts = self.subtask_rewards()
        parts[~alive] = 0.0  # no reward after the crash
        self._ended |= self.crashed()
        return StepResult(self.observation(), parts.sum(axis=1), parts)
