"""The thesis's hand-made inverted pendulum (Examples 2.4 and 2.6, Table 2-2).

Equations of motion (eq. 2-35, 2-36) with θ = 0 upright and ±π hanging down:

    dθ/dt = ω,    dω/dt = sin(θ)·g/l + u/(m l²) − c ω/(m l²)

with m = 1 kg, g = 9.8 m/s², l = 1 m, c = 0.1, u ∈ [−5, 5] N·m, integrated with RK4 at
dt = 0.05 s (thesis Example 2.4). The torque is too weak to lift the pendulum directly
(mgl = 9.8 > 5): the agent has to pump energy in, swing up and balance.

The thesis gives no reward for this example; we shape it like dm_control's cartpole
(``upright * (1 + small_velocity) / 2``): ``upright = (1 + cos θ)/2`` and
``small_velocity = exp(−(ω / 4)²)``, so the reward is in [0, 1], 1 only when balanced at
rest upright, and a policy that merely keeps the pendulum spinning earns about 0.3 per
step: a balancing policy is clearly separated from a spinning one.

Start states: θ ~ U(−π, π), ω ~ U(−1, 1) rad/s, as in Gymnasium's Pendulum. This departs
from the thesis, whose evaluation starts at rest hanging down: from rest, DDPG with
Table 4's exploration often settles in the local optimum of a constant saturated torque
(about 20 per episode here), while random starts show it upright states from the first
episode. No MuJoCo: the stepping is
vectorised numpy over all instances.

Two registered forms of the same plant:

- ``pendulum``: observations (cos θ, sin θ, ω), continuous across the bottom, evaluated
  from random starts like training;
- ``pendulum_theta``: the thesis's state (θ, ω) itself (Example 2.4: "the states ... are
  the angle θ and the angular speed ω", θ in [−π, π), −π at the bottom), trained from
  random starts and evaluated as Figs. 2-18, 2-21 and 2-24 are: from the rest position
  hanging down (``start="rest"``, the spec's ``evaluation_kwargs``). Chapter 2's presets
  (DQN, DDPG of Table A-6) use this one, so their surfaces are over (θ, θ̇) as in
  Figs. 2-16..2-23.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from flexrl_core.tasks.base import StepResult, Task, TaskSpec, register

_DRAWING = """
<mujoco model="pendulum (drawing)">
  <!-- A drawing of the thesis's hand-made pendulum (Example 2.4), which has no MuJoCo
       model: l = 1 m, theta = 0 upright, a hinge about y so positive theta leans to +x. -->
  <visual><headlight ambient=".4 .4 .4" diffuse=".8 .8 .8" specular=".1 .1 .1"/></visual>
  <asset>
    <material name="self" rgba=".7 .5 .3 1"/>
    <material name="decoration" rgba=".3 .5 .7 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 .1" rgba=".2 .3 .4 1"/>
    <geom name="stand" type="cylinder" fromto="0 .06 0 0 .06 1.25" size=".025"
          material="decoration"/>
    <body name="pole" pos="0 0 1.25">
      <joint name="theta" type="hinge" axis="0 1 0"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 1" size=".025" material="self"/>
      <geom name="bob" type="sphere" pos="0 0 1" size=".07" material="self"/>
    </body>
  </worldbody>
