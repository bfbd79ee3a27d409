"""The dm_control suite by name (issue 38 §1): every ``(domain, task)`` of
``dm_control.suite.ALL_TASKS`` is a flexrl task ``dmc/<domain>-<task>``, e.g.
``dmc/walker-walk``, ``dmc/cheetah-run``, ``dmc/finger-spin``.

Each instance is dm_control's own environment, unchanged: its model, its start
distribution, its reward and its observation functions. What flexrl adds is the contract
of every task here: named entries, many instances stepped together, each drawing its start
from its own ``numpy.random.Generator`` (which seeds dm_control's ``RandomState``), and the
replay data (``qpos``, the model's MJCF) of the 3D viewer.

**Entry names** come from the model where the model says what an element is. A suite task
computes its observations in Python from the physics (walker's ``orientations`` are rows of
its bodies' rotation matrices, ``velocity`` is ``qvel``), so the names are found by value:
after a few random steps, an observation element equal to exactly one element of the
state (``qpos``, ``qvel``: the joint's name), of a sensor (``sensordata``: the sensor's
name), of a body's rotation matrix or position (``xmat``, ``xpos``: the body's name) takes
that name, as ``<key>/<name>``: ``orientations/torso_xx``, ``velocity/rootz``,
``joint_angles/right_hip``, ``touch/palm_touch``. Every other element is ``<key>/<i>``.
Units follow from the source: a hinge in rad (rad/s), a slide in m (m/s), a body position
in m; everything else is '' (dimensionless or unknown). Actions are named by actuator,
with the action spec's bounds.

**Time.** Control timestep and episode length are the environment's (1000 steps where its
time limit is infinite, as LQR's). Episodes end only by the time limit: dm_control's suite
has no true terminal states.

**Specs without building.** Listing ~85 tasks by building each environment costs ~10 s,
too slow for ``GET /api/tasks``; the specs are read from ``dmc_catalog.json``, generated
from dm_control by ``python -m flexrl_core.tasks.dmc_suite`` and checked against the
installed dm_control, task by task, in ``tests/test_dmc_suite.py``. A task the catalog
lacks (a newer dm_control) builds its spec from the environment.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import cache, partial
from importlib import resources
from typing import Any

import numpy as np

from flexrl_core.tasks.base import StepResult, Task, TaskSpec, register_lazy

PREFIX = "dmc/"
DEFAULT_EPISODE_STEPS = 1000  # where the environment's time limit is infinite
_CATALOG = "dmc_catalog.json"
_NAMING_STEPS = 5  # random steps before the values are matched to the model
_JOINT_TYPES = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}


def task_name(domain: str, task: str) -> str:
    return f"{PREFIX}{domain}-{task}"


def split_name(name: str) -> tuple[str, str]:
    """``dmc/walker-walk`` -> ``("walker", "walk")``; domains hold no '-' (the suite's own
    names use '_': ``ball_in_cup``, ``point_mass``)."""
    domain, _, task = name[len(PREFIX) :].partition("-")
    return domain, task


def suite_tasks() -> list[tuple[str, str]]:
    from dm_control import suite

    return [(d, t) for d, t in suite.ALL_TASKS]


# -- the environment ------------------------------------------------------------------------
_RECORD_LOCK = threading.Lock()


@contextmanager
def _recorded_models() -> Iterator[list[tuple[str, dict[str, Any]]]]:
    """The MJCF strings (and assets) that dm_control compiles in this thread meanwhile: a
    suite domain builds its XML in Python (``swimmer`` its links, ``lqr`` its chain), so
    the compiled string is the only general source of the viewer's model."""
    from dm_control.mujoco.wrapper import core

    seen: list[tuple[str, dict[str, Any]]] = []
    me = threading.get_ident()
    with _RECORD_LOCK:
        original = core.MjModel.__dict__["from_xml_string"]

        def record(cls: Any, xml_string: str, assets: dict[str, Any] | None = None) -> Any:
            if threading.get_ident() == me:
                seen.append((xml_string, dict(assets or {})))
            return original.__func__(cls, xml_string, assets=assets)

        core.MjModel.from_xml_string = classmethod(record)
        try:
            yield seen
        finally:
            core.MjModel.from_xml_string = original


