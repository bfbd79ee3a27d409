"""How stored things read to a person, the same in the API (``CheckpointOut.label``), the
page and the 3D viewer. Plain strings: no web framework, no viser (the API's routes import
this, and must not pull in the viewer).

One episode numbering for people (issue 13 item 2): episodes count from 1, and "episode N"
is the state after N episodes trained — as the thesis counts them ("after final episode of
the first stage (50 episodes) ... with switch episode at 50 episodes", Figs. 13-16). The
learning curves' x axis ("training episodes completed"), the run cards and these labels all
read so. The store, the events and the API keep 0-based episode *indices* (``episode`` of a
metric, an evaluation, a checkpoint; the ``eval-<index>`` tags); :func:`episode_number`
turns one into the number people read.
"""

from __future__ import annotations


def episode_number(index: int) -> int:
    """The 0-based episode index the store keeps -> the episode number people read (the
    episodes trained by its end): index 49 is episode 50."""
    return index + 1


def checkpoint_label(tag: str, stage: int, episode: int) -> str:
    """How a checkpoint tag reads; ``episode`` is the stored 0-based index of its last
    trained episode: ``stage-0-end`` at index 49 -> 'end of stage 0 (episode 50)'."""
    n = episode_number(episode)
    if tag.startswith("stage-") and tag.endswith("-end"):
        return f"end of stage {tag[6:-4]} (episode {n})"
    if tag.startswith("eval-"):
        return f"evaluation at episode {n} (stage {stage})"
    if tag == "latest":
        return f"latest (episode {n}, stage {stage})"
    if tag == "imported":  # flexrl import: a policy trained elsewhere, no episodes here
        return "imported policy"
    return f"{tag} (episode {n})"


def short_label(label: str) -> str:
    """'end of stage 0 (episode 50)' -> 'end of stage 0'."""
    return label.split(" (")[0]
