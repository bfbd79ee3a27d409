"""``/api/runs/{id}/metrics`` and ``/api/runs/{id}/stream``: a run's learning curve, and
the live Server-Sent-Event stream of what it records next.

Aggregation across experiments happens here, once, for both: every curve point carries
mean, std, min and max over the experiments, for the return and for every reward
component (thesis Fig. 7 shows the mean; Figs. 5-3 and 7-1 the per-cartpole returns).

The stream polls the store (``events_after``) instead of listening to the training
thread: an asyncio queue fed from another thread does not wake its reader (DESIGN
pitfalls), and polling serves runs trained by the CLI just the same. Each SSE ``id`` is
the store's event sequence number, so a client that reconnects with ``Last-Event-ID``
gets exactly what it missed. The stream ends (with an ``end`` event) once the run is
neither queued nor running.
"""

from __future__ import annotations

import asyncio
import csv
import io
from collections.abc import AsyncIterable, Sequence
from typing import Annotated, Any, Literal

import numpy as np
from anyio import to_thread
from fastapi import APIRouter, Header, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, PlainTextResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent

from flexrl_app.deps import JobsDep, RunDep, SettingsDep, StoreDep
from flexrl_app.labels import episode_number
from flexrl_app.schemas import CurvePoint, EventKindsOut, MetricsOut, Stats, StreamMessage
from flexrl_core.events import (
    EpisodeEnd,
    Evaluation,
    RunEnded,
    StatusChanged,
    event_kinds,
)
from flexrl_core.store import EventRecord, MetricRow, RunRecord, RunStore, StoreError

router = APIRouter(prefix="/api/runs", tags=["metrics"])
kinds_router = APIRouter(prefix="/api/events", tags=["metrics"])

STREAM_END = "end"
"""The stream's own last event (not in the run's log): the run is neither queued nor running."""

_BATCH = 500  # events per store read while catching up