def load(domain: str, task: str, seed: int = 0) -> Any:
    """dm_control's environment with no time limit of its own (flexrl's trainer stops
    stepping at ``spec.episode_steps``; a dm_control environment would restart itself),
    built with a fixed seed: LQR draws its model (stiffness, damping) at construction, so
    every instance of a task must be built alike; each start is drawn later, from the
    instance's own generator (``DmcSuiteTask.reset``)."""
    from dm_control import suite

    return suite.load(domain, task, task_kwargs={"time_limit": float("inf"), "random": seed})


@cache
def model_xml(domain: str, task: str) -> str | None:
    """The task's MJCF, self-contained (includes resolved), or ``None`` where it cannot be
    recovered."""
    from flexrl_core.tasks.mujoco import flatten_mjcf

    with _recorded_models() as seen:
        load(domain, task)
    if not seen:
        return None
    xml, assets = seen[-1]
    try:
        return flatten_mjcf(xml, assets)
    except Exception:
        return None


def flat_observation(observation: dict[str, Any]) -> np.ndarray:
    """dm_control's observation dict as one vector, in the dict's order (as
    ``dm_control.rl.control.flatten_observation``)."""
    return np.concatenate([np.ravel(v) for v in observation.values()])


# -- naming by value ------------------------------------------------------------------------
_Source = tuple[np.ndarray, list[str], list[str], list[int]]  # values, names, units, owners


def _sources(physics: Any) -> list[_Source]:
    """What an observation element may be a copy of, in order of preference: ``qpos`` and
    ``qvel`` by joint, ``sensordata`` by sensor, ``xmat`` and ``xpos`` by body; each
    element with its name, unit and owner (the joint, sensor or body it belongs to)."""
    m, d = physics.model, physics.data
    q: tuple[list[str], list[str], list[int]] = ([], [], [])
    v: tuple[list[str], list[str], list[int]] = ([], [], [])
    for j in range(m.njnt):
        name = m.joint(j).name or f"joint{j}"
        kind = _JOINT_TYPES.get(int(m.jnt_type[j]), "")
        qs: tuple[str, ...]
        vs: tuple[str, ...]
        if kind == "free":
            qs, qu = ("x", "y", "z", "qw", "qx", "qy", "qz"), ["m"] * 3 + [""] * 4
            vs, vu = ("vx", "vy", "vz", "wx", "wy", "wz"), ["m/s"] * 3 + ["rad/s"] * 3
        elif kind == "ball":
            qs, qu = ("qw", "qx", "qy", "qz"), [""] * 4
            vs, vu = ("wx", "wy", "wz"), ["rad/s"] * 3
        else:
            qs, qu = ("",), ["m" if kind == "slide" else "rad"]
            vs, vu = ("",), ["m/s" if kind == "slide" else "rad/s"]
        for (names, units, owners), parts, part_units in ((q, qs, qu), (v, vs, vu)):
            names += [f"{name}_{c}" if c else name for c in parts]
            units += part_units
            owners += [j] * len(parts)
    s_names: list[str] = []
    s_owner: list[int] = []
    for k in range(m.nsensor):
        name, dim = m.sensor(k).name or f"sensor{k}", int(m.sensor_dim[k])
        s_names += [name] if dim == 1 else [f"{name}_{c}" for c in range(dim)]
        s_owner += [k] * dim
    bodies = [m.body(b).name or f"body{b}" for b in range(m.nbody)]
    axes = ("xx", "xy", "xz", "yx", "yy", "yz", "zx", "zy", "zz")
    xyz = ("x", "y", "z")
    return [
        (np.asarray(d.qpos).copy(), *q),
        (np.asarray(d.qvel).copy(), *v),
        (np.asarray(d.sensordata).copy(), s_names, [""] * len(s_names), s_owner),
        (
            np.asarray(d.xmat).ravel().copy(),
            [f"{b}_{a}" for b in bodies for a in axes],
            [""] * (9 * len(bodies)),
            [b for b in range(len(bodies)) for _ in axes],
        ),
        (
            np.asarray(d.xpos).ravel().copy(),
            [f"{b}_{a}" for b in bodies for a in xyz],
            ["m"] * (3 * len(bodies)),
            [b for b in range(len(bodies)) for _ in xyz],
        ),
    ]


