"""The HTTP API with FastAPI's TestClient: every route, bad input (422 naming the field,
404 for unknown runs), streams that end, aggregation checked against numpy, surfaces
against the agent's own outputs, the token rule, host checks, and the API answering
while a job trains."""

from __future__ import annotations

import csv
import io
import json
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import TWIN_CURRICULUM  # tests/ is on sys.path (rootdir conftest)
from fastapi.testclient import TestClient

from flexrl_app.main import create_app
from flexrl_app.settings import LOOPBACK_NAMES, Settings, is_loopback, make_settings
from flexrl_core.config import ExperimentConfig
from flexrl_core.presets import presets
from flexrl_core.store import RunStore
from flexrl_core.tasks import task_names

TINY = dict(
    task="pendulum",
    experiments=2,
    episodes=4,
    episode_steps=20,
    actor_hidden=8,
    critic_hidden=8,
    critic_column_hidden=8,
    batch_size=8,
    eval_starts=2,
    eval_interval=2,
    device="cpu",
)
# Two reward components and a two-stage curriculum (thesis Table 2, for twin pendulums).
TWIN = {**TINY, "task": "twin_pendulums", "experiments": 3, "episodes": 6,
        "curriculum": TWIN_CURRICULUM}  # fmt: skip


def settings_for(data: Path, **kw) -> Settings:
    return Settings(data_dir=data, viewer_port=None, trusted_hosts=None, **kw)


