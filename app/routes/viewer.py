"""``/api/viewer``: where the 3D viewer (viser) runs, for the page's iframe, and the
dashboard's selection for that iframe's running viewer session."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, Field

from flexrl_app.deps import RUN_ID_PATTERN, TAG_PATTERN, ViewerDep
from flexrl_app.schemas import ViewerOut

router = APIRouter(prefix="/api/viewer", tags=["viewer"])


class ViewerFollowIn(BaseModel):
    """What a dashboard page shows its viewer iframe (issue 21.5: in place, no reload)."""

    tab: str = Field(
        pattern=r"^[A-Za-z0-9_-]{1,64}$",
        description="the key the page put in its iframe's websocket URL (?tab=)",
    )
    run: str = Field(pattern=RUN_ID_PATTERN, description="the run to show")
    checkpoint: str | None = Field(
        default=None, pattern=TAG_PATTERN, description="its checkpoint tag; null: the newest"
    )


class ViewerFollowOut(BaseModel):
    followed: bool = Field(
        description="whether a connected viewer session of that page took it now (else it "
        "is shown when the page's iframe connects)"
    )


@router.get("", response_model=ViewerOut)
def viewer_url(viewer: ViewerDep) -> ViewerOut:
    # The real URL from the running server: viser silently moves to the next port when
    # the asked one is busy (DESIGN pitfalls).
    return ViewerOut(url=viewer.url if viewer is not None else None)


@router.post(
    "/follow",
    response_model=ViewerFollowOut,
    responses={404: {"description": "the 3D viewer is not running"}},
)
def viewer_follow(body: ViewerFollowIn, viewer: ViewerDep) -> ViewerFollowOut:
    """Update the page's running viewer session to the run and checkpoint it inspects,
    keeping the viewer's compare mode, playback position, ghosts and camera."""
    if viewer is None:
        raise HTTPException(status_code=404, detail="the 3D viewer is not running")
    return ViewerFollowOut(followed=viewer.follow_tab(body.tab, body.run, body.checkpoint))
