"""Policies in and out of a run store (issue 38 §3): ``flexrl import`` makes a policy
trained elsewhere a run of its own, inspected like any other; ``flexrl export-policy``
writes one experiment's actor, its curriculum masks applied, as ONNX or TorchScript for
deployment.

An imported run has status ``imported``, algorithm ``imported``, one experiment, one stage
(the whole task) and one checkpoint, tagged ``imported``; a ``PolicyImported`` event
records its source file, format and SHA-256. The file is read by
:mod:`flexrl_core.agents.formats`, which never unpickles.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from flexrl_core.agents.formats import (
    ImportedPolicy,
    PolicyFormatError,
    read_policy,
    read_policy_bytes,
)
from flexrl_core.agents.imported import ImportedAgent, network_shapes
from flexrl_core.commands import EXIT_OK, UsageError, add_data_option
from flexrl_core.config import ExperimentConfig
from flexrl_core.events import PolicyImported
from flexrl_core.inspection import experiment_view
from flexrl_core.nets import portable
from flexrl_core.runs import load_agent
from flexrl_core.store import RunRecord, RunStore
from flexrl_core.tasks import task_names, task_spec

IMPORTED_TAG = "imported"
"""The one checkpoint of an imported run."""


def import_policy(
    data_dir: str | Path | None,
    task: str,
    path: str | Path | None = None,
    *,
    data: bytes | None = None,
    filename: str | None = None,
    name: str | None = None,
) -> RunRecord:
    """Import the policy file at ``path`` (or the bytes ``data`` of an upload named
    ``filename``) for ``task`` as a new run; :class:`PolicyFormatError` names what is
    wrong with a file that cannot be imported, and nothing is stored then."""
    if task not in task_names():
        raise PolicyFormatError(f"unknown task {task!r}; `flexrl tasks` lists them")
    spec = task_spec(task)
    if spec.discrete:
        raise PolicyFormatError(f"task {task!r} is discrete; policies for continuous tasks")
    if path is not None:
        policy = read_policy(path, spec)
    elif data is not None and filename:
        policy = read_policy_bytes(data, filename, spec)
    else:
        raise TypeError("import_policy(): give path, or data and filename")
    meta = policy.state["imported"]
    label = name or Path(meta["source"]).stem
    config = ExperimentConfig(
        name=label,
        task=task,
        algorithm="imported",
        experiments=1,
        episodes=1,
        **({"gamma": policy.gamma} if policy.gamma is not None else {}),
    )
    _check_runs(config, policy)
    with RunStore(data_dir) as store:
        run = store.create_run(config, name=label)
        try:
            store.save_checkpoint(run.id, policy.state, 0, 0, [IMPORTED_TAG])
            store.record(run.id, _event(policy))
            store.set_status(run.id, "imported")
        except BaseException:
            store.delete_run(run.id)
            raise
        return store.get_run(run.id)


def _event(policy: ImportedPolicy) -> PolicyImported:
    meta, tensors = policy.state["imported"], policy.state["learners"]
    prefixes = sorted({k.split(".")[0] for k in tensors if k.endswith(".0.weight")})
    return PolicyImported(
        format=meta["format"],
        source=meta["source"],
        sha256=meta["sha256"],
        algorithm=policy.algorithm,
        library=meta["library"],
        critic=meta["critic"],
        networks={p: [list(s) for s in network_shapes(tensors, p)] for p in prefixes},
    )


def _check_runs(config: ExperimentConfig, policy: ImportedPolicy) -> None:
    """Build the agent and act once on a zero state: a file whose networks do not compose
    is refused here, before anything is stored."""
    try:
        agent = ImportedAgent(config, policy.state)
        zeros = np.zeros((1, 1, agent.spec.n_observations))
        actions = agent.act(zeros)
        if agent.has_critic:
            agent.q_value(zeros, actions)
    except (RuntimeError, ValueError, KeyError) as exc:
        raise PolicyFormatError(f"{policy.state['imported']['source']}: {exc}") from None
    if not np.isfinite(actions).all():
        raise PolicyFormatError(
            f"{policy.state['imported']['source']}: the policy's action in the zero state "
            "is not finite (NaN or inf weights?)"
        )


def imported_source(store: RunStore, run_id: str) -> dict[str, Any] | None:
    """The ``PolicyImported`` event of an imported run (its file, format, SHA-256)."""
    for record in store.events_after(run_id, 0, limit=8):
        if record.kind == PolicyImported.kind:
            return dict(record.data)
    return None


# -- out ----------------------------------------------------------------------------------
class DeployedActor(nn.Module):
    """One experiment's deterministic policy as a self-contained module: observations
    (N, S) in the task's order -> actions (N, A) in the task's units, the stage's masks
    applied (entries not yet in the curriculum are not read, closed actions are 0)."""

    state_mask: Tensor  # buffers (register_buffer), typed here
    learner_state_mask: Tensor
    learner_action_mask: Tensor
    action_mask: Tensor
    scale: Tensor
    offset: Tensor

    def __init__(self, agent: Any) -> None:
        super().__init__()
        L = agent.learners
        self.actor, self.G = L.actor, agent.G
        s_mask, a_mask = agent.stage_masks(agent.stage)
        self.register_buffer("state_mask", torch.as_tensor(s_mask, dtype=torch.float32))
        self.register_buffer("learner_state_mask", L.state_mask.detach().clone())
        self.register_buffer("learner_action_mask", L.action_mask.detach().clone())
        self.register_buffer("action_mask", torch.as_tensor(a_mask, dtype=torch.float32))
        low = torch.tensor(agent.spec.action_low, dtype=torch.float32)
        high = torch.tensor(agent.spec.action_high, dtype=torch.float32)
        self.register_buffer("scale", (high - low) / 2)
        self.register_buffer("offset", (high + low) / 2)

    def forward(self, obs: Tensor) -> Tensor:
        x = (obs * self.state_mask)[None].expand(self.G, -1, -1) * self.learner_state_mask
        a: Tensor = (self.actor(x) * self.learner_action_mask).sum(dim=0)  # sub-agents' disjoint
        return (a * self.scale + self.offset) * self.action_mask


def deployed_actor(agent: Any, experiment: int) -> DeployedActor:
    if getattr(getattr(agent, "learners", None), "actor", None) is None:
        raise UsageError(
            f"algorithm {agent.config.algorithm!r} has no actor network to export "
            "(chapter 2's learners act from tables or Q-values)"
        )
    if not 0 <= experiment < agent.E:
        raise UsageError(f"--experiment {experiment}: the run has experiments 0..{agent.E - 1}")
    module = DeployedActor(experiment_view(agent, experiment))
    return module.eval()


def export_policy(
    data_dir: str | Path | None,
    run_id: str,
    out: str | Path,
    fmt: str = "onnx",
    checkpoint: str | int | None = None,
    experiment: int = 0,
) -> Path:
    """Write experiment ``experiment``'s actor at ``checkpoint`` to ``out``."""
    agent = load_agent(data_dir, run_id, checkpoint, device="cpu")
    module = deployed_actor(agent, experiment)
    example = torch.zeros(1, agent.spec.n_observations)
    out = Path(out)
    with torch.no_grad():
        if fmt == "torchscript":
            traced = torch.jit.trace(module, example)  # type: ignore[no-untyped-call]
            traced.save(str(out))
        elif fmt == "onnx":
            _export_onnx(module, example, out, agent)
        else:
            raise UsageError(f"--format {fmt!r}: onnx or torchscript")
    return out


