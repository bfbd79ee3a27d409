"""Cartpole swing-up (thesis ch. 6) and TwoCartpoles (thesis §5 Fig. 5, ch. 7) on dm_control.

The physics is dm_control's own cartpole: its model XML (``suite.cartpole``), its swing-up
initialisation (``Balance(swing_up=True)``: cart at 0.01·N(0, 1), pole at π + 0.01·N(0, 1),
velocities 0.01·N(0, 1)), its 0.01 s RK4 step with one physics step per control step, and
its 10 s (1000 steps) episodes. The rewards are dm_control's, computed with its own
``rewards.tolerance``: the smooth swing-up reward, or ``swingup_sparse`` (1 when
|x| ≤ 0.25 and cos θ ≥ 0.995, thesis eq. 7-1).

``cartpole`` is the single system of thesis ch. 6 (Table 6-1 curriculum), its observation
in dm_control's order ``x, cos θ, sin θ, ẋ, θ̇``. ``two_cartpoles`` (and its sparse variant,
thesis eq. 7-2) are two independent copies in ONE MJCF, side by side along the rail
direction, so a viewer shows both in one scene; dm_control's model disables contacts, so
they cannot touch. Their observation is in the column order of thesis Table 2: the bounded
positions of cart 1, then of cart 2, then the velocities of cart 1, then of cart 2 — which
is also dm_control's ``[position, velocity]`` layout. Reward = 0.5·r1 + 0.5·r2 (thesis
Appendix A), components ``cart1`` = 0.5·r1, ``cart2`` = 0.5·r2.

Stepping calls ``mujoco.mj_step`` on one ``MjData`` per instance (no dm_control wrappers in
the hot loop); observations and rewards are vectorised numpy over instances, computed from
``qpos``/``qvel`` after the step — exactly what dm_control reads after its ``mj_step1``
(cos θ and sin θ are the pole's ``xmat`` entries zz and xz).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from functools import cache

import numpy as np
from dm_control.utils import rewards
from lxml import etree

from flexrl_core.tasks.base import StepResult, TaskSpec, register
from flexrl_core.tasks.mujoco import MujocoBatch, MujocoTask, flatten_mjcf


def _dm_control_cartpole() -> tuple[bytes, dict[str, bytes]]:
    # Imported here, not at the top: dm_control.suite imports every domain and a rendering
    # backend (about 0.3 s and a GLFW warning on headless machines); only building a
    # cartpole needs it.
    from dm_control.suite import cartpole

    return cartpole.get_model_and_assets()


def _shift_x(element: etree._Element, dx: float) -> None:
    pos = [float(v) for v in element.get("pos", "0 0 0").split()]
    pos[0] += dx
    element.set("pos", " ".join(f"{v:g}" for v in pos))


def _prefix_names(element: etree._Element, prefix: str) -> None:
    """Prefix the names of ``element``'s subtree and its references to them."""
    for node in element.iter():
        for attr in ("name", "joint", "target"):
            if node.get(attr) is not None:
                node.set(attr, prefix + node.get(attr))


@cache
def cartpoles_xml(num_carts: int) -> str:
    """Self-contained MJCF of ``num_carts`` dm_control cartpoles side by side.

    One cart is dm_control's model unchanged. Several are copies of its rails, cart (with
    pole) and motor, names prefixed ``cart1/``, ``cart2/``, ..., centred ``_LANE`` metres
    apart along x; floor and fixed camera are widened to show them all. Joint order, hence
    ``qpos``, is cart by cart: ``cart1/slider, cart1/hinge_1, cart2/slider, ...``.
    """
    xml, assets = _dm_control_cartpole()
    if num_carts == 1:
        return flatten_mjcf(xml, assets)
    root = etree.fromstring(xml)
    world = root.find("worldbody")
    actuator = root.find("actuator")
    pieces = [
        world.find("geom[@name='rail1']"),
        world.find("geom[@name='rail2']"),
        world.find("camera[@name='lookatcart']"),
        world.find("body[@name='cart']"),
    ]
    motor = actuator.find("motor[@name='slide']")
    offsets = [(k - (num_carts - 1) / 2) * Cartpoles._LANE for k in range(num_carts)]
    for k, dx in enumerate(offsets):
        prefix = f"cart{k + 1}/"
        for piece in pieces:
            clone = copy.deepcopy(piece)
            _prefix_names(clone, prefix)
            _shift_x(clone, dx)
            world.append(clone)
        clone = copy.deepcopy(motor)
        _prefix_names(clone, prefix)
        actuator.append(clone)
    for piece in pieces:
        world.remove(piece)
    actuator.remove(motor)
    half_width = max(abs(dx) for dx in offsets)
    floor = world.find("geom[@name='floor']")
    size = floor.get("size").split()
    floor.set("size", " ".join([f"{float(size[0]) + half_width:g}", *size[1:]]))
    camera = world.find("camera[@name='fixed']")
    camera.set("pos", f"0 {-4.0 * num_carts:g} 1")  # far enough back to frame every cart
    return flatten_mjcf(etree.tostring(root), assets)