def wait_status(client: TestClient, run_id: str, statuses, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        run = client.get(f"/api/runs/{run_id}").json()
        if run["status"] in statuses:
            return run
        if time.monotonic() > deadline:
            raise AssertionError(f"run {run_id} is {run['status']}, not {statuses}")
        time.sleep(0.05)


def read_sse(text: str) -> list[dict]:
    """Parse an event-stream body into {event, id, data} dicts."""
    events = []
    for block in text.strip().split("\n\n"):
        ev: dict = {}
        for line in block.splitlines():
            if line.startswith(":"):
                continue
            key, _, value = line.partition(": ")
            ev[key] = json.loads(value) if key == "data" else value
        if ev:
            events.append(ev)
    return events


def locs(response) -> list[list]:
    return [e["loc"] for e in response.json()["detail"]]


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(settings_for(tmp_path))) as c:
        yield c


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A client over a data folder holding one finished two-stage twin-pendulum run."""
    data = tmp_path_factory.mktemp("api-data")
    with TestClient(create_app(settings_for(data))) as c:
        r = c.post("/api/runs", json={"config": TWIN, "name": "twins"})
        assert r.status_code == 201, r.text
        run = wait_status(c, r.json()["id"], ("finished",))
        yield c, run, data


# -- health, tasks, presets, config ---------------------------------------------------------
def test_health(client, tmp_path):
    h = client.get("/api/health").json()
    assert h["status"] == "ok"
    assert (h["running"], h["queued"], h["max_jobs"]) == (0, 0, 1)
    assert h["viewer"] is False and h["auth_required"] is False
    assert h["data_dir"] == str(tmp_path)


def test_tasks_name_their_entries_and_reward_components(client):
    tasks = {t["spec"]["name"]: t for t in client.get("/api/tasks").json()}
    assert set(tasks) == set(task_names())
    tc = tasks["two_cartpoles"]
    assert tc["spec"]["reward_components"] == ["cart1", "cart2"]
    assert tc["spec"]["observation_names"][0] == "cart1/x"
    assert tc["spec"]["action_names"] == ["cart1/force", "cart2/force"]
    assert tc["units"]["cart1/x"] == "m" and tc["units"]["cart1/pole_ang_vel"] == "rad/s"
    assert tc["entry_ranges"]["cart1/pole_cos"] == [-1.0, 1.0]
    assert client.get("/api/tasks/pendulum").json()["units"]["pole/torque"] == "N·m"
    reacher = client.get("/api/tasks/reacher").json()["units"]  # a scale, not a value (§17)
    assert reacher["inner/tip_dx"] == "× 0.16 m" and reacher["inner/angle"] == "rad"
    assert client.get("/api/tasks/nope").status_code == 404
    # issue 38: families by name, a slash in the path
    walker = client.get("/api/tasks/dmc/walker-walk").json()
    assert walker["action_scales"]["right_hip"] == [100.0, "N·m"]
    assert walker["units"]["velocity/right_hip"] == "rad/s"
    double = client.get("/api/tasks/gym/InvertedDoublePendulum-v5")
    assert double.status_code == 200, double.text
    assert double.json()["spec"]["observation_names"][0] == "obs/0"
    refused = client.get("/api/tasks/gym/CartPole-v1")
    assert refused.status_code == 404 and "Discrete" in refused.json()["detail"]


def test_presets_carry_configs_and_their_curriculum_tables(client):
    listed = {p["name"]: p for p in client.get("/api/presets").json()}
    assert list(listed) == list(presets())
    flexible = client.get("/api/presets/two-cartpoles-flexible").json()
    assert flexible["config"]["episodes"] == 500
    # thesis Table 2: cart 1's five states and its force first, then everything
    assert flexible["stages"][0] == {
        "start_episode": 0,
        "states": [1, 1, 1, 0, 0, 0, 1, 1, 0, 0],
        "actions": [1, 0],
    }
    assert flexible["stages"][1]["start_episode"] == 50
    assert listed["two-cartpoles-ddpg"]["stages"] == [
        {"start_episode": 0, "states": [1] * 10, "actions": [1, 1]}
    ]
    assert client.get("/api/presets/nope").status_code == 404


def test_config_schema_serves_the_library_defaults_and_descriptions(client):
    schema = client.get("/api/config/schema").json()
    defaults = ExperimentConfig().model_dump()
    props = schema["properties"]
    assert set(props) == set(defaults)
    for name, prop in props.items():
        assert prop.get("default") == defaults[name], name
        assert prop.get("description"), f"{name} has no description"
    assert "Table 4" in props["batch_size"]["description"]


def test_config_validate_names_the_field(client):
    ok = client.post("/api/config/validate", json=TINY)
    assert ok.status_code == 200 and ok.json()["episodes"] == 4
    bad = client.post("/api/config/validate", json={**TINY, "gamma": 2})
    assert bad.status_code == 422 and locs(bad) == [["body", "gamma"]]
    bad = client.post("/api/config/validate", json={**TINY, "episodes": True})  # was 1 episode
    assert locs(bad) == [["body", "episodes"]] and "not a boolean" in bad.json()["detail"][0]["msg"]
    bad = client.post("/api/config/validate", json={**TINY, "noise_sigmas": [[True]]})
    assert (
        locs(bad) == [["body", "noise_sigmas"]] and "not booleans" in bad.json()["detail"][0]["msg"]
    )
    bad = client.post("/api/config/validate", json={**TINY, "task": "nope"})
    assert locs(bad) == [["body", "task"]]
    assert "known tasks" in bad.json()["detail"][0]["msg"]


def test_config_validate_reports_every_problem_at_once(client):
    """Issue 13 item 3: a bad field no longer hides a stage's problem, and every bad
    stage is named, each at its own row."""
    stages = [
        {"start_episode": 0, "states": [1, 1, 0], "actions": [1]},
        {"start_episode": 2, "states": [1, 0, 1], "actions": [1]},  # closes pole/sin
        {"start_episode": 3, "states": [1, 1, 1], "actions": [0]},  # controls no action
    ]
    body = {**TINY, "experiments": 0, "gamma": 2, "curriculum": stages}
    r = client.post("/api/config/validate", json=body)
    assert r.status_code == 422
    got = locs(r)
    assert ["body", "experiments"] in got and ["body", "gamma"] in got
    assert ["body", "curriculum", 1] in got and ["body", "curriculum", 2] in got, got
    msgs = {tuple(p["loc"]): p["msg"] for p in r.json()["detail"]}
    assert "closes pole/sin" in msgs[("body", "curriculum", 1)]
    assert "controls no action" in msgs[("body", "curriculum", 2)]
    assert len(got) == len({tuple(x) for x in got})  # each problem once
    # a stage check against a field that is itself wrong is not reported
    late = [{"start_episode": 0}, {"start_episode": 50}]
    r = client.post("/api/config/validate", json={**TINY, "episodes": -1, "curriculum": late})
    assert locs(r) == [["body", "episodes"]], r.json()
    # issue 41 §11: an unknown entry in stage 0 no longer hides stage 1's own problem
    hidden = [
        {"start_episode": 0, "states": ["pole/nope"], "actions": ["*"]},
        {"start_episode": 2, "states": ["*"], "actions": [0]},  # controls no action
    ]
    r = client.post("/api/config/validate", json={**TINY, "curriculum": hidden})
    msgs = {tuple(p["loc"]): p["msg"] for p in r.json()["detail"]}
    assert "pole/nope" in msgs[("body", "curriculum", 0)], msgs
    assert "controls no action" in msgs[("body", "curriculum", 1)], msgs
    # a valid body still validates
    ok = client.post("/api/config/validate", json={**TINY, "curriculum": stages[:1]})
    assert ok.status_code == 200, ok.text


# -- creating runs ----------------------------------------------------------------------------
def test_create_from_a_preset_with_overrides_trains_and_lists(client):
    overrides = {k: v for k, v in TINY.items() if k != "task"}
    r = client.post("/api/runs", json={"preset": "pendulum-quick", "overrides": overrides})
    assert r.status_code == 201, r.text
    run = r.json()
    assert r.headers["location"] == f"/api/runs/{run['id']}"
    assert run["status"] in ("queued", "running") and run["job"] in ("queued", "running")
    assert run["name"] == "pendulum-quick" and run["config"]["actor_lr"] == 1e-3  # preset's
    assert run["config"]["episodes"] == 4  # override
    done = wait_status(client, run["id"], ("finished",))
    assert done["episodes_done"] == 4 and done["progress"]["fraction"] == 1.0
    assert done["job"] is None and done["resumable"] is False
    assert done["latest_evaluation"]["episode"] == 3
    assert [r["id"] for r in client.get("/api/runs").json()] == [run["id"]]
    assert client.get("/api/runs", params={"status": "finished"}).json()[0]["id"] == run["id"]
    assert client.get("/api/runs", params={"status": "running"}).json() == []
    assert client.get("/api/runs", params={"status": "bogus"}).status_code == 422
    assert client.get(f"/api/runs/{run['id'][:4]}").json()["id"] == run["id"]  # a prefix


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"config": {**TINY, "episodes": 0}}, ["body", "config", "episodes"]),
        ({"config": {**TINY, "gamma": "high"}}, ["body", "config", "gamma"]),
        ({"config": {**TINY, "learning_rate": 1}}, ["body", "config", "learning_rate"]),
        ({"config": {**TINY, "task": "nope"}}, ["body", "config", "task"]),
        (
            {"config": {**TINY, "curriculum": [{"start_episode": 0}, {"start_episode": 9}]}},
            ["body", "config", "curriculum", 1],
        ),
        (
            {"config": {**TINY, "curriculum": [{"start_episode": 0, "states": ["nope/*"]}]}},
            ["body", "config", "curriculum", 0],
        ),
        ({"config": {**TINY, "algorithm": "decentralized"}}, ["body", "config", "algorithm"]),
        ({"preset": "nope"}, ["body", "preset"]),
        (
            {"preset": "pendulum-quick", "overrides": {"episodes": -1}},
            ["body", "overrides", "episodes"],
        ),
        ({"preset": "pendulum-quick", "overrides": {"gama": 1}}, ["body", "overrides", "gama"]),
        ({}, ["body"]),
        ({"preset": "pendulum-quick", "config": TINY}, ["body"]),
        ({"config": TINY, "bogus": 1}, ["body", "bogus"]),
    ],
)  # fmt: skip
def test_bad_run_configs_are_422_naming_the_field(client, body, loc):
    r = client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    assert loc in locs(r), r.json()
    assert all(not e["msg"].startswith("Value error,") for e in r.json()["detail"])
    assert client.get("/api/runs").json() == []  # nothing was created


def test_cuda_without_cuda_is_refused_at_the_field(client):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    r = client.post("/api/runs", json={"config": {**TINY, "device": "cuda"}})
    assert r.status_code == 422 and locs(r) == [["body", "config", "device"]]


def test_bodies_that_are_not_json_objects_are_422(client):
    r = client.post("/api/runs", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert client.post("/api/runs", json=[1, 2]).status_code == 422
    assert client.post("/api/config/validate", json="x").status_code == 422


# -- unknown runs and bad path parameters -------------------------------------------------------
@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("get", "/api/runs/{id}"),
        ("get", "/api/runs/{id}/metrics"),
        ("get", "/api/runs/{id}/stream"),
        ("get", "/api/runs/{id}/checkpoints"),
        ("get", "/api/runs/{id}/checkpoints/latest/rollout"),
        ("post", "/api/runs/{id}/cancel"),
        ("post", "/api/runs/{id}/resume"),
        ("delete", "/api/runs/{id}"),
    ],
)
def test_unknown_runs_are_404_and_bad_ids_422(client, method, path):
    assert getattr(client, method)(path.format(id="deadbeef")).status_code == 404
    assert getattr(client, method)(path.format(id="a%20b")).status_code == 422
    r = client.post(
        "/api/runs/deadbeef/checkpoints/latest/surface", json={"x": "pole/cos", "y": "pole/sin"}
    )
    assert r.status_code == 404


def test_no_path_reaches_outside_the_served_folders(client, tmp_path):
    (tmp_path / "secret.txt").write_text("no")
    for path in (
        "/static/../flexrl.db",
        "/static/%2e%2e/%2e%2e/pyproject.toml",
        "/static/..%2fpyproject.toml",
        "/assets/../pyproject.toml",
        f"/static/{tmp_path}/secret.txt",
    ):
        r = client.get(path)
        assert r.status_code == 404, path
        assert b"[project]" not in r.content and r.content != b"no"


# -- metrics and streams -------------------------------------------------------------------------
def stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": v.mean(), "std": v.std(), "min": v.min(), "max": v.max()}


def assert_stats(got: dict, want: dict) -> None:
    for k in ("mean", "std", "min", "max"):
        assert got[k] == pytest.approx(want[k], rel=1e-9, abs=1e-12), k


def test_metrics_aggregate_across_experiments_and_components(trained):
    client, run, data = trained
    with RunStore(data) as store:
        rows = store.metrics(run["id"], "eval")
        train_rows = store.metrics(run["id"], "train")
    m = client.get(f"/api/runs/{run['id']}/metrics").json()
    assert m["kind"] == "eval" and m["reward_components"] == ["p1", "p2"]
    assert m["experiments"] == 3 and m["stage_starts"] == [0, 2]
    episodes = sorted({r.episode for r in rows})
    assert [p["episode"] for p in m["points"]] == episodes
    for point in m["points"]:
        mine = sorted(
            (r for r in rows if r.episode == point["episode"]), key=lambda r: r.experiment
        )
        assert point["n"] == 3 and point["per_experiment"] == [r.value for r in mine]
        assert point["stage"] == mine[0].stage
        assert_stats(point["value"], stats([r.value for r in mine]))
        for c in range(2):
            assert_stats(point["components"][c], stats([r.components[c] for r in mine]))
    # stage 0 controls pole 1 only: pole 2's... the stage switch shows in the points
    assert {p["stage"] for p in m["points"]} == {0, 1}

    t = client.get(f"/api/runs/{run['id']}/metrics", params={"kind": "train"}).json()
    assert [p["episode"] for p in t["points"]] == list(range(6))
    first = [r for r in train_rows if r.episode == 0]
    assert_stats(t["points"][0]["critic_loss"], stats([r.critic_loss for r in first]))
    assert client.get(f"/api/runs/{run['id']}/metrics", params={"kind": "x"}).status_code == 422


def test_training_points_carry_the_actors_saturation(trained):
    """Issue 10: the per-episode pre-tanh magnitude and saturated fraction each
    EpisodeEnd records reach the curves, aggregated across experiments like a return."""
    client, run, data = trained
    with RunStore(data) as store:
        ends = {
            e.data["episode"]: e.data for e in store.events_after(run["id"]) if e.kind == "episode"
        }
    t = client.get(f"/api/runs/{run['id']}/metrics", params={"kind": "train"}).json()
    for point in t["points"]:
        stored = ends[point["episode"]]
        assert len(stored["preact_abs"]) == 3
        assert_stats(point["preact_abs"], stats(stored["preact_abs"]))
        assert_stats(point["saturated"], stats(stored["saturated"]))
        assert 0 <= point["saturated"]["min"] <= point["saturated"]["max"] <= 1
    assert t["points"][0]["preact_abs"]["mean"] > 0
    e = client.get(f"/api/runs/{run['id']}/metrics").json()
    assert all(p["preact_abs"] is None for p in e["points"])  # evaluations: not recorded


def test_a_runs_curves_download_as_csv(trained):
    client, run, data = trained
    with RunStore(data) as store:
        rows = store.metrics(run["id"], "eval")
    r = client.get(f"/api/runs/{run['id']}/metrics.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert f"{run['id']}-eval.csv" in r.headers["content-disposition"]
    table = list(csv.DictReader(io.StringIO(r.text)))
    assert [int(row["episode_index"]) for row in table] == sorted({r.episode for r in rows})
    for row in table:
        mine = sorted(
            (m for m in rows if m.episode == int(row["episode_index"])), key=lambda m: m.experiment
        )
        assert int(row["episode"]) == int(row["episode_index"]) + 1  # as the page: from 1
        assert float(row["return_mean"]) == pytest.approx(np.mean([m.value for m in mine]))
        assert float(row["p2_max"]) == pytest.approx(max(m.components[1] for m in mine))
        assert [float(row[f"return_experiment_{k}"]) for k in range(3)] == pytest.approx(
            [m.value for m in mine]
        )
    train = client.get(f"/api/runs/{run['id']}/metrics.csv", params={"kind": "train"})
    header = train.text.splitlines()[0].split(",")
    assert {"critic_loss_mean", "preact_abs_mean", "saturated_mean"} <= set(header)
    assert len(train.text.splitlines()) == 1 + 6
    assert client.get("/api/runs/nope/metrics.csv").status_code == 404


def test_stream_of_a_finished_run_replays_its_events_and_ends(trained):
    client, run, _ = trained
    r = client.get(f"/api/runs/{run['id']}/stream")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/event-stream")
    events = read_sse(r.text)
    assert events[-1] == {"event": "end", "data": {"status": "finished"}}
    ids = [int(e["id"]) for e in events[:-1]]
    assert ids == list(range(1, len(ids) + 1))  # the store's sequence numbers, in order
    kinds = [e["event"] for e in events]
    assert {"started", "episode", "evaluation", "stage", "checkpoint", "ended"} <= set(kinds)
    evaluation = next(e for e in events if e["event"] == "evaluation")["data"]
    assert evaluation["point"]["n"] == 3 and len(evaluation["point"]["components"]) == 2
    # the stream's points are the metrics route's points
    m = client.get(f"/api/runs/{run['id']}/metrics").json()
    streamed = [e["data"]["point"] for e in events if e["event"] == "evaluation"]
    assert streamed == m["points"]

    # resumable: Last-Event-ID (or ?after=) gives exactly what followed
    after = ids[len(ids) // 2]
    rest = read_sse(
        client.get(f"/api/runs/{run['id']}/stream", headers={"Last-Event-ID": str(after)}).text
    )
    assert [int(e["id"]) for e in rest[:-1]] == ids[ids.index(after) + 1 :]
    rest = read_sse(client.get(f"/api/runs/{run['id']}/stream", params={"after": ids[-1]}).text)
    assert rest == [{"event": "end", "data": {"status": "finished"}}]
    bad = client.get(f"/api/runs/{run['id']}/stream", headers={"Last-Event-ID": "x"})
    assert bad.status_code == 422


def test_stream_of_a_training_run_delivers_new_points_live_and_ends(client):
    run = client.post("/api/runs", json={"config": {**TINY, "episodes": 8}}).json()
    with client.stream("GET", f"/api/runs/{run['id']}/stream") as r:
        text = "".join(r.iter_text())
    events = read_sse(text)
    assert events[-1]["data"]["status"] == "finished"
    statuses = [e["data"]["status"] for e in events if e.get("event") == "status"]
    assert statuses[:2] == ["queued", "running"]  # it was watched from before it started
    assert [e["data"]["point"]["episode"] for e in events if e.get("event") == "evaluation"] == [
        1, 3, 5, 7,
    ]  # fmt: skip


# -- cancel, resume, delete ------------------------------------------------------------------------
def test_cancel_resume_and_delete(client, tmp_path):
    run = client.post("/api/runs", json={"config": {**TINY, "episodes": 300}}).json()
    deadline = time.monotonic() + 60
    while client.get(f"/api/runs/{run['id']}").json()["episodes_done"] < 3:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert client.delete(f"/api/runs/{run['id']}").status_code == 409  # training
    assert client.post(f"/api/runs/{run['id']}/resume").status_code == 409  # running here
    r = client.post(f"/api/runs/{run['id']}/cancel")
    assert r.status_code == 202 and r.json()["action"] == "stopping"
    stopped = wait_status(client, run["id"], ("cancelled",), timeout=10)
    assert 3 <= stopped["episodes_done"] < 300
    assert stopped["resumable"] is True
    assert client.post(f"/api/runs/{run['id']}/cancel").status_code == 409  # nothing to stop

    r = client.post(f"/api/runs/{run['id']}/resume")
    assert r.status_code == 202 and r.json()["action"] == "queued"
    assert r.json()["run"]["status"] in ("queued", "running")
    running = wait_status(client, run["id"], ("running",))
    assert running["progress"]["episodes_done"] >= stopped["episodes_done"]
    client.post(f"/api/runs/{run['id']}/cancel")
    wait_status(client, run["id"], ("cancelled",), timeout=10)
    # the metrics are continuous across the resume: every episode once
    train = client.get(f"/api/runs/{run['id']}/metrics", params={"kind": "train"}).json()
    done = client.get(f"/api/runs/{run['id']}").json()["episodes_done"]
    assert [p["episode"] for p in train["points"]] == list(range(done))

    folder = tmp_path / "checkpoints" / run["id"]
    assert any(folder.iterdir())
    assert client.delete(f"/api/runs/{run['id']}").status_code == 204
    assert not folder.exists()
    assert client.get(f"/api/runs/{run['id']}").status_code == 404
    assert client.get("/api/runs").json() == []


def test_a_queued_run_can_be_cancelled_or_deleted(client):
    first = client.post("/api/runs", json={"config": {**TINY, "episodes": 300}}).json()
    second = client.post("/api/runs", json={"config": TINY}).json()
    third = client.post("/api/runs", json={"config": TINY}).json()
    assert client.get(f"/api/runs/{second['id']}").json()["job"] == "queued"
    h = client.get("/api/health").json()
    assert (h["running"], h["queued"]) == (1, 2)
    r = client.post(f"/api/runs/{second['id']}/cancel")
    assert r.json()["action"] == "dequeued" and r.json()["run"]["status"] == "cancelled"
    whole = client.delete(f"/api/runs/{third['id'][:5]}")  # a prefix reads, never deletes
    assert whole.status_code == 400 and third["id"] in whole.json()["detail"]
    assert client.get(f"/api/runs/{third['id']}").status_code == 200
    assert client.delete(f"/api/runs/{third['id']}").status_code == 204
    assert client.delete(f"/api/runs/{third['id']}").status_code == 404  # gone
    # and /docs says so, where the reading routes say a prefix will do
    paths = client.get("/openapi.json").json()["paths"]["/api/runs/{run_id}"]
    said = {m: paths[m]["parameters"][0]["description"] for m in ("get", "delete")}
    assert "prefix" in said["get"] and "whole id" in said["delete"]
    client.post(f"/api/runs/{first['id']}/cancel")
    wait_status(client, first["id"], ("cancelled",), timeout=10)
    assert client.get(f"/api/runs/{second['id']}").json()["episodes_done"] == 0


# -- checkpoints, rollouts, surfaces ------------------------------------------------------------
def test_checkpoints_are_listed_with_labels(trained):
    client, run, _ = trained
    cks = client.get(f"/api/runs/{run['id']}/checkpoints").json()
    tags = {c["tag"]: c for c in cks}
    assert {"latest", "stage-0-end", "stage-1-end"} <= set(tags)
    assert tags["stage-0-end"]["episode"] == 1 and tags["stage-0-end"]["stage"] == 0
    # episode is the 0-based index of the last trained episode; labels count from 1
    assert tags["stage-0-end"]["label"] == "end of stage 0 (episode 2)"
    assert "path" not in tags["latest"]  # no file system paths leave the server


def test_rollout_is_named_and_shaped(trained):
    client, run, _ = trained
    url = f"/api/runs/{run['id']}/checkpoints/stage-0-end/rollout"
    r = client.get(url, params={"experiment": 2, "seed": 7})
    assert r.status_code == 200, r.text
    ro = r.json()
    assert ro["stage"] == 0 and ro["experiment"] == 2 and ro["checkpoint"] == "stage-0-end"
    assert ro["observation_names"][0] == "p1/cos" and ro["reward_components"] == ["p1", "p2"]
    T = 20
    assert len(ro["states"]) == T + 1 and len(ro["states"][0]) == 6
    assert len(ro["actions"]) == T and len(ro["components"]) == T
    assert ro["time"][-1] == pytest.approx(T * 0.05)
    assert all(a[1] == 0 for a in ro["actions"])  # stage 0 does not control pole 2
    assert ro["total_return"] == pytest.approx(sum(ro["rewards"]))
    assert ro["component_returns"] == pytest.approx(np.sum(ro["components"], axis=0).tolist())
    again = client.get(url, params={"experiment": 2, "seed": 7}).json()
    assert again["states"] == ro["states"]  # same seed, same episode
    assert len(client.get(url, params={"steps": 5}).json()["rewards"]) == 5

    missing = client.get(url, params={"experiment": 3})  # the run has 3: a missing part
    assert missing.status_code == 404 and "no experiment 3" in missing.json()["detail"]
    assert client.get(url, params={"seed": -1}).status_code == 422
    assert client.get(url, params={"steps": 10**6}).status_code == 422
    assert client.get(f"/api/runs/{run['id']}/checkpoints/stage-9-end/rollout").status_code == 404
    assert client.get(f"/api/runs/{run['id']}/checkpoints/a%20b/rollout").status_code == 422


def _mlp(x: np.ndarray, weights: list[np.ndarray], biases: list[np.ndarray], slope: float):
    """A column of the thesis's networks by hand: leaky-ReLU hidden layers, linear out."""
    h = x
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        h = h @ w + b.reshape(-1)
        if i < len(weights) - 1:
            h = np.where(h > 0, h, slope * h)
    return h


