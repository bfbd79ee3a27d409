"""Studies: the thesis's experiments as grids of variants x seeds, with confidence
intervals, verdicts on the thesis's claims and a self-contained report."""

from flexrl_core.studies.builtin import builtin_studies, builtin_study
from flexrl_core.studies.runner import StudyOutcome, StudyRunner, run_study
from flexrl_core.studies.spec import (
    Claim,
    Scale,
    Study,
    StudyError,
    Sweep,
    Variant,
    expand,
    load_study,
    study_from_dict,
)

__all__ = [
    "Claim",
    "Scale",
    "Study",
    "StudyError",
    "StudyOutcome",
    "StudyRunner",
    "Sweep",
    "Variant",
    "builtin_studies",
    "builtin_study",
    "expand",
    "load_study",
    "run_study",
    "study_from_dict",
]