def _cartpoles_spec(name: str, description: str, carts: Sequence[str]) -> TaskSpec:
    # dm_control's layout: bounded positions of every cart, then every velocity (Table 2)
    positions = [f"{c}/{e}" for c in carts for e in ("x", "pole_cos", "pole_sin")]
    velocities = [f"{c}/{e}" for c in carts for e in ("x_vel", "pole_ang_vel")]
    actions = [f"{c}/force" for c in carts]
    # x is held by the slider's ±1.8 m range, but that limit is soft: leave it unbounded
    bounds = [(-np.inf, np.inf), (-1.0, 1.0), (-1.0, 1.0)] * len(carts)
    bounds += [(-np.inf, np.inf)] * len(velocities)
    return TaskSpec(
        name=name,
        description=description,
        observation_names=tuple(positions + velocities),
        action_names=tuple(actions),
        action_low=(-1.0,) * len(carts),
        action_high=(1.0,) * len(carts),
        reward_components=tuple(carts),
        episode_steps=1000,  # dm_control: 10 s time limit at a 0.01 s control step
        control_timestep=0.01,
        observation_low=tuple(lo for lo, _ in bounds),
        observation_high=tuple(hi for _, hi in bounds),
        subtasks={c: (f"{c}/*",) for c in carts} if len(carts) > 1 else {},
        units={n: _UNITS[n.rsplit("/", 1)[1]] for n in [*positions, *velocities, *actions]},
        angles={f"{c}/pole_angle": (f"{c}/pole_cos", f"{c}/pole_sin") for c in carts},
    )


_UNITS = {  # by quantity; the force is dm_control's motor signal, scaled by its gear
    "x": "m",
    "pole_cos": "",
    "pole_sin": "",
    "x_vel": "m/s",
    "pole_ang_vel": "rad/s",
    "force": "normalised",
}


_CARTPOLE_SPEC = _cartpoles_spec(
    "cartpole",
    "dm_control cartpole swing-up (thesis ch. 6, weakly observable curriculum of Table 6-1)",
    ["cart"],
)
_TWO_CARTPOLES_SPEC = _cartpoles_spec(
    "two_cartpoles",
    "Two independent dm_control cartpole swing-ups, reward 0.5·r1 + 0.5·r2 (thesis §5, Fig. 5)",
    ["cart1", "cart2"],
)
_TWO_CARTPOLES_SPARSE_SPEC = _cartpoles_spec(
    "two_cartpoles_sparse",
    "TwoCartpoles with dm_control's sparse swing-up reward (thesis ch. 7, eq. 7-1, 7-2)",
    ["cart1", "cart2"],
)


