"""How stored things read to a person, the same in the API (``CheckpointOut.label``), the
page and the 3D viewer. Plain strings: no web framework, no viser (the API's routes import
this, and must not pull in the viewer)."""

from __future__ import annotations


def checkpoint_label(tag: str, stage: int, episode: int) -> str:
    """How a checkpoint tag reads: ``stage-0-end`` -> 'end of stage 0 (episode 49)'."""
    if tag.startswith("stage-") and tag.endswith("-end"):
        return f"end of stage {tag[6:-4]} (episode {episode})"
    if tag.startswith("eval-"):
        return f"evaluation at episode {tag[5:]} (stage {stage})"
    if tag == "latest":
        return f"latest (episode {episode}, stage {stage})"
    return f"{tag} (episode {episode})"


def short_label(label: str) -> str:
    """'end of stage 0 (episode 49)' -> 'end of stage 0'."""
    return label.split(" (")[0]