def _column(sd: dict, net: str, learner: int, column: int) -> tuple[list, list]:
    """One column's layers from a checkpoint's ``learners`` state: (P, C, in, out) each."""
    n = sum(1 for k in sd[net] if k.startswith("net.weights."))
    assert n == 4  # TINY: three hidden layers and the output
    weights = [sd[net][f"net.weights.{i}"][learner, column].numpy() for i in range(n)]
    biases = [sd[net][f"net.biases.{i}"][learner, column].numpy() for i in range(n)]
    return weights, biases


def test_surfaces_equal_a_hand_computed_network_from_the_checkpoint(trained):
    """The oracle is independent of the code under test: the checkpoint's weights read from
    the file, and the actor (tanh of each column, scaled to ±5 N·m) and the single critic
    (states and normalised actions at the input) evaluated with numpy."""
    client, run, data = trained
    url = f"/api/runs/{run['id']}/checkpoints/stage-1-end/surface"
    body = {"kind": "actor", "experiment": 1, "x": "p1/cos", "y": "p1/ang_vel",
            "action": "p2/torque", "fixed": {"p2/cos": -1.0}, "grid": 7}  # fmt: skip
    r = client.post(url, json=body)
    assert r.status_code == 200, r.text
    s = r.json()
    with RunStore(data) as store:
        sd = store.load_checkpoint(store.checkpoint(run["id"], "stage-1-end"))["learners"]
    config = ExperimentConfig(**TWIN)
    names = list(config.task_spec().observation_names)
    X, Y = np.meshgrid(s["x_values"], s["y_values"])
    states = np.zeros((X.size, 6))
    states[:, names.index("p1/cos")] = X.ravel()
    states[:, names.index("p1/ang_vel")] = Y.ravel()
    states[:, names.index("p2/cos")] = -1.0
    # stage 1 opens everything; experiment 1 is learner 1, p2/torque is column 1's output
    w, b = _column(sd, "actor", 1, 1)
    want = 5.0 * np.tanh(_mlp(states, w, b, config.leaky_slope))[:, 0]
    np.testing.assert_allclose(np.asarray(s["z"]).ravel(), want, rtol=1e-4, atol=1e-5)
    assert np.ptp(want) > 1e-4  # pole 2's column learned in stage 1: not a flat zero
    assert len(s["x_values"]) == 7 and len(s["y_values"]) == 7
    assert s["z_bounds"] == [-5.0, 5.0] and s["stage"] == 1 and s["fixed"]["p2/cos"] == -1.0

    critic = {"kind": "critic", "x": "p1/cos", "y": "p2/torque", "grid": 5,
              "held_actions": ["p1/torque"], "fixed_actions": {"p1/torque": 1.5}}  # fmt: skip
    s = client.post(url, json=critic).json()
    X, Y = np.meshgrid(s["x_values"], s["y_values"])
    inputs = np.zeros((X.size, 8))  # states, then the actions normalised to [-1, 1]
    inputs[:, names.index("p1/cos")] = X.ravel()
    inputs[:, 6] = 1.5 / 5.0
    inputs[:, 7] = Y.ravel() / 5.0
    w, b = _column(sd, "critic", 0, 0)
    want = _mlp(inputs, w, b, config.leaky_slope)[:, 0]
    np.testing.assert_allclose(np.asarray(s["z"]).ravel(), want, rtol=1e-4, atol=1e-5)
    assert s["z_name"] == "Q(s, a)" and s["y_values"] == pytest.approx(np.linspace(-5, 5, 5))
    assert np.ptp(want) > 1e-4  # a trained critic: the check is not against a constant
    assert s["z_bounds"][0] == 0.0 and s["z_bounds"][1] == pytest.approx(100.0)

    # stage 0 does not observe pole 2: its surface is flat along p2/cos, and says so
    s0 = client.post(
        f"/api/runs/{run['id']}/checkpoints/stage-0-end/surface",
        json={"x": "p1/cos", "y": "p2/cos", "grid": 5},
    ).json()
    assert s0["unobserved"] == ["p2/cos"]
    assert np.allclose(np.ptp(np.asarray(s0["z"]), axis=0), 0)


