"""``/api/viewer``: where the 3D viewer (viser) runs, for the page's iframe."""

from __future__ import annotations

from fastapi import APIRouter

from flexrl_app.deps import ViewerDep
from flexrl_app.schemas import ViewerOut

router = APIRouter(prefix="/api/viewer", tags=["viewer"])


@router.get("", response_model=ViewerOut)
def viewer_url(viewer: ViewerDep) -> ViewerOut:
    # The real URL from the running server: viser silently moves to the next port when
    # the asked one is busy (DESIGN pitfalls).
    return ViewerOut(url=viewer.url if viewer is not None else None)