@register("cartpole", _CARTPOLE_SPEC, num_carts=1, sparse=False)
@register("two_cartpoles", _TWO_CARTPOLES_SPEC, num_carts=2, sparse=False)
@register("two_cartpoles_sparse", _TWO_CARTPOLES_SPARSE_SPEC, num_carts=2, sparse=True)
class Cartpoles(MujocoTask):
    """``num_carts`` independent dm_control cartpole swing-ups, each weighted 1/num_carts."""

    spec = _CARTPOLE_SPEC

    _CART_RANGE = (-0.25, 0.25)  # dm_control Balance; thesis eq. 7-1
    _ANGLE_COSINE_RANGE = (0.995, 1.0)  # dm_control Balance; thesis eq. 7-1
    _START_NOISE = 0.01  # dm_control swing-up: std of every start perturbation
    _LANE = 4.5  # m between neighbouring carts: each pair of rails is 4 m long

    def __init__(
        self,
        num_instances: int = 1,
        spec: TaskSpec | None = None,
        num_carts: int = 1,
        sparse: bool = False,
    ) -> None:
        super().__init__(num_instances, spec)
        if len(self.spec.reward_components) != num_carts:
            raise ValueError(
                f"{self.spec.name}: spec has {len(self.spec.reward_components)} carts, "
                f"num_carts={num_carts}"
            )
        self.num_carts = num_carts
        self.sparse = sparse
        self._physics = MujocoBatch(cartpoles_xml(num_carts), num_instances)
        self._ctrl = np.zeros((num_instances, num_carts))  # (N, K) last applied controls

    # -- named accessors, (N, K): one column per cart -----------------------------------
    def cart_position(self) -> np.ndarray:
        return self._physics.qpos[:, 0::2]

    def pole_angle_cosine(self) -> np.ndarray:
        return np.cos(self._physics.qpos[:, 1::2])  # the pole's xmat zz

    def pole_angle_sine(self) -> np.ndarray:
        return np.sin(self._physics.qpos[:, 1::2])  # the pole's xmat xz

    def cart_velocity(self) -> np.ndarray:
        return self._physics.qvel[:, 0::2]

    def angular_vel(self) -> np.ndarray:
        return self._physics.qvel[:, 1::2]

    def control(self) -> np.ndarray:
        return self._ctrl

    # -- the MDP ------------------------------------------------------------------------
    def observation(self) -> np.ndarray:
        """(N, 5K): per cart (x, cos θ, sin θ), then all of ``qvel`` (thesis Table 2)."""
        n = self.num_instances
        bounded = np.stack(
            [self.cart_position(), self.pole_angle_cosine(), self.pole_angle_sine()], axis=2
        ).reshape(n, 3 * self.num_carts)  # (N, 3K)
        return np.concatenate([bounded, self._physics.qvel], axis=1)

    def cart_rewards(self) -> np.ndarray:
        """dm_control's swing-up reward of each cart, (N, K), from the current state."""
        x, cos = self.cart_position(), self.pole_angle_cosine()
        if self.sparse:
            cart_in_bounds = rewards.tolerance(x, self._CART_RANGE)
            angle_in_bounds = rewards.tolerance(cos, self._ANGLE_COSINE_RANGE)
            return cart_in_bounds * angle_in_bounds
        upright = (cos + 1) / 2
        centered = (1 + rewards.tolerance(x, margin=2)) / 2
        small_control = rewards.tolerance(
            self.control(), margin=1, value_at_margin=0, sigmoid="quadratic"
        )
        small_control = (4 + small_control) / 5
        small_velocity = (1 + rewards.tolerance(self.angular_vel(), margin=5)) / 2
        # same factor order as dm_control, so the floats agree to the last bit
        return upright * small_control * small_velocity * centered

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Put every instance in the given state, (N, nq) and (N, nv); returns observations."""
        for i in range(self.num_instances):
            self._physics.set_state(i, qpos[i], qvel[i])
        self._ctrl[:] = 0.0
        return self.observation()

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        nq, nv = self._physics.model.nq, self._physics.model.nv
        qpos, qvel = np.zeros((self.num_instances, nq)), np.zeros((self.num_instances, nv))
        for i, rng in enumerate(rngs):
            # dm_control Balance(swing_up=True).initialize_episode, cart by cart
            for k in range(self.num_carts):
                qpos[i, 2 * k] = self._START_NOISE * rng.standard_normal()
                qpos[i, 2 * k + 1] = np.pi + self._START_NOISE * rng.standard_normal()
            qvel[i] = self._START_NOISE * rng.standard_normal(nv)
        return self.set_state(qpos, qvel)

    def step(self, actions: np.ndarray) -> StepResult:
        np.clip(actions, -1.0, 1.0, out=self._ctrl)
        self._physics.step(self._ctrl)
        per_cart = self.cart_rewards() / self.num_carts  # (N, K) thesis: 0.5·r1, 0.5·r2
        return StepResult(self.observation(), per_cart.sum(axis=1), per_cart)
