"""Tasks: one file per domain, each registering itself on import."""

from flexrl_core.tasks import (
    cartpole,  # noqa: F401  (registers "cartpole", "two_cartpoles", "two_cartpoles_sparse")
    dmc_reacher,  # noqa: F401  (registers "dmc_reacher_easy")
    dmc_suite,
    gym_tasks,  # noqa: F401  (resolves "gym/<id>" when first named)
    maze,  # noqa: F401  (registers "maze")
    pendulum,  # noqa: F401  (registers "pendulum")
    plugins,
    quadcopter,  # noqa: F401  (registers "quadcopter2d")
    reacher,  # noqa: F401  (registers "reacher")
)
from flexrl_core.tasks.base import (
    StepResult,
    Task,
    TaskSpec,
    builtin_task_names,
    make_task,
    register,
    task_names,
    task_spec,
)

dmc_suite.register_suite()  # "dmc/<domain>-<task>", every task of dm_control's suite
plugins.load_plugins()  # a user's own tasks, from installed packages (group flexrl.tasks)

__all__ = [
    "StepResult",
    "Task",
    "TaskSpec",
    "builtin_task_names",
    "make_task",
    "register",
    "task_names",
    "task_spec",
]