def test_a_difference_surface_is_this_checkpoint_minus_the_reference(trained):
    """Issue 13 item 7: ``reference`` gives z(checkpoint) − z(reference) on one grid,
    each checkpoint at its own stage (stage 0 does not control pole 2)."""
    client, run, _ = trained
    base = f"/api/runs/{run['id']}/checkpoints"
    for body in (
        {"kind": "actor", "x": "p1/cos", "y": "p2/ang_vel", "action": "p2/torque",
         "fixed": {"p1/sin": 0.5}, "grid": 6},
        {"kind": "critic", "x": "p1/cos", "y": "p2/torque", "grid": 5,
         "held_actions": ["p1/torque"], "fixed_actions": {"p1/torque": 1.0}},
    ):  # fmt: skip
        final = client.post(f"{base}/stage-1-end/surface", json=body).json()
        first = client.post(f"{base}/stage-0-end/surface", json=body).json()
        r = client.post(f"{base}/stage-1-end/surface", json={**body, "reference": "stage-0-end"})
        assert r.status_code == 200, r.text
        d = r.json()
        want = np.asarray(final["z"]) - np.asarray(first["z"])
        np.testing.assert_allclose(np.asarray(d["z"]), want, rtol=1e-6, atol=1e-7)
        assert np.ptp(want) > 1e-4  # stage 1 changed the policy / value: not a zero difference
        assert d["reference"] == "stage-0-end" and d["reference_stage"] == 0 and d["stage"] == 1
        assert d["z_name"] == "Δ " + final["z_name"]
        lo, hi = final["z_bounds"]
        assert d["z_bounds"] == pytest.approx([-(hi - lo), hi - lo])
    assert first["reference"] is None and first["reference_stage"] is None
    missing = client.post(
        f"{base}/latest/surface", json={"x": "p1/cos", "y": "p1/sin", "reference": "stage-7-end"}
    )
    assert missing.status_code == 422 and ["body", "reference"] in locs(missing), missing.text
    assert "stage-7-end" in missing.text
    body = {"x": "p1/cos", "y": "p1/sin", "reference": "a b"}
    bad = client.post(f"{base}/latest/surface", json=body)
    assert bad.status_code == 422 and ["body", "reference"] in locs(bad)


