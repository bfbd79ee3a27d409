"""The config's sections (issue 23): a flat config, with every field that only some
algorithms read listed once, and a field set for an algorithm that never reads it refused
with its section named."""

import ast
import re
from pathlib import Path

import pytest

from flexrl_core.config import ExperimentConfig
from flexrl_core.config_sections import SECTION_OF, SECTIONS, fields_for

ROOT = Path(__file__).resolve().parents[1] / "flexrl_core"


def test_every_sectioned_field_is_a_config_field_listed_once():
    names = [f for s in SECTIONS for f in s.fields]
    assert len(names) == len(set(names))
    assert set(names) <= set(ExperimentConfig.model_fields)


@pytest.mark.parametrize(
    "fields, algorithm, section",
    [
        ({"batch_size": 32}, "sarsa", "replay"),
        ({"alpha": 0.5}, "ddpg", "tabular"),
        ({"rbf_per_dim": 8}, "dqn", "mlac"),
        ({"discrete_actions": 5}, "mlac", "dqn"),
        ({"epsilon": 0.5}, "ddpg", "epsilon-greedy"),
    ],
)
def test_a_field_its_algorithm_does_not_read_is_refused_naming_the_section(
    fields, algorithm, section
):
    task = "maze" if algorithm == "sarsa" else "pendulum"
    with pytest.raises(ValueError, match=rf"{next(iter(fields))}: a field of section '{section}'"):
        ExperimentConfig(task=task, algorithm=algorithm, **fields)


def test_the_fields_an_algorithm_reads_are_accepted():
    ExperimentConfig(
        task="maze", algorithm="sarsa_lambda", alpha=0.3, trace_lambda=0.5, epsilon=0.2
    )
    ExperimentConfig(
        task="pendulum", algorithm="dqn", batch_size=32, epsilon=0.5, discrete_actions=5
    )
    ExperimentConfig(
        task="pendulum", algorithm="ddpg", batch_size=32, precision="fp32", ou_theta=0.2
    )


def _reads(path: Path) -> set[str]:
    """``config.<field>`` / ``cfg.<field>`` attribute reads in a module."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name | ast.Attribute):
            base = node.value.attr if isinstance(node.value, ast.Attribute) else node.value.id
            if base in ("config", "cfg"):
                out.add(node.attr.removeprefix("build_"))  # build_action_columns()
    return out


def test_the_sections_match_what_each_learner_reads():
    """An independent check of the table: the learners' own modules. A field in a section
    must be read by the modules of at least one of its algorithms, and by none of the
    modules of an algorithm outside it."""
    modules = {
        "ddpg": ["agents/ddpg.py", "trainers/ddpg.py", "nets.py"],
        "dqn": ["agents/dqn.py", "trainers/dqn.py"],
        "mlac": ["agents/mlac.py", "trainers/mlac.py"],
        "sarsa_lambda": ["agents/tabular.py", "trainers/tabular.py"],  # every tabular one
    }
    shared = _reads(ROOT / "trainers" / "loop.py")  # chapter 2's shared loop
    reads = {a: set().union(*(_reads(ROOT / m) for m in ms)) for a, ms in modules.items()}
    for a in ("dqn", "mlac", "sarsa_lambda"):
        reads[a] |= shared
    for field, section in SECTION_OF.items():
        readers = {a for a in reads if field in reads[a]}
        assert readers, f"{field}: read by no learner module"
        if field in ("epsilon",):
            readers.discard("mlac")  # the shared loop reads it; MLAC overrides the method
        assert readers <= set(section.algorithms), (field, readers)
    assert re.search("trace_lambda", (ROOT / "agents" / "mlac.py").read_text())
    assert fields_for("sarsa") >= {"alpha", "epsilon"} and "alpha" not in fields_for("dqn")
