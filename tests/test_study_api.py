"""Studies from the browser, over HTTP (issue 21 §3): a real ``flexrl serve`` launches a
tiny TOML study in the background, reports its progress per variant (episodes, estimated
cost, ETA), cancels it (its run ``interrupted``, resumable), resumes it to the end, and
serves its verdicts. The resumed run is checked against the same config trained in one go
here, in this process: exact resume means the same evaluation returns, to the last bit.
Bad launches are refused with the field named; a second study while one runs with 409."""

from __future__ import annotations

import time

import pytest
from test_e2e_dashboard import Server, wait_for

from flexrl_core import train
from flexrl_core.events import Evaluation
from flexrl_core.store import RunStore
from flexrl_core.studies import expand, study_from_dict

pytestmark = pytest.mark.slow

# Two pendulum variants with tiny networks: a sweep over the critic's learning rate and
# the claim that the larger one ends higher (judged, whatever it says, from the CIs).
TINY_STUDY = """
name = "tinyapi"
title = "pendulum at two critic learning rates"
comparison = "normal DDPG on the pendulum with two critic learning rates"

[[variants]]
name = "base"
preset = "pendulum-quick"
label = "normal DDPG"
overrides = {{actor_hidden = 8, critic_hidden = 8, batch_size = 8, device = "cpu"}}

[[sweeps]]
variant = "base"
field = "critic_lr"
values = [1e-3, 3e-4]

[[claims]]
id = "faster-lr"
text = "the larger critic learning rate ends higher"
kind = "greater"
a = "base-critic_lr=0.001"
b = "base-critic_lr=0.0003"

[scales.medium]
seeds = 2
episodes = {episodes}
episode_steps = 20
eval_interval = 3
eval_starts = 2
"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("studyapi"))
    yield srv
    srv.stop()


def progress(srv: Server, sid: str) -> dict:
    r = srv.api("GET", f"/api/studies/{sid}/progress")
    assert r.status_code == 200, r.text
    return r.json()


def test_bad_launches_name_what_is_wrong(server):
    cases = [
        ({"name": "fig-7", "scale": "smoke"}, ["body", "name"], "Did you mean fig7"),
        ({"name": "fig7", "scale": "huge"}, ["body", "scale"], "unknown scale 'huge'"),
        ({"toml": "name = [", "scale": "smoke"}, ["body", "toml"], "not valid TOML"),
        ({"toml": TINY_STUDY.format(episodes=4), "scale": "horizon"}, ["body", "scale"],
         "defines no 'horizon' scale"),
        ({"toml": 'name = "x"\n[[variants]]\nname = "a"\npreset = "nope"\n'}, ["body", "toml"],
         "unknown preset 'nope'"),
        ({"scale": "smoke"}, ["body", "name"], "either `name`"),
    ]  # fmt: skip
    for body, loc, message in cases:
        r = server.api("POST", "/api/studies", json=body)
        assert r.status_code == 422, (body, r.text)
        (problem,) = r.json()["detail"]
        assert problem["loc"] == loc and message in problem["msg"], (body, problem)
    # too large for the machine: refused before anything starts, naming the fields
    big = TINY_STUDY.format(episodes=4).replace("batch_size = 8", "buffer_size = 100000000")
    r = server.api("POST", "/api/studies", json={"toml": big, "scale": "medium"})
    assert r.status_code == 422, r.text
    (problem,) = r.json()["detail"]
    assert problem["type"] == "too_large" and "buffer_size" in problem["msg"], problem
    assert "variant 'base-critic_lr=0.001'" in problem["msg"]
    assert server.api("GET", "/api/studies").json() == []  # nothing was started
    r = server.api("POST", "/api/studies/nope-smoke-0/cancel")
    assert r.status_code == 404


def test_launch_progress_cancel_resume_finish(server):
    toml = TINY_STUDY.format(episodes=8)
    r = server.api("POST", "/api/studies", json={"toml": toml, "scale": "medium", "chunk": 4})
    assert r.status_code == 202, r.text
    sid = r.json()["study_id"]
    assert sid.startswith("tinyapi-medium-")
    assert [v["episodes"] for v in r.json()["variants"]] == [8, 8]

    # one at a time: a second launch is refused, saying which study runs
    again = server.api("POST", "/api/studies", json={"name": "fig7", "scale": "smoke"})
    assert again.status_code == 409 and sid in again.json()["detail"], again.text

    # the estimate from the study engine arrives, then episodes, then a measured pace
    p = wait_for(
        lambda: (q := progress(server, sid))["episodes_done"] >= 2 and q["pace"] and q,
        timeout=120,
        what="the study to train a few episodes",
    )
    assert p["job"] == "running" and p["cancellable"] and not p["resumable"]
    assert all(v["estimated_s"] > 0 and v["experiment_steps"] > 0 for v in p["variants"])
    assert p["estimated_s"] == pytest.approx(sum(v["estimated_s"] for v in p["variants"]))
    assert p["eta_s"] is not None and p["eta_s"] > 0 and p["eta_from"] == "measured pace"
    assert p["variants"][0]["label"] == "normal DDPG, critic_lr 0.001"
    listed = {s["study_id"]: s for s in server.api("GET", "/api/studies").json()}
    assert listed[sid]["job"] == "running" and listed[sid]["episodes"] == 16

    r = server.api("POST", f"/api/studies/{sid}/cancel")
    assert r.status_code == 202, r.text
    p = wait_for(
        lambda: (q := progress(server, sid))["job"] is None and q, timeout=60, what="the stop"
    )
    assert p["status"] == "interrupted" and p["resumable"] and not p["cancellable"]
    assert 0 < p["episodes_done"] < 16, p
    # every run resumable, none left `queued` (a later server would adopt it as its own):
    # `interrupted`, or `cancelled` when the Ctrl-C came as a turn ended (its run stopped
    # by the turn, and not yet marked paused: both resume the same way, as below)
    statuses = {v["run_status"] for v in p["variants"]}
    assert statuses <= {"interrupted", "cancelled"} and "interrupted" in statuses, p["variants"]
    again = server.api("POST", f"/api/studies/{sid}/cancel")
    assert again.status_code == 409 and "not running" in again.json()["detail"]

    # the verdicts table is filled from the live summary, pending while runs are unfinished
    summary = server.api("GET", f"/api/studies/{sid}/summary").json()
    assert [c["id"] for c in summary["claims"]] == ["faster-lr"]

    r = server.api("POST", f"/api/studies/{sid}/resume")
    assert r.status_code == 202, r.text
    p = wait_for(
        lambda: (q := progress(server, sid))["status"] == "finished" and q["job"] is None and q,
        timeout=180,
        what="the resumed study to finish",
    )
    assert p["episodes_done"] == 16 and all(v["run_status"] == "finished" for v in p["variants"])
    assert p["eta_s"] is None and not p["resumable"]
    finished = server.api("POST", f"/api/studies/{sid}/resume")
    assert finished.status_code == 409 and "finished" in finished.json()["detail"]
    relaunch = server.api("POST", "/api/studies", json={"toml": toml, "scale": "medium"})
    assert relaunch.status_code == 409 and "finished already" in relaunch.json()["detail"]

    summary = server.api("GET", f"/api/studies/{sid}/summary").json()
    (claim,) = summary["claims"]
    assert claim["verdict"] in ("reproduced", "not reproduced", "inconclusive"), claim
    assert claim["evidence"]

    # exact resume: the interrupted-and-resumed runs equal one go of the same config
    configs = expand(study_from_dict(_toml(toml)), "medium")
    with RunStore(server.data) as store:
        sessions = [store.events_after(v["run_id"], 0) for v in p["variants"]]
        for (name, config), v in zip(configs.items(), p["variants"], strict=True):
            stored = [
                (m.episode, m.experiment, m.value) for m in store.metrics(v["run_id"], "eval")
            ]
            seen: list[Evaluation] = []
            train(config.with_overrides(torch_threads=1), on_event=_collect(seen))
            fresh = [(e.episode, k, r) for e in seen for k, r in enumerate(e.returns)]
            assert stored == fresh, name
    started = [sum(e.kind == "started" for e in evs) for evs in sessions]
    assert max(started) >= 2, started  # at least one run really stopped and went on


def _toml(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


def _collect(seen: list):
    def on_event(event) -> None:
        if isinstance(event, Evaluation):
            seen.append(event)

    return on_event


def test_the_page_lists_builtin_studies_with_their_scales(server):
    t = time.monotonic()
    catalog = {s["name"]: s for s in server.api("GET", "/api/studies/builtin").json()}
    assert time.monotonic() - t < 10
    assert set(catalog["fig7"]["scales"]) >= {"smoke", "medium", "thesis"}
    assert catalog["fig7"]["variants"] == ["normal", "flexible", "decentralized"]
    assert catalog["fig7"]["scales"]["smoke"]["seeds"] == 2