</mujoco>
"""

_SPEC = TaskSpec(
    name="pendulum",
    description="Hand-made inverted pendulum swing-up (thesis Example 2.4/2.6), no MuJoCo",
    observation_names=("pole/cos", "pole/sin", "pole/ang_vel"),
    action_names=("pole/torque",),
    action_low=(-5.0,),
    action_high=(5.0,),
    reward_components=("upright",),
    episode_steps=200,  # 10 s at dt = 0.05
    control_timestep=0.05,
    observation_low=(-1.0, -1.0, -np.inf),
    observation_high=(1.0, 1.0, np.inf),
    uses_mujoco=False,
    units={"pole/cos": "", "pole/sin": "", "pole/ang_vel": "rad/s", "pole/torque": "N·m"},
    angles={"pole/angle": ("pole/cos", "pole/sin")},
    drawing_xml=_DRAWING,  # qpos = (θ,), the drawing's one hinge
)


_THETA_SPEC = TaskSpec(
    name="pendulum_theta",
    description="The pendulum in the thesis's (θ, θ̇) state, evaluated from rest (Examples 2.4-2.6)",
    observation_names=("pole/angle", "pole/ang_vel"),
    action_names=("pole/torque",),
    action_low=(-5.0,),
    action_high=(5.0,),
    reward_components=("upright",),
    episode_steps=200,  # 10 s at dt = 0.05 (Table A-4)
    control_timestep=0.05,
    observation_low=(-np.pi, -np.inf),
    observation_high=(np.pi, np.inf),
    uses_mujoco=False,
    units={"pole/angle": "rad", "pole/ang_vel": "rad/s", "pole/torque": "N·m"},
    drawing_xml=_DRAWING,
    evaluation_kwargs={"start": "rest"},
)


@register("pendulum", _SPEC, observe="cos_sin")
@register("pendulum_theta", _THETA_SPEC, observe="angle")
class Pendulum(Task):
    spec = _SPEC

    _MASS = 1.0
    _GRAVITY = 9.8
    _LENGTH = 1.0
    _FRICTION = 0.1
    _DT = 0.05
    _VELOCITY_SCALE = 4.0  # rad/s; see the module docstring for the reward

    def __init__(
        self,
        num_instances: int = 1,
        spec: TaskSpec | None = None,
        observe: Literal["cos_sin", "angle"] = "cos_sin",
        start: Literal["random", "rest"] = "random",
    ) -> None:
        super().__init__(num_instances, spec)
        if observe not in ("cos_sin", "angle") or start not in ("random", "rest"):
            raise ValueError(
                f"pendulum: observe must be 'cos_sin' or 'angle' (got {observe!r}), start "
                f"'random' or 'rest' (got {start!r})"
            )
        self.observe, self.start = observe, start
        self._state = np.zeros((num_instances, 2))  # (N, [θ, ω])

    def _derivative(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        theta, omega = state[:, 0], state[:, 1]
        ml2 = self._MASS * self._LENGTH**2
        domega = (
            np.sin(theta) * self._GRAVITY / self._LENGTH + u / ml2 - self._FRICTION * omega / ml2
        )
        return np.stack([omega, domega], axis=1)

    def _observation(self) -> np.ndarray:
        theta, omega = self._state[:, 0], self._state[:, 1]
        if self.observe == "angle":
            return self._state.copy()
        return np.stack([np.cos(theta), np.sin(theta), omega], axis=1)

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        for i, rng in enumerate(rngs):
            if self.start == "rest":  # hanging down, at rest (thesis Fig. 2-18 caption)
                self._state[i] = (-np.pi, 0.0)
            else:
                self._state[i] = (rng.uniform(-np.pi, np.pi), rng.uniform(-1.0, 1.0))
        return self._observation()

    def step(self, actions: np.ndarray) -> StepResult:
        u = np.clip(actions[:, 0], self.spec.action_low[0], self.spec.action_high[0])
        s, dt = self._state, self._DT
        k1 = self._derivative(s, u)
        k2 = self._derivative(s + 0.5 * dt * k1, u)
        k3 = self._derivative(s + 0.5 * dt * k2, u)
        k4 = self._derivative(s + dt * k3, u)
        s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        s[:, 0] = (s[:, 0] + np.pi) % (2 * np.pi) - np.pi  # keep θ in [−π, π)
        self._state = s
        upright = (1.0 + np.cos(s[:, 0])) / 2.0
        small_velocity = np.exp(-((s[:, 1] / self._VELOCITY_SCALE) ** 2))
        reward = upright * (1.0 + small_velocity) / 2.0
        return StepResult(self._observation(), reward, reward[:, None].copy())

    def qpos(self) -> np.ndarray:
        return self._state[:, :1].copy()