def name_entries(
    observation: dict[str, Any], physics: Any
) -> tuple[tuple[str, ...], dict[str, str]]:
    """Observation entry names and units (module docstring): each element that equals
    exactly one element of the model's state, sensors or body frames takes its name."""
    sources = _sources(physics)
    names: list[str] = []
    units: dict[str, str] = {}
    for key, value in observation.items():
        flat = np.asarray(value, dtype=np.float64).ravel()
        for i, x in enumerate(flat):
            label = None
            if x != 0.0 and abs(x) != 1.0:  # 0 and ±1 stand in many places: no evidence
                for values, n, u, owner in sources:  # the first source holding x
                    ks = [k for k in np.flatnonzero(values == x) if k < len(n)]
                    if ks and len({owner[k] for k in ks}) == 1:
                        # one joint, sensor or body (a planar rotation's xx equals its zz):
                        # the first of its elements
                        label = (n[ks[0]], u[ks[0]])
                    if ks:
                        break  # held by several owners: ambiguous, an index, not a guess
            name = f"{key}/{label[0]}" if label else f"{key}/{i}"
            if name in units:  # two elements named alike: keep both, by index
                name = f"{key}/{i}"
            names.append(name)
            units[name] = label[1] if label else ""
    return tuple(names), units


def build_spec(domain: str, task: str) -> TaskSpec:
    """The spec from dm_control's environment itself (seeded, a few random steps)."""
    from dm_control import suite

    default = suite.load(domain, task)  # its own time limit, for the episode length
    limit = default._step_limit
    steps = round(limit) if math.isfinite(limit) else DEFAULT_EPISODE_STEPS
    env = load(domain, task, seed=0)
    action = env.action_spec()
    rng = np.random.default_rng(0)
    ts = env.reset()
    for _ in range(_NAMING_STEPS):
        ts = env.step(rng.uniform(action.minimum, action.maximum))
    obs_names, units = name_entries(ts.observation, env.physics)
    m = env.physics.model
    act_names = tuple(m.actuator(i).name or f"act/{i}" for i in range(m.nu))
    if len(set(act_names)) != len(act_names):
        act_names = tuple(f"act/{i}" for i in range(m.nu))
    low = np.broadcast_to(action.minimum, action.shape).astype(float)
    high = np.broadcast_to(action.maximum, action.shape).astype(float)
    scales = {}
    for i, (a, lo, hi) in enumerate(zip(act_names, low, high, strict=True)):
        units[a] = "normalised" if (lo, hi) == (-1.0, 1.0) else ""  # × the actuator's gear
        scales[a] = _action_scale(m, i, units[a])
    return TaskSpec(
        name=task_name(domain, task),
        description=f"dm_control suite {domain}.{task}, unchanged",
        observation_names=obs_names,
        action_names=act_names,
        action_low=tuple(low.tolist()),
        action_high=tuple(high.tolist()),
        reward_components=("reward",),
        episode_steps=steps,
        control_timestep=float(env.control_timestep()),
        units=units,
        # each instance compiles its own model (dm_control's): its buffer, mostly the
        # skybox texture, bounds an instance's memory. Measured RSS per instance (2-core
        # AMD EPYC): cartpole 11.4 MiB, walker 6.6, humanoid 5.5, humanoid_CMU 4.3; buffers
        # 11.3-11.4 MiB. Plus 1 MiB for the data's touched arena.
        instance_bytes=int(m.nbuffer) + 2**20,
        action_scales=scales,
    )


def _action_scale(m: Any, i: int, unit: str) -> tuple[float, str]:
    """Actuator i's (task units per unit of action, unit): a motor on a joint multiplies a
    normalised action by its gear, a force (N) on a slide, a torque (N·m) on a hinge; any
    other transmission (a tendon, a site) keeps the normalised unit."""
    if unit != "normalised" or int(m.actuator_trntype[i]) != 0:  # 0: mjTRN_JOINT
        return (1.0, unit)
    joint = int(m.actuator_trnid[i, 0])
    slide = _JOINT_TYPES.get(int(m.jnt_type[joint])) == "slide"
    return (float(m.actuator_gear[i, 0]), "N" if slide else "N·m")


def spec_to_dict(spec: TaskSpec) -> dict[str, Any]:
    return {
        "observation_names": list(spec.observation_names),
        "action_names": list(spec.action_names),
        "action_low": list(spec.action_low),
        "action_high": list(spec.action_high),
        "episode_steps": spec.episode_steps,
        "control_timestep": spec.control_timestep,
        "units": dict(spec.units),
        "instance_bytes": spec.instance_bytes,
        "action_scales": {k: list(v) for k, v in (spec.action_scales or {}).items()},
        "description": spec.description,
    }