def test_slider_ranges_come_from_the_checkpoints_own_rollouts(trained):
    """Issue 13 item 4: the ranges span what the policy visits, from its rollouts."""
    client, run, _ = trained
    base = f"/api/runs/{run['id']}/checkpoints/stage-1-end"
    r = client.get(f"{base}/ranges", params={"experiment": 1})
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["seeds"] == [0, 1, 2] and got["checkpoint"] == "stage-1-end"
    visited = np.concatenate([
        client.get(f"{base}/rollout", params={"experiment": 1, "seed": k}).json()["states"]
        for k in got["seeds"]
    ])  # fmt: skip
    assert got["steps"] == len(visited)
    names = ["p1/cos", "p1/sin", "p2/cos", "p2/sin", "p1/ang_vel", "p2/ang_vel"]
    for i, name in enumerate(names):
        lo, hi = got["ranges"][name]
        vmin, vmax = visited[:, i].min(), visited[:, i].max()
        margin = max(0.1 * (vmax - vmin), 0.05)
        # (the test task declares no bounds; bounds are tested in test_inspection.py)
        assert (lo, hi) == pytest.approx((vmin - margin, vmax + margin)), name
    assert got["ranges"]["p1/torque"] == [-5.0, 5.0]
    assert client.get(f"{base}/ranges", params={"experiment": 3}).status_code == 404