def _export_onnx(module: nn.Module, example: Tensor, out: Path, agent: Any) -> None:
    try:
        import onnx  # an optional extra: the exporter needs it, said before torch does
    except ImportError:
        raise UsageError("ONNX export needs the onnx extra: pip install 'flexrl[onnx]'") from None
    spec = agent.spec
    # the TorchScript-based exporter: the dynamo one mis-exports the batched networks'
    # reshapes with a dynamic batch (onnxruntime: "integer division by zero", torch 2.13)
    with portable():
        torch.onnx.export(
            module,
            (example,),
            str(out),
            input_names=["observation"],
            output_names=["action"],
            dynamic_axes={"observation": {0: "batch"}, "action": {0: "batch"}},
            dynamo=False,
        )
    model = onnx.load(str(out))
    for key, value in (
        ("flexrl.task", spec.name),
        ("flexrl.observations", json.dumps(list(spec.observation_names))),
        ("flexrl.actions", json.dumps(list(spec.action_names))),
    ):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(out))


# -- the commands -------------------------------------------------------------------------
def cmd_import(args: argparse.Namespace) -> int:
    try:
        run = import_policy(args.data_dir, args.task, args.file, name=args.name)
    except PolicyFormatError as exc:
        raise UsageError(str(exc)) from None
    with RunStore(args.data_dir) as store:
        event = imported_source(store, run.id) or {}
    print(
        f"imported {event['source']} ({event['format']}, critic: {event['critic']}) for task "
        f"{run.task} as run {run.id} ({run.name}); inspect it with `flexrl serve`"
    )
    return EXIT_OK


def cmd_export_policy(args: argparse.Namespace) -> int:
    with RunStore(args.data_dir) as store:
        run = store.get_run(args.run)
    suffix = ".onnx" if args.format == "onnx" else ".pt"
    out = Path(args.output or f"{run.id}-e{args.experiment}{suffix}")
    path = export_policy(args.data_dir, run.id, out, args.format, args.checkpoint, args.experiment)
    print(f"wrote {path} ({args.format}): experiment {args.experiment} of run {run.id}")
    return EXIT_OK


def add_policy_commands(sub: Any) -> None:
    p = sub.add_parser(
        "import",
        help="a policy trained elsewhere (SB3 zip, state dict + manifest) as a run",
        description=(
            "Import a Stable-Baselines3 .zip (TD3, DDPG, SAC, PPO, A2C MlpPolicy) or a "
            "PyTorch state dict described by flexrl-policy.toml (the .toml, or a zip of it "
            "with its weights) as a run of TASK, inspected like any run. Nothing in the "
            "file is unpickled."
        ),
    )
    p.add_argument("file", help="the policy file")
    p.add_argument("--task", required=True, help="the task it acts in (`flexrl tasks`)")
    p.add_argument("--name", help="the run's name (default: the file's)")
    add_data_option(p)
    p.set_defaults(func=cmd_import)

    p = sub.add_parser(
        "export-policy",
        help="one experiment's actor as ONNX or TorchScript, for deployment",
        description=(
            "Write one experiment's deterministic actor, its stage's curriculum masks "
            "applied: observations (N, S) in, actions (N, A) in the task's units out."
        ),
    )
    p.add_argument("run", help="run id (or a unique prefix)")
    p.add_argument("--checkpoint", help="a tag or an episode (default: the newest)")
    p.add_argument("--experiment", type=int, default=0, help="default 0")
    p.add_argument("--format", choices=("onnx", "torchscript"), required=True)
    p.add_argument("--output", "-o", metavar="FILE", help="default <run>-e<E>.onnx|.pt")
    add_data_option(p)
    p.set_defaults(func=cmd_export_policy)
