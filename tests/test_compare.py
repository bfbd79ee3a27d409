"""Rollout comparison (issue 13.8) through the HTTP API: two checkpoints from one start
are the two rollouts the rollout route gives, and their filmstrip is MuJoCo's offscreen
rendering of the recorded poses, one row per checkpoint through one camera."""

from __future__ import annotations

import io

import numpy as np
import pytest
from fastapi.testclient import TestClient
from test_viewer import train_into  # tests/ is on sys.path

from flexrl_app.filmstrip import FilmstripUnavailableError, png_bytes, snapshot_steps
from flexrl_app.main import create_app
from flexrl_app.settings import Settings


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    data = tmp_path_factory.mktemp("compare")
    ids = {task: train_into(data, task) for task in ("two_cartpoles", "pendulum")}
    settings = Settings(data_dir=data, viewer_port=None, trusted_hosts=None)
    with TestClient(create_app(settings)) as c:
        c.ids = ids
        yield c


def decode(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(float)


def test_compare_is_two_rollouts_from_one_start(client):
    run = client.ids["two_cartpoles"]
    got = client.get(f"/api/runs/{run}/compare?a=stage-0-end&b=latest&experiment=1&seed=3")
    assert got.status_code == 200, got.text
    body = got.json()
    for key, tag in (("a", "stage-0-end"), ("b", "latest")):
        alone = client.get(f"/api/runs/{run}/checkpoints/{tag}/rollout?experiment=1&seed=3")
        assert body[key] == alone.json()
    assert body["a"]["stage"] == 0 and body["b"]["stage"] == 1
    assert body["start_gap"] == 0.0 and body["a"]["states"][0] == body["b"]["states"][0]
    # stage 0 does not control cart 2 (thesis Table 2): its force is 0 throughout
    assert all(a[1] == 0.0 for a in body["a"]["actions"])
    assert any(a[1] != 0.0 for a in body["b"]["actions"])


def test_compare_bad_input(client):
    run = client.ids["two_cartpoles"]
    assert client.get(f"/api/runs/{run}/compare?a=stage-7-end").status_code == 404
    bad = client.get(f"/api/runs/{run}/compare?b=../etc")
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "b"]
    assert client.get("/api/runs/nosuchrun/compare").status_code == 404
    assert client.get(f"/api/runs/{run}/compare?experiment=5").status_code == 404


def test_filmstrip_rows_share_the_start_and_diverge(client):
    run = client.ids["two_cartpoles"]
    got = client.get(
        f"/api/runs/{run}/filmstrip.png?tag=stage-0-end&tag=latest&every=10&experiment=0&seed=2"
    )
    if got.status_code == 503:  # no OpenGL backend on this machine: said so, not faked
        pytest.skip(got.json()["detail"])
    assert got.status_code == 200 and got.headers["content-type"] == "image/png"
    steps = [int(s) for s in got.headers["x-filmstrip-steps"].split(",")]
    assert steps == [0, 10, 20, 30, 40]  # 41 frames (40 steps), every 10 from the first
    w, h = map(int, got.headers["x-filmstrip-frame"].split("x"))
    image = decode(got.content)
    assert image.shape == (2 * h + 4, len(steps) * (w + 2) - 2, 3)
    rows = image[:h], image[h + 4 :]

    def frame(row, k):
        return row[:, k * (w + 2) : k * (w + 2) + w]

    assert frame(rows[0], 0).std() > 10  # something is drawn

    # one start state, one camera: the first snapshots agree; the policies then diverge
    def changed(x, y):  # pixels that differ clearly (the carts are small at this size)
        return int((np.abs(x - y).max(axis=-1) > 40).sum())

    assert changed(frame(rows[0], 0), frame(rows[1], 0)) < 5
    assert changed(frame(rows[0], 4), frame(rows[1], 4)) > 20
    assert changed(frame(rows[1], 0), frame(rows[1], 4)) > 20  # it moved


def test_filmstrip_of_the_pendulum_drawing_and_bad_input(client):
    pend = client.get(f"/api/runs/{client.ids['pendulum']}/filmstrip.png?tag=latest&every=20")
    if pend.status_code == 503:
        pytest.skip(pend.json()["detail"])
    assert pend.status_code == 200 and pend.headers["x-filmstrip-steps"] == "0,20,40"
    bad = client.get(
        f"/api/runs/{client.ids['pendulum']}/filmstrip.png?tag=a&tag=b&tag=c&tag=d&tag=e"
    )
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "tag"]
    assert (
        client.get(f"/api/runs/{client.ids['pendulum']}/filmstrip.png?every=0").status_code == 422
    )


def test_snapshot_steps_and_png():
    assert snapshot_steps(41) == [0, 10, 20, 30, 40]
    many = snapshot_steps(1001)  # 101 snapshots: thinned evenly to 30, first and last kept
    assert len(many) == 30 and many[0] == 0 and many[-1] == 1000
    image = (np.arange(2 * 3 * 3) * 13 % 256).astype(np.uint8).reshape(2, 3, 3)
    np.testing.assert_array_equal(decode(png_bytes(image)), image)
    assert issubclass(FilmstripUnavailableError, RuntimeError)


def test_compare_and_minus_take_another_runs_checkpoint_on_the_same_task(client, tmp_path):
    """Issue 41 §4: B (and a surface's reference) from another run on the same task, e.g.
    flexible DDPG's final policy against normal DDPG's; another task is refused, naming
    both tasks."""
    from flexrl_core.config import ExperimentConfig
    from flexrl_core.runs import train

    first = client.ids["two_cartpoles"]
    data = client.app.state.settings.data_dir
    normal = ExperimentConfig(task="two_cartpoles", experiments=2, episodes=2, episode_steps=40,
                              actor_hidden=16, critic_hidden=24, batch_size=16, eval_starts=1,
                              eval_interval=2, device="cpu", seed=9)  # fmt: skip
    other = train(normal, data_dir=data, name="normal").run_id
    got = client.get(f"/api/runs/{first}/compare?a=latest&b=latest&b_run={other}&seed=3")
    assert got.status_code == 200, got.text
    body = got.json()
    assert body["a"]["run_id"] == first and body["b"]["run_id"] == other
    alone = client.get(f"/api/runs/{other}/checkpoints/latest/rollout?seed=3").json()
    assert body["b"] == alone and body["start_gap"] == 0.0  # one start for both
    wrong = client.get(f"/api/runs/{first}/compare?b_run={client.ids['pendulum']}")
    assert wrong.status_code == 422 and "task 'pendulum'" in wrong.text

    base = f"/api/runs/{first}/checkpoints/latest/surface"
    req = {"x": "cart1/x", "y": "cart2/x", "action": "cart2/force", "grid": 5}
    mine = client.post(base, json=req).json()
    theirs = client.post(f"/api/runs/{other}/checkpoints/latest/surface", json=req).json()
    diff = client.post(base, json={**req, "reference": "latest", "reference_run": other})
    assert diff.status_code == 200, diff.text
    d = diff.json()
    assert d["reference_run"] == other and d["z_name"].startswith("Δ")
    np.testing.assert_allclose(
        np.asarray(d["z"]), np.asarray(mine["z"]) - np.asarray(theirs["z"]), atol=1e-9
    )
    far = client.post(base, json={**req, "reference": "latest",
                                  "reference_run": client.ids["pendulum"]})  # fmt: skip
    assert far.status_code == 422 and "a difference of surfaces needs one task" in far.text