def test_tasks_declare_angles_and_motor_gears(client):
    tasks = {t["spec"]["name"]: t for t in client.get("/api/tasks").json()}
    cart = tasks["cartpole"]
    assert cart["spec"]["angles"] == {"cart/pole_angle": ["cart/pole_cos", "cart/pole_sin"]}
    assert cart["units"]["cart/pole_angle"] == "rad"
    assert cart["entry_ranges"]["cart/pole_angle"] == pytest.approx([-np.pi, np.pi])
    assert cart["action_scales"] == {"cart/force": [10.0, "N"]}  # dm_control's gear 10
    assert tasks["pendulum"]["action_scales"] == {"pole/torque": [1.0, "N·m"]}


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"x": "nope", "y": "p1/cos"}, ["body", "x"]),
        ({"x": "p1/cos", "y": "p1/cos"}, ["body", "y"]),
        ({"x": "p1/cos", "y": "p1/torque"}, ["body", "y"]),  # an action on an actor axis
        ({"x": "p1/cos", "y": "p1/sin", "action": "p9/torque"}, ["body", "action"]),
        ({"x": "p1/cos", "y": "p1/sin", "fixed": {"zz": 1}}, ["body", "fixed", "zz"]),
        ({"x": "p1/cos", "y": "p1/sin", "grid": 1000}, ["body", "grid"]),
        ({"x": "p1/cos", "y": "p1/sin", "x_range": [1, 0]}, ["body", "x_range"]),
        ({"x": "p1/cos", "y": "p1/sin", "kind": "value"}, ["body", "kind"]),
        ({"x": "p1/cos"}, ["body", "y"]),
        (
            {"kind": "critic", "x": "p1/cos", "y": "p1/sin", "held_actions": ["x"]},
            ["body", "held_actions"],
        ),
    ],
)  # fmt: skip
def test_bad_surface_requests_are_422_naming_the_field(trained, body, loc):
    client, run, _ = trained
    r = client.post(f"/api/runs/{run['id']}/checkpoints/latest/surface", json=body)
    assert r.status_code == 422, r.text
    assert loc in locs(r), r.json()


def test_a_surface_of_a_missing_experiment_is_404(trained):
    client, run, _ = trained
    body = {"x": "p1/cos", "y": "p1/sin", "experiment": 3}
    r = client.post(f"/api/runs/{run['id']}/checkpoints/latest/surface", json=body)
    assert r.status_code == 404 and "no experiment 3" in r.json()["detail"], r.text


