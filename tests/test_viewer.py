"""The 3D viewer, headless: scene handles after a load, replay poses against a direct
``mj_forward`` of the recorded ``qpos``, each checkpoint on its own stage's model, ghosts,
surfaces equal to the agent's own outputs, playback, "latest value wins"; and one real
browser screenshot (slow)."""

from __future__ import annotations

import contextlib
import io
import socket
import threading
import time
import urllib.request
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import pytest
import torch
import trimesh

from flexrl_app.agents import LoadedAgent
from flexrl_app.viewer import (
    CRITIC_CHOSEN,
    CheckpointChoice,
    FlexViewer,
    RunChoice,
    checkpoint_label,
)
from flexrl_app.viewer.clock import PlaybackClock
from flexrl_app.viewer.mailbox import LatestWins
from flexrl_app.viewer.scene import GHOST_EVERY
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.inspection import rollout_for
from flexrl_core.runs import train
from flexrl_core.tasks import task_spec

if TYPE_CHECKING:
    from playwright.sync_api import Page

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
SMALL = dict(
    actor_hidden=16,
    critic_hidden=24,
    critic_column_hidden=12,
    batch_size=16,
    eval_starts=1,
    eval_interval=2,
    warmup_episodes=1,
    device="cpu",
    actor_lr=1e-3,
    critic_lr=1e-3,
)
TWO_STAGES = {
    "two_cartpoles": [{"start_episode": 0, "states": ["cart1/*"], "actions": ["cart1/*"]}],
    "reacher": [{"start_episode": 0, "states": ["inner/*"], "actions": ["inner/*"]}],
    "pendulum": [{"start_episode": 0, "states": ["pole/cos", "pole/sin"]}],
    # issue 38: a dm_control suite task by name, the right leg first; issue 40: Helmer's
    "dmc/walker-walk": [{"start_episode": 0, "states": ["*"], "actions": ["right_*"]}],
    "quadcopter2d": [
        {"start_episode": 0, "states": ["altitude/*"], "actions": ["altitude/thrust"]}
    ],
}