def spec_from_dict(name: str, d: dict[str, Any]) -> TaskSpec:
    return TaskSpec(
        name=name,
        description=d["description"],
        observation_names=tuple(d["observation_names"]),
        action_names=tuple(d["action_names"]),
        action_low=tuple(d["action_low"]),
        action_high=tuple(d["action_high"]),
        reward_components=("reward",),
        episode_steps=int(d["episode_steps"]),
        control_timestep=float(d["control_timestep"]),
        units=dict(d["units"]),
        instance_bytes=d.get("instance_bytes"),
        action_scales={k: (float(v[0]), str(v[1])) for k, v in d["action_scales"].items()},
    )


@cache
def catalog() -> dict[str, dict[str, Any]]:
    """The shipped specs, by flexrl name (empty when the file is missing)."""
    try:
        text = resources.files("flexrl_core.tasks").joinpath(_CATALOG).read_text()
    except FileNotFoundError:
        return {}
    out: dict[str, dict[str, Any]] = json.loads(text)["tasks"]
    return out


def spec_of(name: str) -> TaskSpec:
    entry = catalog().get(name)
    if entry is not None:
        return spec_from_dict(name, entry)
    return build_spec(*split_name(name))


# -- the task -------------------------------------------------------------------------------
class DmcSuiteTask(Task):
    """``num_instances`` of one dm_control suite environment."""

    def __init__(self, num_instances: int = 1, spec: TaskSpec | None = None) -> None:
        assert spec is not None
        super().__init__(num_instances, spec)
        self.domain, self.task = split_name(spec.name)
        self._envs = [load(self.domain, self.task) for _ in range(num_instances)]
        self._low = np.asarray(spec.action_low)
        self._high = np.asarray(spec.action_high)
        self._n_obs = spec.n_observations
        self._needs_reset = True

    def reset(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        self._check_rngs(rngs)
        obs = []
        for env, rng in zip(self._envs, rngs, strict=True):
            # dm_control draws the start from its task's RandomState: seed it from ours
            env.task._random = np.random.RandomState(start_seed(rng))
            obs.append(flat_observation(env.reset().observation))
        self._needs_reset = False
        return np.stack(obs)

    def step(self, actions: np.ndarray) -> StepResult:
        if self._needs_reset:
            raise RuntimeError(f"{self.spec.name}: reset() is needed after construction")
        actions = np.minimum(np.maximum(actions, self._low), self._high)  # np.clip: +2 µs
        n = self.num_instances
        obs = np.empty((n, self._n_obs))
        r = np.empty(n)
        for i, env in enumerate(self._envs):  # the hot loop: ~220 µs a walker step
            timestep = env.step(actions[i])
            obs[i] = flat_observation(timestep.observation)
            r[i] = timestep.reward or 0.0
        return StepResult(obs, r, r[:, None].copy())

    def qpos(self) -> np.ndarray:
        return np.stack([env.physics.data.qpos.copy() for env in self._envs])

    def body_positions(self) -> np.ndarray:
        """World positions of every body, (N, nbody, 3), from the current ``qpos``."""
        from flexrl_core.tasks.mujoco import body_positions

        return body_positions([(p.model.ptr, p.data.ptr) for p in self.physics])

    @property
    def physics(self) -> list[Any]:
        """Each instance's dm_control ``Physics`` (for state checks and inspection)."""
        return [env.physics for env in self._envs]

    def model_xml(self) -> str | None:
        return model_xml(self.domain, self.task)


def start_seed(rng: np.random.Generator) -> int:
    """The seed of dm_control's ``RandomState`` that an instance's generator gives."""
    return int(rng.integers(2**31 - 1))


def register_suite() -> None:
    """Register every suite task by name (specs read lazily, from the catalog)."""
    names = list(catalog()) or [task_name(d, t) for d, t in suite_tasks()]
    for name in names:
        register_lazy(name, partial(spec_of, name), DmcSuiteTask, prefix=PREFIX)


def write_catalog(path: str | None = None) -> str:
    """Build every suite task's spec from dm_control and write the catalog."""
    import dm_control

    tasks = {task_name(d, t): spec_to_dict(build_spec(d, t)) for d, t in suite_tasks()}
    version = getattr(dm_control, "__version__", "unknown")
    text = json.dumps({"dm_control": version, "tasks": tasks}, indent=1, sort_keys=True) + "\n"
    out = path or str(resources.files("flexrl_core.tasks").joinpath(_CATALOG))
    with open(out, "w") as f:
        f.write(text)
    return out


if __name__ == "__main__":
    print(write_catalog())