def stats(values: np.ndarray) -> Stats:
    """Across experiments (axis 0) of finite values; population std."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return Stats(mean=None, std=None, min=None, max=None)
    return Stats(mean=float(v.mean()), std=float(v.std()), min=float(v.min()), max=float(v.max()))


def curve_point(
    episode: int,
    stage: int,
    values: Sequence[float | None],
    components: Sequence[Sequence[float | None]],
    critic_loss: Sequence[float | None] | None = None,
    preact_abs: Sequence[float | None] | None = None,
    saturated: Sequence[float | None] | None = None,
    q_ratio: Sequence[float | None] | None = None,
    q_pearson: Sequence[float | None] | None = None,
    created_at: float | None = None,
) -> CurvePoint:
    """One curve point from per-experiment returns (E,) and component returns (E, C)."""

    def arr(xs: Sequence) -> np.ndarray:
        return np.array([np.nan if x is None else x for x in xs], dtype=np.float64)

    v = arr(values)  # (E,)
    comps = np.array([arr(c) for c in components]).reshape(len(values), -1)  # (E, C)
    losses = arr(critic_loss) if critic_loss else None
    z_abs = arr(preact_abs) if preact_abs else None
    sat = arr(saturated) if saturated else None

    def across(xs: Sequence[float | None] | None) -> Stats | None:
        if not xs:
            return None
        found = stats(arr(xs))
        return found if found.mean is not None else None

    return CurvePoint(
        episode=episode,
        stage=stage,
        n=int(np.isfinite(v).sum()),
        value=stats(v),
        components=[stats(comps[:, c]) for c in range(comps.shape[1])],
        per_experiment=[float(x) if np.isfinite(x) else None for x in v],
        critic_loss=stats(losses) if losses is not None and losses.size else None,
        preact_abs=stats(z_abs) if z_abs is not None and z_abs.size else None,
        saturated=stats(sat) if sat is not None and sat.size else None,
        q_ratio=across(q_ratio),
        q_pearson=across(q_pearson),
        created_at=created_at,
    )


_EXTRAS = {
    "train": (EpisodeEnd.kind, "preact_abs", "saturated"),  # issue 10: the actor's tanh
    "eval": (Evaluation.kind, "q_ratio", "q_pearson"),  # issue 21 §2: the critic's calibration
}
"""What a curve's events add to the metrics table (which holds the returns only): per
point, two per-experiment lists, and (every kind) when the point was recorded."""


def curve_points(store: RunStore, run_id: str, kind: str) -> list[CurvePoint]:
    """A run's curve of ``kind``: the metrics rows with what the run's ``EpisodeEnd``
    (train) or ``Evaluation`` (eval) events add, read in one pass over the events. A
    resumed run trains its later episodes again: the newest event wins."""
    event, first, second = _EXTRAS[kind]
    extras: dict[int, tuple[list, list]] = {}
    times: dict[int, float] = {}
    seq = 0
    while True:
        events = store.events_after(run_id, seq, 5_000)
        for ev in events:
            if ev.kind != event:
                continue
            episode = ev.data["episode"]
            times[episode] = ev.created_at  # issue 41 §5: curves over wall time
            if ev.data.get(first):
                extras[episode] = (ev.data[first], ev.data.get(second) or [])
        if len(events) < 5_000:
            break
        seq = events[-1].seq
    rows = store.metrics(run_id, kind)  # type: ignore[arg-type]
    if kind == "train":
        return points_from_rows(rows, saturation=extras, times=times)
    return points_from_rows(rows, calibration=extras, times=times)


def points_from_rows(
    rows: list[MetricRow],
    saturation: dict[int, tuple[list, list]] | None = None,
    calibration: dict[int, tuple[list, list]] | None = None,
    times: dict[int, float] | None = None,
) -> list[CurvePoint]:
    saturation = saturation or {}
    calibration = calibration or {}
    times = times or {}
    by_episode: dict[int, list[MetricRow]] = {}
    for r in rows:
        by_episode.setdefault(r.episode, []).append(r)
    out = []
    for episode, group in sorted(by_episode.items()):
        group.sort(key=lambda r: r.experiment)
        losses = [r.critic_loss for r in group] if group[0].kind == "train" else None
        z_abs, sat = saturation.get(episode, (None, None))
        q_ratio, q_pearson = calibration.get(episode, (None, None))
        out.append(
            curve_point(
                episode,
                group[0].stage,
                [r.value for r in group],
                [r.components for r in group],
                losses,
                z_abs,
                sat,
                q_ratio,
                q_pearson,
                times.get(episode),
            )
        )
    return out


def message(ev: EventRecord) -> StreamMessage:
    d = ev.data
    point = None
    if ev.kind in (EpisodeEnd.kind, Evaluation.kind):
        point = curve_point(
            d["episode"], d["stage"], d["returns"], d["components"], d.get("critic_loss"),
            d.get("preact_abs"), d.get("saturated"), d.get("q_ratio"), d.get("q_pearson"),
            ev.created_at,
        )  # fmt: skip
    status = d.get("status") if ev.kind in (StatusChanged.kind, RunEnded.kind) else None
    if ev.kind == Evaluation.kind:
        d = {
            k: v
            for k, v in d.items()
            if k not in ("returns", "components", "returns_std", "q_ratio", "q_pearson")
        }
    elif ev.kind == EpisodeEnd.kind:
        d = {"episode": d["episode"], "stage": d["stage"]}  # the rest is in `point`
    return StreamMessage(
        seq=ev.seq, kind=ev.kind, created_at=ev.created_at, data=d, point=point, status=status
    )


@kinds_router.get("/kinds", response_model=EventKindsOut)
def get_event_kinds() -> EventKindsOut:
    """The SSE event names of a run's stream, by the library's event class
    (``flexrl_core.events``): the page listens by these, never by its own copies."""
    return EventKindsOut(kinds=event_kinds(), end=STREAM_END)


MetricKind = Annotated[
    Literal["eval", "train"],
    Query(description="eval: the thesis's evaluations; train: every training episode"),
]


@router.get("/{run_id}/metrics", response_model=MetricsOut, responses={404: {}})
def get_metrics(
    run: RunDep,
    store: StoreDep,
    jobs: JobsDep,
    kind: MetricKind = "eval",
) -> MetricsOut:
    """A run's learning curve, aggregated across experiments at every point."""
    last_seq = jobs.progress.last_seq(run.id)  # before the metrics: a stream from here
    config = run.experiment_config()  # repeats at most what these already hold
    return MetricsOut(
        run_id=run.id,
        kind=kind,
        reward_components=list(config.task_spec().reward_components),
        experiments=run.experiments,
        stage_starts=[s.start_episode for s in config.build_curriculum().stages],
        last_seq=last_seq,
        points=curve_points(store, run.id, kind),
    )