def test_non_finite_numbers_are_refused(trained):
    client, run, _ = trained
    r = client.post(
        f"/api/runs/{run['id']}/checkpoints/latest/surface",
        content=b'{"x": "p1/cos", "y": "p1/sin", "fixed": {"p2/cos": NaN}}',
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422


def test_a_server_start_picks_up_runs_a_crash_left_queued(tmp_path):
    with RunStore(tmp_path) as store:  # as a crashed server left it: queued, no job
        stranded = store.create_run(ExperimentConfig(**TINY), name="stranded")
    with TestClient(create_app(settings_for(tmp_path))) as c:
        assert c.get(f"/api/runs/{stranded.id}").json()["job"] in ("queued", "running")
        run = wait_status(c, stranded.id, ("finished",))
        assert run["episodes_done"] == TINY["episodes"]


# -- viewer, page, docs ------------------------------------------------------------------------
def test_viewer_url_is_null_when_disabled(client):
    assert client.get("/api/viewer").json() == {"url": None}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_viewer_url_is_the_real_one_even_when_its_port_was_busy(tmp_path):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        settings = Settings(data_dir=tmp_path, viewer_port=port, trusted_hosts=None)
        with TestClient(create_app(settings)) as c:
            url = c.get("/api/viewer").json()["url"]
            viewer = c.app.state.viewer
            assert url == viewer.url and url.startswith("http://127.0.0.1:")
            assert int(url.rsplit(":", 1)[1]) != port  # viser moved on; we report where
            import urllib.request

            with urllib.request.urlopen(url, timeout=10) as page:
                assert page.status == 200
    finally:
        busy.close()


def test_page_and_offline_assets(client):
    page = client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert '<script type="module" src="/static/js/main.js">' in page.text
    # issue 41 §16: plotly.js under its version's address, cached for good, sent gzipped
    from importlib.metadata import version

    versioned = f"/assets/plotly-{version('plotly')}.min.js"
    assert versioned in page.text and page.headers["cache-control"] == "no-cache"
    js = client.get(versioned)  # TestClient asks for gzip and inflates it
    assert js.status_code == 200 and js.content.startswith(b"/**\n* plotly.js")
    assert js.headers["content-encoding"] == "gzip"
    assert js.headers["cache-control"] == "public, max-age=31536000, immutable"
    wire = client.get(versioned, headers={"Accept-Encoding": "gzip"})
    assert int(wire.headers["content-length"]) < len(js.content) / 2  # 4.8 MB -> ~1.4 MB
    plain = client.get("/assets/plotly.min.js", headers={"Accept-Encoding": "identity"})
    assert plain.content == js.content and "content-encoding" not in plain.headers
    assert client.get("/assets/plotly-0.0.1.min.js").status_code == 404
    assert client.get("/static/style.css").status_code == 200
    static = Path(__file__).resolve().parent.parent / "static"
    # the page's scripts (main.js and the classic studies.js), then every ES module they
    # import (`import ... from "./x.js"` or a bare `import "./x.js"`): each is served
    todo = re.findall(r'<script[^>]*src="/static/js/([\w-]+\.js)"', page.text)
    assert "main.js" in todo and "studies.js" in todo
    served: set[str] = set()
    while todo:
        name = todo.pop()
        if name in served:
            continue
        r = client.get(f"/static/js/{name}")
        assert r.status_code == 200 and "javascript" in r.headers["content-type"], name
        served.add(name)
        todo += re.findall(r'^import\s+(?:[^;]*?from\s+)?"\./([\w-]+\.js)"', r.text, re.M)
    on_disk = {f.name for f in (static / "js").glob("*.js")}
    assert served == on_disk, on_disk ^ served  # no module left out, none unused
    for f in static.rglob("*"):
        if f.is_file():
            text = f.read_text()
            assert "http://" not in text and "https://" not in text, f
            assert "cdn" not in text.lower(), f


def test_openapi_documents_every_route(client):
    spec = client.get("/openapi.json").json()
    paths = set(spec["paths"])
    assert {
        "/api/health", "/api/tasks", "/api/tasks/{name}", "/api/presets", "/api/presets/{name}",
        "/api/config/schema", "/api/config/validate", "/api/runs", "/api/runs/{run_id}",
        "/api/runs/{run_id}/cancel", "/api/runs/{run_id}/resume", "/api/runs/{run_id}/metrics",
        "/api/runs/{run_id}/stream", "/api/runs/{run_id}/checkpoints",
        "/api/runs/{run_id}/checkpoints/{tag}/rollout",
        "/api/runs/{run_id}/checkpoints/{tag}/surface", "/api/viewer",
    } <= paths  # fmt: skip
    assert (
        "text/event-stream"
        in spec["paths"]["/api/runs/{run_id}/stream"]["get"]["responses"]["200"]["content"]
    )
    assert client.get("/docs").status_code == 200


def test_api_docs_are_served_offline(client):
    """/docs and /redoc load their scripts from this server, not from a CDN (issue 12.4);
    the browser test checks that /docs renders with no request leaving 127.0.0.1."""
    for page, assets in (
        ("/docs", ("/assets/docs/swagger-ui-bundle.js", "/assets/docs/swagger-ui.css")),
        ("/redoc", ("/assets/docs/redoc.standalone.js",)),
    ):
        html = client.get(page).text
        assert "/openapi.json" in html
        assert "http://" not in html and "https://" not in html, page
        for asset in (*assets, "/assets/docs/favicon.png"):
            assert asset in html
            r = client.get(asset)
            assert r.status_code == 200 and len(r.content) > 1000, asset
    assert "SwaggerUIBundle" in client.get("/assets/docs/swagger-ui-bundle.js").text
    assert "cdn.redoc.ly" not in client.get("/assets/docs/redoc.standalone.js").text
    assert client.get("/assets/docs/nope.js").status_code == 404


# -- security --------------------------------------------------------------------------------------
def test_a_token_guards_every_api_call(tmp_path):
    with TestClient(create_app(settings_for(tmp_path, token="s3cret"))) as c:
        assert c.get("/api/health").status_code == 401
        assert c.get("/api/runs").status_code == 401
        assert c.post("/api/runs", json={"config": TINY}).status_code == 401
        assert c.get("/api/runs", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/viewer").status_code == 401
        ok = c.get("/api/health", headers={"Authorization": "Bearer s3cret"})
        assert ok.status_code == 200 and ok.json()["auth_required"] is True
        assert c.get("/api/runs", params={"token": "s3cret"}).status_code == 200  # EventSource
        assert c.get("/").status_code == 200  # the page holds no data; it asks for the token
        assert c.get("/api/runs").headers.get("www-authenticate") == "Bearer"


def test_a_loopback_server_refuses_other_host_names(tmp_path):
    settings = Settings(data_dir=tmp_path, viewer_port=None, trusted_hosts=LOOPBACK_NAMES)
    app = create_app(settings)
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        assert c.get("/api/health").status_code == 200
    with TestClient(app, base_url="http://localhost:8000") as c:
        assert c.get("/api/health").status_code == 200
    with TestClient(app, base_url="http://evil.example:8000") as c:  # DNS rebinding
        assert c.get("/api/health").status_code == 400


def test_settings_apply_the_token_rule(tmp_path, monkeypatch):
    monkeypatch.delenv("FLEXRL_TOKEN", raising=False)
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    local = make_settings(tmp_path, max_jobs=1)
    assert local.token is None and local.trusted_hosts == LOOPBACK_NAMES
    public = make_settings(tmp_path, host="0.0.0.0", max_jobs=1)
    assert public.token and len(public.token) >= 24 and public.trusted_hosts is None
    assert public.viewer_host == "127.0.0.1"  # the viewer stays local unless asked
    assert f"?token={public.token}" in public.dashboard_url()
    monkeypatch.setenv("FLEXRL_TOKEN", "from-env")
    assert make_settings(tmp_path, host="0.0.0.0", max_jobs=1).token == "from-env"
    with pytest.raises(ValueError):
        make_settings(tmp_path, max_jobs=0)


# -- the serve command ------------------------------------------------------------------------
def test_serve_parser_and_light_import():
    import argparse

    from flexrl_app.serve import add_serve_parser, run_serve

    parser = argparse.ArgumentParser(prog="flexrl")
    sub = parser.add_subparsers(dest="command")
    add_serve_parser(sub)
    args = parser.parse_args(["serve", "--port", "9000", "--max-jobs", "2", "--no-viewer"])
    assert (args.host, args.port, args.viewer_port, args.max_jobs) == ("127.0.0.1", 9000, 8080, 2)
    assert args.no_viewer and args.func is run_serve
    with pytest.raises(SystemExit):
        parser.parse_args(["serve", "--max-jobs", "0"])
    # flexrl_core.cli may import flexrl_app.serve to register the command: it must stay light
    heavy = ("torch", "fastapi", "uvicorn", "viser")
    code = f"import sys, flexrl_app.serve; print(sorted(m for m in {heavy} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_api_app_does_not_import_viser():
    """The routes never pull in the 3D viewer (viser is heavy): it is imported only when
    the lifespan starts one (flexrl_app.deps.open_viewer)."""
    code = (
        "import sys, flexrl_app.main, flexrl_app.routes.checkpoints; "
        "print('viser' in sys.modules, 'flexrl_app.viewer' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False", out.stdout + out.stderr


def test_event_kinds_come_from_the_library(client):
    from flexrl_core import events

    got = client.get("/api/events/kinds").json()
    assert got["kinds"]["EpisodeEnd"] == events.EpisodeEnd.kind == "episode"
    assert got["kinds"] == {cls.__name__: cls.kind for cls in events.EVENT_TYPES}
    assert got["end"] == "end" and "end" not in got["kinds"].values()
    assert len(set(got["kinds"].values())) == len(got["kinds"])  # no two classes share one


def test_response_records_are_derived_from_the_library_records():
    from flexrl_app.schemas import CheckpointOut, SurfaceOut
    from flexrl_core.inspection import Surface
    from flexrl_core.store import CheckpointRecord

    assert set(Surface._fields) <= set(SurfaceOut.model_fields)
    assert set(CheckpointOut.model_fields) == (
        set(CheckpointRecord._fields) - {"run_id", "path"} | {"label"}
    )


# -- responsiveness --------------------------------------------------------------------------------
def test_the_api_answers_within_a_second_while_a_job_trains(client):
    # Table 4's network sizes: a job that keeps the CPU busy
    busy = {**TINY, "episodes": 500, "episode_steps": 100, "actor_hidden": 100,
            "critic_hidden": 200, "critic_column_hidden": 100, "batch_size": 64}  # fmt: skip
    run = client.post("/api/runs", json={"config": busy}).json()
    wait_status(client, run["id"], ("running",))
    deadline = time.monotonic() + 60
    while client.get(f"/api/runs/{run['id']}").json()["episodes_done"] < 1:
        assert time.monotonic() < deadline
        time.sleep(0.1)
    worst = 0.0
    stop = time.monotonic() + 4
    calls = 0
    while time.monotonic() < stop:
        for path in ("/api/health", "/api/runs", f"/api/runs/{run['id']}/metrics", "/api/tasks"):
            t0 = time.perf_counter()
            assert client.get(path).status_code == 200
            worst = max(worst, time.perf_counter() - t0)
            calls += 1
    assert client.get(f"/api/runs/{run['id']}").json()["status"] == "running"  # still training
    client.post(f"/api/runs/{run['id']}/cancel")
    wait_status(client, run["id"], ("cancelled",), timeout=30)
    print(f"slowest of {calls} calls: {worst * 1e3:.0f} ms")
    assert worst < 1.0, f"slowest of {calls} calls took {worst:.2f} s"


def test_concurrent_clients_do_not_disturb_a_job(client):
    run = client.post("/api/runs", json={"config": {**TINY, "episodes": 12}}).json()
    errors: list[BaseException] = []

    def hammer() -> None:
        try:
            for _ in range(30):
                client.get("/api/runs")
                client.get(f"/api/runs/{run['id']}/metrics")
                client.post("/api/runs", json={"config": {**TINY, "episodes": -1}})
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=hammer) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert wait_status(client, run["id"], ("finished",))["episodes_done"] == 12


def test_flexrl_cli_runs_serve_with_its_data_folder(tmp_path, monkeypatch):
    """`flexrl serve`, registered in flexrl_core/cli.py, hands its parsed data folder on."""
    import flexrl_app.serve
    from flexrl_core import cli

    seen = {}

    def fake_run_serve(args) -> int:
        seen["data"], seen["port"] = _data_dir_of(args), args.port
        return 0

    monkeypatch.setattr(flexrl_app.serve, "run_serve", fake_run_serve)
    assert cli.main(["--data", str(tmp_path), "serve", "--port", "9001"]) == 0
    assert seen == {"data": tmp_path, "port": 9001}
    assert cli.main(["serve", "--data", str(tmp_path / "b")]) == 0
    assert seen["data"] == tmp_path / "b"


def _data_dir_of(args) -> Path:
    from flexrl_app.serve import _data_dir

    return _data_dir(args)


def test_tasks_resolve_their_subtasks_to_curriculum_rows(client):
    tc = client.get("/api/tasks/two_cartpoles").json()
    assert tc["subtask_masks"]["cart1"] == {
        "states": [1, 1, 1, 0, 0, 0, 1, 1, 0, 0],  # thesis Table 2, stage 0
        "actions": [1, 0],
    }
    assert client.get("/api/tasks/pendulum").json()["subtask_masks"] == {}


def test_bf16_on_a_cpu_without_native_bf16_is_refused_at_the_field(client, monkeypatch):
    from flexrl_core import resources

    monkeypatch.delenv(resources.BF16_OVERRIDE, raising=False)
    monkeypatch.setattr(resources, "cpu_flags", lambda: {"avx2"})
    body = {"config": {"task": "pendulum", "device": "cpu", "precision": "bf16"}}
    r = client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    (problem,) = r.json()["detail"]
    assert problem["loc"] == ["body", "config", "precision"]
    assert "native bfloat16" in problem["msg"] and "fp32" in problem["msg"]
    assert client.get("/api/runs").json() == []


def test_a_run_too_large_for_the_server_is_refused_with_the_fields_named(client):
    """The fuzzer's config (issue 12): 256 experiments x 10^5 evaluation starts of a MuJoCo
    task. Refused with a 422 naming the fields, and no run is stored."""
    body = {
        "config": {
            "task": "two_cartpoles",
            "experiments": 256,
            "eval_starts": 100_000,
            "episodes": 1,
            "episode_steps": 5,
        }
    }
    r = client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    named = {tuple(d["loc"]) for d in r.json()["detail"]}
    assert ("body", "config", "eval_starts") in named and ("body", "config", "experiments") in named
    assert "GiB" in r.json()["detail"][0]["msg"] or "TiB" in r.json()["detail"][0]["msg"]
    assert client.get("/api/runs").json() == []
    # the form's validator says so too, at the same fields (it said 200 before)
    v = client.post("/api/config/validate", json=body["config"])
    assert v.status_code == 422, v.text
    assert {tuple(d["loc"][1:]) for d in v.json()["detail"]} == {loc[2:] for loc in named}
