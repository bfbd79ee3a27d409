"""Curriculum searches launched from the dashboard (issue 41 §6), as studies are: one at a
time, each a child process that a background thread of the server starts and watches.

The child is ``flexrl search FILE.toml --scale S --seed N`` itself, on the server's data
folder: the command the README gives, so a search started here resumes with it after the
server stopped, and the Studies tab reads its trials and its held-out comparison from the
folder as it reads any search's (``flexrl_core.search.listing``). A built-in search's TOML
or the uploaded one is written to ``<data>/search-jobs/<search_id>.toml`` first; the
child's output goes to ``<search_id>.log`` beside it. With ``flexrl serve --ray ADDRESS``
the child's trials go to that Ray cluster (``--ray ADDRESS``), else to a local Ray on this
machine's cores. Cancel stops it as Ctrl-C stops the command: the trials stay resumable.

A search is refused before it starts when a trial's run would not fit the server's memory
budget, or its TOML names no valid search; the refusal names the field.
"""

from __future__ import annotations

import logging
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexrl_app.child_jobs import ChildJob, ChildJobs, child_env
from flexrl_app.study_jobs import check_runnable
from flexrl_core.config import ExperimentConfig
from flexrl_core.search.builtin import builtin_search_text
from flexrl_core.search.runner import SearchRunner
from flexrl_core.search.spec import Search, SearchError, search_from_dict

log = logging.getLogger("flexrl.searches")

JOBS_DIR = "search-jobs"


def search_of(name: str | None, toml: str | None) -> tuple[Search, str]:
    """The search a launch names, a built-in's name or TOML text, and its TOML;
    ``SearchError`` naming what is wrong."""
    if (name is None) == (toml is None):
        raise SearchError("give either `name` (a built-in search) or `toml`")
    text = builtin_search_text(name) if name is not None else toml
    assert text is not None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SearchError(f"the search is not valid TOML: {exc}") from None
    return search_from_dict(data, name or "the TOML search"), text


@dataclass
class SearchJob(ChildJob):
    search_id: str
    scale: str
    seed: int

    @property
    def key(self) -> str:
        return self.search_id

    def view(self) -> dict[str, Any]:
        return {
            "search_id": self.search_id,
            "scale": self.scale,
            "seed": self.seed,
            "state": self.state,
            "started_at": self.started_at,
            "returncode": self.returncode,
            "error": self.error,
        }


class SearchJobs(ChildJobs[SearchJob]):
    """The dashboard's search job: at most one at a time (see the module docstring)."""

    what = "search"

    def __init__(
        self, data_dir: str | Path, torch_threads: int, memory_budget: int, ray: str | None
    ) -> None:
        super().__init__()
        self.data_dir = Path(data_dir)
        self.folder = self.data_dir / JOBS_DIR
        self.torch_threads, self.memory_budget, self.ray = torch_threads, memory_budget, ray

    def launch(self, runner: SearchRunner, text: str) -> SearchJob:
        """Start (or continue) the search in the background; ``StudyConflictError`` while
        another search runs here, ``ResourceError`` when a trial would not fit."""
        trials = {
            f"trial {i}": ExperimentConfig.model_validate(c) for i, c in enumerate(runner.configs)
        }
        check_runnable(trials, self.memory_budget)
        return self._start(SearchJob(runner.search_id, runner.scale, runner.seed), self._work, text)

    def _work(self, job: SearchJob, text: str) -> None:
        sid = job.search_id
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            path = self.folder / f"{sid}.toml"
            path.write_text(text)
            cmd = [
                sys.executable, "-m", "flexrl_core.cli", "--data", str(self.data_dir),
                "search", str(path), "--scale", job.scale, "--seed", str(job.seed),
                "--torch-threads", str(self.torch_threads), "--ray", self.ray or "auto",
            ]  # fmt: skip
            env = child_env(self.torch_threads)
            if self.ray is None:
                env.pop("RAY_ADDRESS", None)  # "auto": this machine's own Ray
            # `flexrl search` exits 1 when the search did not finish: its log says why
            self._run_child(job, cmd, env, self.folder / f"{sid}.log", ok=(0,))
        except Exception as exc:  # the job dies, never the server
            log.exception("search %s failed to start", sid)
            job.error = f"{type(exc).__name__}: {exc}"
        finally:
            self._ended(job)