@router.get(
    "/{run_id}/metrics.csv",
    response_class=PlainTextResponse,
    responses={200: {"content": {"text/csv": {}}}, 404: {}},
)
def get_metrics_csv(
    run: RunDep,
    store: StoreDep,
    kind: MetricKind = "eval",
) -> PlainTextResponse:
    """A run's learning curve as CSV (issue 13 item 9): one row per point, the same numbers
    as ``/metrics``. ``episode`` counts from 1, as the page plots it (the policy after N
    training episodes, ``flexrl_app.labels.episode_number``; issue 41 §15), and
    ``episode_index`` is the stored 0-based index."""
    config = run.experiment_config()
    comps = list(config.task_spec().reward_components)
    points = curve_points(store, run.id, kind)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    stat_names = ("mean", "std", "min", "max")
    extra = (
        ["critic_loss_mean", "preact_abs_mean", "saturated_mean"]
        if kind == "train"
        else ["q_ratio_mean", "q_pearson_mean"]
    )
    w.writerow(
        ["episode", "episode_index", "stage", "n"]
        + [f"return_{s}" for s in stat_names]
        + [f"{c}_{s}" for c in comps for s in stat_names]
        + extra
        + [f"return_experiment_{e}" for e in range(run.experiments)]
    )

    def num(v: float | None) -> str:
        return "" if v is None else repr(float(v))

    for p in points:
        row = [episode_number(p.episode), p.episode, p.stage, p.n]
        row += [num(getattr(p.value, s)) for s in stat_names]
        row += [num(getattr(c, s)) for c in p.components for s in stat_names]
        extras = (p.critic_loss, p.preact_abs, p.saturated) if kind == "train" else (
            p.q_ratio, p.q_pearson
        )  # fmt: skip
        row += [num(x.mean if x is not None else None) for x in extras]
        row += [num(v) for v in p.per_experiment]
        w.writerow(row)
    return PlainTextResponse(
        buf.getvalue(),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{run.id}-{kind}.csv"'},
    )


@router.get(
    "/{run_id}/stream",
    response_class=EventSourceResponse,
    responses={
        200: {"description": "text/event-stream of StreamMessage, then an `end` event"},
        404: {},
    },
)
async def stream(
    request: Request,
    run: RunDep,
    store: StoreDep,
    settings: SettingsDep,
    last_event_id: Annotated[int | None, Header(ge=0, description="resume after this seq")] = None,
    after: Annotated[int | None, Query(ge=0, description="as Last-Event-ID")] = None,
) -> AsyncIterable[ServerSentEvent]:
    """New events of the run (the kinds of ``/api/events/kinds``), each with its store
    sequence number as id; ends with ``end`` when the run is neither queued nor running."""
    seq = last_event_id if last_event_id is not None else (after or 0)
    while True:
        try:
            # status first, events second: whatever led to a final status is already in
            # the log when we read it, so ending after this batch loses nothing
            status = (await to_thread.run_sync(store.get_run, run.id)).status
            events = await to_thread.run_sync(store.events_after, run.id, seq, _BATCH)
        except StoreError:  # deleted while we streamed
            yield ServerSentEvent(event=STREAM_END, data={"status": None})
            return
        for ev in events:
            seq = ev.seq
            yield ServerSentEvent(data=message(ev), event=ev.kind, id=str(ev.seq))
        if len(events) == _BATCH:
            continue  # catching up: read on without waiting
        if status not in ("queued", "running") or request.app.state.closing.is_set():
            # (closing: the server stops; an open stream would hold its shutdown up)
            yield ServerSentEvent(event=STREAM_END, data={"status": status})
            return
        await asyncio.sleep(settings.stream_poll_s)