def train_into(data: Path, task: str, episodes: int = 4, steps: int = 40) -> str:
    """A tiny two-stage run in the store at ``data``, checkpointed as training does."""
    config = ExperimentConfig(
        task=task,
        experiments=2,
        episodes=episodes,
        episode_steps=steps,
        curriculum=[*TWO_STAGES[task], {"start_episode": episodes // 2}],
        **SMALL,
    )
    result = train(config, data_dir=data)
    assert result.status == "finished", result.error
    return result.run_id


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    data = tmp_path_factory.mktemp("viewer-data")
    return data, {task: train_into(data, task) for task in TWO_STAGES}


@pytest.fixture(scope="module")
def flex(runs):
    data, _ = runs
    v = FlexViewer.from_store(data, port=0, per_client=False)
    yield v
    v.close()


@pytest.fixture(scope="module")
def viewer(flex):
    """The shared view, driven through its public methods."""
    return flex.shared


def direct_pose(xml: str, qpos: np.ndarray) -> mujoco.MjData:
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    return data


def body_handle(viewer: FlexViewer, body: str):
    """mjviser's batched mesh of a moving body (group 0 geoms), by its node name."""
    handle = viewer.target.scene.get_handle_by_name(f"/bodies/{body}/group0")
    assert handle is not None, f"no scene handle for body {body}"
    return handle


# -- serving ------------------------------------------------------------------------------
def test_binds_the_given_host_and_reports_the_real_port():
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        v = FlexViewer(lambda: [], lambda run: [], lambda run, tag: None, port=port)
        try:
            assert v.server.get_host() == "127.0.0.1"
            assert v.port != port and v.port == v.server.get_port()  # viser moved on
            assert v.url == f"http://127.0.0.1:{v.port}"
            with urllib.request.urlopen(v.url, timeout=10) as response:
                assert response.status == 200 and b"<html" in response.read().lower()
        finally:
            v.close()
    finally:
        busy.close()


def test_checkpoint_labels():
    # the stored episode is a 0-based index; labels count episodes from 1 (issue 13 item 2)
    assert checkpoint_label("stage-0-end", 0, 49) == "end of stage 0 (episode 50)"
    assert checkpoint_label("latest", 1, 299) == "latest (episode 300, stage 1)"
    assert checkpoint_label("eval-9", 0, 9) == "evaluation at episode 10 (stage 0)"


def test_gui_lists_runs_and_checkpoints_from_the_store(viewer, runs):
    _, ids = runs
    viewer.refresh_runs()
    options = viewer.gui.run.options
    assert all(any(run_id in o for o in options) for run_id in ids.values())
    viewer.gui.run.value = next(o for o in options if ids["reacher"] in o)
    viewer._on_run_chosen()
    labels = viewer.gui.checkpoint.options
    assert "end of stage 0 (episode 2)" in labels and labels[-1].startswith("latest")
    assert viewer.gui.compare_with.value == "end of stage 0 (episode 2)"
    assert viewer.gui.experiment.options == ("0", "1")


# -- replay -------------------------------------------------------------------------------
def test_load_creates_scene_handles_and_frames_follow_recorded_qpos(viewer, runs):
    _, ids = runs
    (replay,) = viewer.load(ids["reacher"], experiment=1, checkpoint="latest", seed=4)
    scene = viewer.replay_scene
    assert scene is not None and scene.scene.mj_model is scene.model
    assert viewer.gui.timeline.max == len(replay.rollout.qpos) - 1
    assert viewer.plots and viewer.plots[0].frame.visible
    assert "return" in viewer.gui.status.content
    model = scene.model
    for t in (0, 7, len(replay.rollout.qpos) - 1):
        viewer.set_frame(t)
        want = direct_pose(replay.rollout.model_xml, replay.rollout.qpos[t])
        np.testing.assert_allclose(scene.data.xpos, want.xpos, atol=1e-12)
        for body in ("inner", "outer", "target"):
            b = model.body(body).id
            handle = body_handle(viewer, body)
            np.testing.assert_allclose(handle.batched_positions[0], want.xpos[b], atol=1e-6)
            np.testing.assert_allclose(
                np.abs(handle.batched_wxyzs[0] @ want.xquat[b]), 1.0, atol=1e-6
            )  # the same rotation (q and -q alike)
        assert viewer.frame == t and viewer.gui.timeline.value == t
    # the readout shows this step's reward and action (the last frame has none)
    viewer.set_frame(3)
    content = viewer.gui.readout.content
    assert f"{replay.rollout.rewards[3]:.3f}" in content
    assert f"{replay.rollout.actions[3][0]:+.3f}" in content and "inner/torque" in content


@pytest.mark.parametrize("task", ["dmc/walker-walk", "quadcopter2d"])
def test_a_suite_task_and_the_quadcopter_replay_each_stage_from_their_own_model(viewer, runs, task):
    """Both checkpoints (stage 0's end and the last) replay on the task's own MJCF: every
    frame puts each body where the recorded qpos puts it."""
    _, ids = runs
    for checkpoint in ("stage-0-end", "latest"):
        (replay,) = viewer.load(ids[task], checkpoint=checkpoint, seed=1)
        scene = viewer.replay_scene
        assert scene is not None and replay.rollout.model_xml
        last = len(replay.rollout.qpos) - 1
        for t in (0, last // 2, last):
            viewer.set_frame(t)
            want = direct_pose(replay.rollout.model_xml, replay.rollout.qpos[t])
            np.testing.assert_allclose(scene.data.xpos, want.xpos, atol=1e-12)
        assert np.ptp(np.asarray(replay.rollout.qpos), axis=0).max() > 0  # it moved


def test_each_checkpoint_replays_on_its_own_stage_model(viewer, runs):
    """The Reacher's stage-0 model has one link, its stage-1 model two (thesis Fig. 6)."""
    _, ids = runs
    viewer.load(ids["reacher"], checkpoint="stage-0-end", seed=2)
    joints = {
        viewer.replay_scene.model.joint(j).name for j in range(viewer.replay_scene.model.njnt)
    }
    assert joints == {"shoulder", "target_x", "target_y"}
    replays = viewer.load(ids["reacher"], checkpoint="latest", seed=2, compare="stage-0-end")
    assert [r.checkpoint.tag for r in replays] == ["stage-0-end", "latest"]  # earlier in front
    assert [r.rollout.stage for r in replays] == [0, 1]
    first = [r.rollout.qpos[0] for r in replays]  # the same start: shoulder and target
    np.testing.assert_array_equal(first[0][[0, 1, 2]], first[1][[0, 2, 3]])
    scene = viewer.replay_scene
    names = {scene.model.joint(j).name for j in range(scene.model.njnt)}
    assert {"c0/shoulder", "c1/shoulder", "c1/wrist"} <= names and "c0/wrist" not in names
    assert viewer.gui.compare.value and len(viewer.plots) == 2
    for t in (0, 11, 40):
        viewer.set_frame(t)
        for k, (replay, copy) in enumerate(zip(replays, scene.copies, strict=True)):
            want = direct_pose(replay.rollout.model_xml, replay.rollout.qpos[t])
            own = mujoco.MjModel.from_xml_string(replay.rollout.model_xml)
            for b in range(1, own.nbody):
                got = scene.data.xpos[scene.model.body(f"c{k}/{own.body(b).name}").id]
                np.testing.assert_allclose(got, want.xpos[b] + copy.offset, atol=1e-9)
    assert scene.copies[1].offset[1] > scene.copies[0].hi[1] - scene.copies[0].lo[1]  # own row


def test_two_cartpoles_compare_in_one_scene(viewer, runs):
    _, ids = runs
    replays = viewer.load(
        ids["two_cartpoles"], experiment=0, checkpoint="latest", compare="stage-0-end", seed=1
    )
    viewer.set_frame(20)
    scene = viewer.replay_scene
    # a copy's two identical poles share one batched handle (mjviser groups bodies by
    # geometry and material, and each copy has its own prefixed materials)
    for k, (replay, copy) in enumerate(zip(replays, scene.copies, strict=True)):
        d = direct_pose(replay.rollout.model_xml, replay.rollout.qpos[20])
        own = mujoco.MjModel.from_xml_string(replay.rollout.model_xml)
        want = [d.xpos[own.body(b).id] + copy.offset for b in ("cart1/pole_1", "cart2/pole_1")]
        got = np.asarray(body_handle(viewer, f"c{k}/cart1/pole_1").batched_positions)
        np.testing.assert_allclose(got, np.array(want), atol=1e-6)
    assert scene.copies[1].offset[1] > 0 and scene.copies[0].offset[1] == 0


def test_ghosts_every_ten_steps(viewer, runs):
    _, ids = runs
    (replay,) = viewer.load(ids["reacher"], checkpoint="latest", seed=3)
    viewer.set_ghosts(True)
    scene = viewer.replay_scene
    frames = np.arange(0, len(replay.rollout.qpos), GHOST_EVERY)
    assert set(scene.ghost_handles) == {
        scene.model.body(b).id for b in ("inner", "outer", "target")
    }
    outer = scene.ghost_handles[scene.model.body("outer").id]
    assert outer.visible and outer.batched_positions.shape == (len(frames), 3)
    for i, t in enumerate(frames):
        want = direct_pose(replay.rollout.model_xml, replay.rollout.qpos[t])
        np.testing.assert_allclose(
            outer.batched_positions[i], want.xpos[scene.model.body("outer").id], atol=1e-6
        )
    colors = np.asarray(outer.batched_colors)
    assert colors.shape == (len(frames), 3) and not (colors[0] == colors[-1]).all()  # early/late
    viewer.set_ghosts(True, every=5)
    assert outer.batched_positions.shape == (len(frames), 3)  # the old handle is gone ...
    assert scene.ghost_handles[scene.model.body("outer").id].batched_positions.shape[0] == 9
    viewer.set_ghosts(False)
    assert not any(h.visible for h in scene.ghost_handles.values())


def test_pendulum_gets_a_drawing(viewer, runs):
    _, ids = runs
    (replay,) = viewer.load(ids["pendulum"], checkpoint="latest", seed=0)
    assert replay.rollout.model_xml is None  # no MuJoCo model: the viewer draws one
    scene = viewer.replay_scene
    assert scene.model.nq == 1 and "pendulum" in task_spec("pendulum").drawing_xml
    for t in (0, 13):
        viewer.set_frame(t)
        theta = replay.rollout.qpos[t, 0]
        rod_axis = scene.data.xmat[scene.model.body("pole").id].reshape(3, 3)[:, 2]
        np.testing.assert_allclose(rod_axis, [np.sin(theta), 0.0, np.cos(theta)], atol=1e-9)


def test_playback_plays_pauses_and_stops_without_loop(viewer, runs):
    _, ids = runs
    (replay,) = viewer.load(ids["pendulum"], checkpoint="latest", seed=0)  # 0.05 s steps
    viewer.set_frame(0)
    viewer.play()
    time.sleep(0.5)
    assert viewer.playing and viewer.frame > 0
    viewer.pause()
    stopped = viewer.frame
    time.sleep(0.2)
    assert viewer.frame == stopped and viewer.gui.play.label == "Play"
    viewer.set_loop(False)
    viewer.set_frame(len(replay.rollout.qpos) - 3)
    viewer.play()
    deadline = time.time() + 5
    while viewer.playing and time.time() < deadline:
        time.sleep(0.05)
    assert not viewer.playing and viewer.frame == len(replay.rollout.qpos) - 1
    viewer.set_loop(True)
    with pytest.raises(ValueError, match="speed"):
        viewer.set_speed(8.0)


# -- surfaces -----------------------------------------------------------------------------
def grid_reference(agent: DDPGAgent, e: int, s, fixed: dict[str, float]) -> np.ndarray:
    spec = agent.spec
    states = np.zeros((agent.E, s.z.size, spec.n_observations), np.float32)
    for name, value in fixed.items():
        if name in spec.observation_names:  # a surface's fixed also holds its held actions
            states[e, :, spec.observation_names.index(name)] = value
    X, Y = np.meshgrid(s.x_values, s.y_values)
    states[e, :, spec.observation_names.index(s.x_name)] = X.ravel()
    states[e, :, spec.observation_names.index(s.y_name)] = Y.ravel()
    return states


def test_surfaces_equal_the_agents_outputs_on_the_same_grid(viewer, runs):
    _, ids = runs
    replays = viewer.load(
        ids["two_cartpoles"], experiment=1, checkpoint="latest", compare="stage-0-end", seed=0
    )
    fixed = {"cart1/x": 0.5, "cart2/pole_ang_vel": -1.0}
    surfaces = viewer.show_surface(
        "actor",
        x="cart2/pole_cos",
        y="cart2/pole_sin",
        output="cart2/force",
        fixed=fixed,
        grid=21,
    )
    assert len(surfaces) == 2 and viewer.surface_ms is not None
    for name, value in fixed.items():  # the sliders took them, within the rollouts' ranges
        slider = viewer.gui.entry_sliders[name]
        want = np.clip(value, slider.min, slider.max)
        assert surfaces[1].fixed[name] == pytest.approx(want, abs=slider.step)
    for s, r, plot in zip(surfaces, replays, viewer.plots, strict=True):
        assert s.z.shape == (21, 21) and s.experiment == 1 and s.stage == r.checkpoint.stage
        states = grid_reference(r.agent, 1, s, s.fixed)
        want = r.agent.act(states)[1, :, 1].reshape(21, 21)
        np.testing.assert_allclose(s.z, want, rtol=1e-5, atol=1e-5)
        # drawn: the GLB's vertices are the plot's height field, labels name the entries
        mesh = trimesh.load(io.BytesIO(plot.mesh.glb_data), file_type="glb", force="mesh")
        verts = plot.vertices(s, plot.z_range).reshape(-1, 3)
        assert len(mesh.vertices) == 2 * len(verts)  # two-sided
        np.testing.assert_allclose(
            np.sort(mesh.vertices[:, 2])[::2], np.sort(verts[:, 2]), atol=1e-5
        )  # glTF is y-up: trimesh turns it back
        assert plot.labels["x"].text == "cart2/pole_cos" and plot.labels["z"].text == "cart2/force"
        assert plot.z_range == (-1.0, 1.0)  # the action's bounds: checkpoints compare
    # stage 0 does not control cart 2: its force is exactly 0 (thesis Table 2)
    assert surfaces[0].stage == 0 and np.all(surfaces[0].z == 0.0)
    # the critic, Q(s, π(s)) and Q(s, a) with the actions from the sliders
    q = viewer.show_surface("critic", output="policy", fixed={"cart1/force": 0.3})
    for s, r in zip(q, replays, strict=True):
        states = grid_reference(r.agent, 1, s, s.fixed)
        want = r.agent.q_value(states, r.agent.act(states))[1].reshape(s.z.shape)
        np.testing.assert_allclose(s.z, want, rtol=1e-4, atol=1e-5)
    q = viewer.show_surface("critic", output="chosen")
    assert viewer.gui.output.value == CRITIC_CHOSEN
    for s, r in zip(q, replays, strict=True):
        assert s.z_name == "Q(s, a)" and s.fixed["cart1/force"] == pytest.approx(0.3, abs=0.01)
        states = grid_reference(r.agent, 1, s, s.fixed)
        actions = np.zeros((2, s.z.size, 2), np.float32)
        actions[1] = [s.fixed["cart1/force"], s.fixed["cart2/force"]]
        want = r.agent.q_value(states, actions)[1].reshape(s.z.shape)
        np.testing.assert_allclose(s.z, want, rtol=1e-4, atol=1e-5)
    assert viewer.gui.entry_sliders["cart1/force"].disabled is False
    assert viewer.gui.entry_sliders["cart2/pole_cos"].disabled  # an axis
    with pytest.raises(ValueError, match="output"):
        viewer.show_surface("actor", output="cart3/force")


def test_checkpoint_switch_redraws_the_surface(viewer, runs):
    _, ids = runs
    viewer.load(ids["two_cartpoles"], checkpoint="latest", seed=0)
    before = viewer.show_surface(
        "actor",
        "cart1/x",
        "cart1/pole_cos",
        "cart1/force",
        fixed={"cart1/pole_sin": 0.2, "cart2/x": -1.0},
    )
    (replay,) = viewer.load(ids["two_cartpoles"], checkpoint="stage-0-end", seed=0)
    (after,) = viewer.surfaces  # redrawn by the load, same settings
    # the same settings; a slider re-ranged to the new rollouts (issue 41 §7) clips its value
    slider = viewer.gui.entry_sliders["cart2/x"]
    assert after.stage == 0 and after.fixed["cart1/pole_sin"] == pytest.approx(0.2, abs=0.02)
    assert after.fixed["cart2/x"] == pytest.approx(max(-1.0, slider.min), abs=slider.step)
    states = grid_reference(replay.agent, 0, after, after.fixed)
    np.testing.assert_allclose(
        after.z, replay.agent.act(states)[0, :, 0].reshape(after.z.shape), atol=1e-5
    )
    assert not np.allclose(after.z, before[0].z)
    assert viewer.plots[0].labels["title"].text.startswith("end of stage 0")


def test_an_angle_has_one_slider_setting_its_cos_and_sin(viewer, runs):
    """Issue 21.5: as on the page, a declared angle has one slider in [-π, π]; its cos
    and sin sliders are hidden and follow it (shown, instead, when one is on an axis)."""
    _, ids = runs
    viewer.load(ids["two_cartpoles"], checkpoint="latest", seed=0)
    g = viewer.gui
    viewer.show_surface("actor", "cart1/x", "cart1/x_vel", "cart1/force")
    angle = g.angle_sliders["cart2/pole_angle"]
    assert angle.visible and angle.min == pytest.approx(-3.14)
    assert not g.entry_sliders["cart2/pole_cos"].visible
    assert not g.entry_sliders["cart2/pole_sin"].visible
    viewer.show_surface(fixed={"cart2/pole_cos": 0.6, "cart2/pole_sin": 0.8})
    assert angle.value == pytest.approx(np.arctan2(0.8, 0.6), abs=0.01)
    viewer.panel._set_angle("cart2/pole_angle", 2.0)  # what a drag of it does
    assert g.entry_sliders["cart2/pole_cos"].value == pytest.approx(np.cos(2.0), abs=0.01)
    assert g.entry_sliders["cart2/pole_sin"].value == pytest.approx(np.sin(2.0), abs=0.01)
    viewer.show_surface("actor", "cart2/pole_cos", "cart1/x", "cart1/force")
    assert not g.angle_sliders["cart2/pole_angle"].visible
    assert g.entry_sliders["cart2/pole_sin"].visible
    assert g.angle_sliders["cart1/pole_angle"].visible


def test_an_angle_is_an_axis_and_the_sliders_span_the_rollouts_as_on_the_page(viewer, runs):
    """Issue 41 §7: as the dashboard's, the viewer's axes offer each declared angle (just
    before its cos and sin; on an axis it sets both over [-π, π]), and its sliders span
    what the shown rollouts visit (``rollout_ranges``), not at least ±2."""
    from flexrl_app.viewer.surfaces import nice_range
    from flexrl_core.inspection import actor_surface, rollout_ranges

    _, ids = runs
    (replay,) = viewer.load(ids["two_cartpoles"], checkpoint="latest", seed=0)
    g, spec = viewer.gui, replay.agent.spec
    options = list(g.x_entry.options)
    assert options.index("cart1/pole_angle") == options.index("cart1/pole_cos") - 1
    (s,) = viewer.show_surface(
        "actor", "cart1/pole_angle", "cart1/x", "cart1/force", fixed={"cart2/x": 0.25}
    )
    assert s.x_name == "cart1/pole_angle"
    assert s.x_values[0] == pytest.approx(-np.pi) and s.x_values[-1] == pytest.approx(np.pi)
    with replay.loaded.lock:
        want = actor_surface(
            replay.agent, 0, "cart1/pole_angle", "cart1/x", "cart1/force", s.fixed,
            grid=s.z.shape[::-1], x_range=(-np.pi, np.pi),
            y_range=(s.y_values[0], s.y_values[-1]),
        )  # fmt: skip
    np.testing.assert_allclose(s.z, want.z, atol=1e-6)
    assert not g.angle_sliders["cart1/pole_angle"].visible  # the grid sets cos and sin
    assert not g.entry_sliders["cart1/pole_cos"].visible
    assert g.entry_sliders["cart1/pole_cos"].disabled and g.entry_sliders["cart1/pole_sin"].disabled
    assert g.angle_sliders["cart2/pole_angle"].visible
    visited = rollout_ranges(spec, replay.rollout.states)
    for name in ("cart1/x_vel", "cart2/x", "cart2/pole_ang_vel"):
        slider = g.entry_sliders[name]
        lo, hi = visited[name]
        assert (slider.min, slider.max) == pytest.approx(nice_range(min(lo, 0), max(hi, 0))[:2])
    assert any(g.entry_sliders[n].max < 2.0 for n in ("cart1/x", "cart2/x"))  # was >= 2


def test_use_current_frame_state(viewer, runs):
    _, ids = runs
    (replay,) = viewer.load(ids["reacher"], checkpoint="latest", seed=1)
    viewer.set_frame(9)
    (s,) = viewer.show_surface("actor", "inner/tip_dx", "inner/tip_dy", "outer/torque")
    (s,) = viewer.use_frame_state()
    state = replay.rollout.states[9]
    for i, name in enumerate(replay.rollout.observation_names):
        if name not in (s.x_name, s.y_name):
            slider = viewer.gui.entry_sliders[name]
            assert s.fixed[name] == pytest.approx(
                np.clip(state[i], slider.min, slider.max), abs=(slider.max - slider.min) / 200
            )
    marker = viewer.plots[0].marker
    assert marker.visible  # the frame's (x, y) lies on the grid


def test_playback_clock_keeps_real_time_at_any_speed():
    clock = PlaybackClock()
    clock.set_playing(True, now=100.0)
    assert clock.advance(0, 50, dt=0.05, now=100.04) is None  # not a whole frame yet
    assert clock.advance(0, 50, dt=0.05, now=100.12) == 2  # 0.12 s at 1×: two frames
    clock.set_speed(2.0)  # the 0.02 s left over carries on
    assert clock.advance(2, 50, dt=0.05, now=100.22) == 6  # + 0.2 s of replay time
    assert clock.advance(48, 50, dt=0.05, now=100.32) == 2 and clock.playing  # loops
    clock.loop = False
    assert clock.advance(48, 50, dt=0.05, now=100.42) == 49 and not clock.playing  # stops
    with pytest.raises(ValueError, match="speed"):
        clock.set_speed(0.1)


def test_latest_value_wins():
    mail = LatestWins()
    first = mail.post("surface", lambda: "old")
    second = mail.post("surface", lambda: "new")
    frame = mail.post("frame", lambda: 3)
    load = mail.post("load", lambda: "loaded")
    jobs = mail.take(0.0)
    assert first.cancelled() and not second.cancelled()
    assert [fn() for fn, _ in jobs] == ["loaded", "new", 3]  # a load before what follows it
    mail.close()
    assert frame.cancelled() is False and load.cancelled() is False


def test_gui_callbacks_only_post_and_the_worker_runs_the_newest(viewer, runs):
    _, ids = runs
    viewer.load(ids["pendulum"], checkpoint="latest", seed=0)
    gate, ran = threading.Event(), []
    busy = viewer._mail.post("load", gate.wait)  # the worker is busy ...
    time.sleep(0.1)
    for k in range(20):  # ... while a slider fires 20 times
        viewer._post("surface", lambda k=k: ran.append(k))
    gate.set()
    busy.result(10)
    viewer.set_frame(0)  # a round trip through the worker
    assert ran == [19]


def test_load_errors_are_reported(viewer, runs):
    _, ids = runs
    with pytest.raises(ValueError, match="no checkpoint 'stage-7-end'"):
        viewer.load(ids["reacher"], checkpoint="stage-7-end")
    assert "stage-7-end" in viewer.last_error and "Error" in viewer.gui.status.content
    with pytest.raises(ValueError, match=r"experiment must be in \[0, 2\)"):
        viewer.load(ids["reacher"], experiment=2)


def test_injected_callables_without_a_store():
    """STYLE 9: the viewer is handed what to show. A task without a drawing (the test's
    twin pendulums) still gets its surfaces."""
    agents = {}
    for tag, stage in (("stage-0-end", 0), ("latest", 1)):
        config = ExperimentConfig(
            task="twin_pendulums",
            episodes=4,
            episode_steps=12,
            **SMALL,
            curriculum=[
                {"start_episode": 0, "states": ["p1/*"], "actions": ["p1/*"]},
                {"start_episode": 2},
            ],
        )
        agents[tag] = DDPGAgent(config, device=torch.device("cpu"))
        agents[tag].set_stage(stage)
    recorded = []

    def rollout(agent, e, seed):
        recorded.append((agent.stage, e, seed))
        return rollout_for(agent, e, seed)

    choices = [
        CheckpointChoice("stage-0-end", "end of stage 0", 0, 1),
        CheckpointChoice("latest", "latest", 1, 3),
    ]
    flex = FlexViewer(
        lambda: [RunChoice("r1", "r1 · twins", 1)],
        lambda run: choices,
        lambda run, tag: LoadedAgent(agents[tag]),
        rollout,
        port=0,
        per_client=False,
    )
    v = flex.shared
    try:
        replays = v.load("r1", compare="stage-0-end", seed=5)
        assert [r.agent for r in replays] == [agents["stage-0-end"], agents["latest"]]
        assert v.replay_scene is None and "no 3D drawing" in v.gui.status.content
        surfaces = v.show_surface("actor", "p1/cos", "p2/cos", "p2/torque", grid=9)
        assert np.all(surfaces[0].z == 0.0) and surfaces[0].unobserved == ("p2/cos",)
        assert "not observed in stage 0" in v.gui.surface_info.content
        v.load("r1", checkpoint="latest", seed=5)
        assert sorted(recorded) == [(0, 0, 5), (1, 0, 5)]  # rollouts cached, not redone
    finally:
        flex.close()


# -- the real browser ---------------------------------------------------------------------
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def hide_notices(page: Page) -> None:
    """Hide viser's notices (the "software WebGL" one would cover a corner of a screenshot)
    in the page and its frames with one style rule, and check that none is left in view.
    Clicking each notice's close button, as before, waited 3 s for every notice that had
    closed itself meanwhile: 15 s of the viewer screenshot test, measured."""
    from playwright.sync_api import Error as PlaywrightError

    notices = "[class*='mantine-Notification']"
    for frame in page.frames:
        with contextlib.suppress(PlaywrightError):  # a frame detached or navigating meanwhile
            frame.add_style_tag(content=f"{notices} {{ display: none !important; }}")
    shown = "els => els.filter(e => e.getClientRects().length > 0).length"
    for frame in page.frames:
        with contextlib.suppress(PlaywrightError):
            assert frame.locator(notices).evaluate_all(shown) == 0, "a notice is still shown"


@pytest.mark.slow
@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")
def test_viewer_screenshot_in_chromium(flex, viewer, runs):
    """TwoCartpoles at the end of stage 0 and at the end, side by side from one start, with
    ghosts, and cart 2's policy over cart 1's pole angle (thesis Fig. 5-1: does cart 2's
    policy depend on cart 1?); saved to test-artifacts/viewer.png for a person to look at.
    A longer run than the others (12 episodes of 100 steps, ~5 s) so the policy has shape."""
    from playwright.sync_api import sync_playwright

    data, _ = runs
    run_id = train_into(data, "two_cartpoles", episodes=12, steps=100)
    viewer.refresh_runs()
    viewer.load(run_id, checkpoint="latest", compare="stage-0-end", seed=0)
    viewer.set_ghosts(True)
    names = flex.shared.gui.entry_sliders  # every other entry at 0, whatever came before
    (flat, shaped) = viewer.show_surface(
        "actor", "cart1/pole_angle", "cart1/pole_ang_vel", "cart2/force", grid=41,
        fixed=dict.fromkeys(names, 0.0),
    )  # fmt: skip
    # stage 0 leaves cart 2 uncontrolled (exactly 0); the end's policy varies over the grid
    assert np.all(flat.z == 0.0) and np.ptp(shaped.z) > 0.01, np.ptp(shaped.z)
    viewer.set_frame(60)
    ARTIFACTS.mkdir(exist_ok=True)
    out = ARTIFACTS / "viewer.png"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 750})
            page.goto(flex.url)
            page.wait_for_selector("canvas", timeout=60_000)
            page.get_by_text("flexrl viewer").first.wait_for(timeout=60_000)
            page.get_by_text("return so far").first.wait_for(timeout=60_000)  # the readout
            hide_notices(page)
            time.sleep(8)  # swiftshader renders the meshes in software
            page.screenshot(path=str(out), timeout=120_000)  # software WebGL: slow
        finally:
            browser.close()
    from PIL import Image

    image = np.asarray(Image.open(out).convert("RGB")).astype(float)
    scene = image[:, : int(image.shape[1] * 0.7)]  # left of the control panel
    assert image.shape[:2] == (750, 1200) and scene.std() > 10  # something is drawn