# -- several runs' curves at once (issue 41 §3) ------------------------------------------------
curves_router = APIRouter(tags=["metrics"])
RunsQuery = Annotated[
    list[Annotated[str, Query(min_length=1, max_length=64)]],
    Query(min_length=1, max_length=50, description="run ids (or unique prefixes), one each"),
]


def _runs(store: RunStore, ids: list[str]) -> list[RunRecord]:
    out = []
    for rid in ids:
        try:
            out.append(store.get_run(rid))
        except StoreError as exc:
            raise HTTPException(404, str(exc)) from None
    return out


def _curve_rows(store: RunStore, runs: list[RunRecord], kind: str) -> list[list[Any]]:
    rows = []
    for run in runs:
        for p in curve_points(store, run.id, kind):
            v = p.value
            rows.append([run.id, run.name, episode_number(p.episode), p.episode, p.stage, p.n,
                         v.mean, v.std, v.min, v.max])  # fmt: skip
    return rows


CURVE_COLUMNS = ["run_id", "run_name", "episode", "episode_index", "stage", "n"]
CURVE_COLUMNS += ["return_mean", "return_std", "return_min", "return_max"]


@curves_router.get(
    "/api/curves.csv",
    response_class=PlainTextResponse,
    responses={200: {"content": {"text/csv": {}}}, 404: {}},
)
def curves_csv(store: StoreDep, run: RunsQuery, kind: MetricKind = "eval") -> PlainTextResponse:
    """The learning curves of several runs in one table, a row per run and point (the
    page's ticked runs): ``episode`` counts from 1, statistics across experiments."""
    runs = _runs(store, run)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CURVE_COLUMNS)
    for row in _curve_rows(store, runs, kind):
        w.writerow(["" if x is None else x for x in row])
    return PlainTextResponse(
        buf.getvalue(),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="curves-{kind}.csv"'},
    )


@curves_router.get(
    "/api/curves.html",
    response_class=HTMLResponse,
    responses={200: {"content": {"text/html": {}}}, 404: {}},
)
def curves_html(store: StoreDep, run: RunsQuery, kind: MetricKind = "eval") -> HTMLResponse:
    """The same curves as one self-contained HTML file, as the study reports are:
    plotly.js inlined, so it opens from disk with no network."""
    import plotly.graph_objects as go
    import plotly.io as pio

    from flexrl_core.studies.report import COLORS, add_band

    runs = _runs(store, run)
    fig = go.Figure()
    last = 0
    for k, r in enumerate(runs):  # each run drawn as a study report draws a variant
        pts = curve_points(store, r.id, kind)
        mean = [p.value.mean for p in pts]
        spread = [p.value.std or 0.0 for p in pts]
        band = {
            "mean": mean,
            "low": [None if m is None else m - d for m, d in zip(mean, spread, strict=True)],
            "high": [None if m is None else m + d for m, d in zip(mean, spread, strict=True)],
        }
        x = [episode_number(p.episode) for p in pts]
        last = max([last, *x])
        add_band(fig, x, band, f"{r.name} ({r.id})", COLORS[k % len(COLORS)], True)
    what = "evaluation return" if kind == "eval" else "training return"
    fig.update_layout(
        title=f"{what}: mean ± std over experiments, {len(runs)} runs",
        xaxis_title="training episodes completed",
        xaxis={"tickformat": "d", **({"dtick": 1} if last <= 10 else {})},  # whole episodes
        template="plotly_white",
        yaxis_title=f"{what} [Σ reward per episode]",
    )
    page = pio.to_html(fig, include_plotlyjs=True, full_html=True)
    return HTMLResponse(
        page, headers={"Content-Disposition": f'attachment; filename="curves-{kind}.html"'}
    )
