"""Policies trained elsewhere (issue 38 §3): Stable-Baselines3 zips and state dicts with a
manifest imported without unpickling, checked against the library's own outputs; the
refusals (pickle, zip bombs, sizes); the imported run inspected through the HTTP API; and
``flexrl export-policy`` run with onnxruntime and TorchScript against ``agent.act``."""

from __future__ import annotations

import base64
import json
import os
import pickle
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient
from torch import nn

from flexrl_app.main import create_app
from flexrl_app.settings import Settings
from flexrl_core import train
from flexrl_core.agents.formats import MAX_MEMBERS, PolicyFormatError
from flexrl_core.config import ExperimentConfig
from flexrl_core.policies import export_policy, import_policy
from flexrl_core.runs import load_agent
from flexrl_core.store import RunStore
from flexrl_core.tasks.gym import TaskEnv

sb3 = pytest.importorskip("stable_baselines3")

STATES = 1000


def _random_states(n_obs: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 1.5, size=(STATES, n_obs)).astype(np.float32)


@pytest.fixture(scope="module")
def sb3_zips(tmp_path_factory) -> dict[str, Path]:
    """A TD3, an SAC and a PPO, each trained briefly on flexrl's own cartpole; saved by
    SB3 as a user would save them."""
    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("sb3")
    env = TaskEnv("cartpole")
    out = {}
    small = dict(net_arch=[64, 64])
    for name, cls, kw in (
        ("td3", sb3.TD3, dict(learning_starts=50, policy_kwargs=small)),
        ("sac", sb3.SAC, dict(learning_starts=50, policy_kwargs=small)),
        ("ppo", sb3.PPO, dict(n_steps=64, batch_size=32, n_epochs=2)),
    ):
        model = cls("MlpPolicy", env, seed=0, device="cpu", **kw)
        model.learn(150)
        out[name] = folder / f"{name}.zip"
        model.save(out[name])
    return out


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_an_sb3_import_equals_sb3s_own_actor_and_critics(sb3_zips, tmp_path, algo):
    """The oracle of issue 38: on 1000 random states the imported actor equals
    ``model.predict(obs, deterministic=True)`` (SAC: its mean action) within 1e-5, and each
    imported Q-network equals SB3's critic on the same states and actions; the agent's
    Q is the smaller twin."""
    run = import_policy(tmp_path, "cartpole", sb3_zips[algo])
    assert run.status == "imported" and run.config["algorithm"] == "imported"
    agent = load_agent(tmp_path, run.id)
    model = getattr(sb3, algo.upper()).load(sb3_zips[algo], device="cpu")
    obs = _random_states(5)
    theirs, _ = model.predict(obs, deterministic=True)
    ours = agent.act(obs[None])[0]
    np.testing.assert_allclose(ours, theirs, atol=1e-5, rtol=0)
    assert np.ptp(theirs) > 1e-3  # the policy is not a constant: the check can fail
    actions = np.random.default_rng(1).uniform(-1, 1, size=(STATES, 1)).astype(np.float32)
    with torch.no_grad():
        twins = [
            q.numpy()[:, 0] for q in model.critic(torch.from_numpy(obs), torch.from_numpy(actions))
        ]
    each = agent.q_values(obs[None], actions[None])[:, 0]
    assert len(each) == len(twins) == 2
    for k in range(2):
        np.testing.assert_allclose(each[k], twins[k], atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(
        agent.q_value(obs[None], actions[None])[0], np.minimum(*twins), atol=1e-5, rtol=1e-5
    )
    with RunStore(tmp_path) as store:
        (ckpt,) = store.checkpoints(run.id)
        assert ckpt.tag == "imported"
        source = next(e.data for e in store.events_after(run.id) if e.kind == "imported")
    assert source["format"] == f"sb3-{algo}" and source["source"] == f"{algo}.zip"
    assert source["networks"]["actor"][0] == [64, 5]  # the architecture, read from shapes


def test_a_ppo_import_gives_the_gaussian_mean_and_its_value(sb3_zips, tmp_path):
    run = import_policy(tmp_path, "cartpole", sb3_zips["ppo"], name="ppo run")
    agent = load_agent(tmp_path, run.id)
    model = sb3.PPO.load(sb3_zips["ppo"], device="cpu")
    obs = _random_states(5, seed=2)
    theirs, _ = model.predict(obs, deterministic=True)  # the mean, clipped to the bounds
    np.testing.assert_allclose(agent.act(obs[None])[0], theirs, atol=1e-5, rtol=0)
    with torch.no_grad():
        v = model.policy.predict_values(torch.from_numpy(obs)).numpy()[:, 0]
    q = agent.q_value(obs[None], theirs[None])[0]  # V(s): the action is not read
    np.testing.assert_allclose(q, v, atol=1e-5, rtol=1e-5)
    assert run.name == "ppo run" and agent.learners.critic_kind == "v"


def test_a_policy_of_another_size_is_refused_naming_both_sizes(sb3_zips, tmp_path):
    with pytest.raises(PolicyFormatError, match=r"reads 5 observations; task 'pendulum' has 3"):
        import_policy(tmp_path, "pendulum", sb3_zips["td3"])
    with pytest.raises(PolicyFormatError, match="unknown task 'nope'"):
        import_policy(tmp_path, "nope", sb3_zips["td3"])
    with RunStore(tmp_path) as store:
        assert store.list_runs() == []  # nothing stored for a refused file


class _Payload:
    """Unpickling this creates the file ``path``: what a hostile policy file would do."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _rezip(source: Path, target: Path, replace: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, replace.pop(name, src.read(name)))
        for name, body in replace.items():
            dst.writestr(name, body)
    return target


def test_a_pickle_payload_never_runs(sb3_zips, tmp_path):
    """The payload where SB3 keeps pickles (``data``'s ``:serialized:`` entries and
    ``pytorch_variables.pth``) is never decoded: the policy imports and the file never
    appears. As ``policy.pth`` itself it is refused, naming the member; the file still
    never appears."""
    marker = tmp_path / "pwned"
    payload = pickle.dumps(_Payload(marker))
    with zipfile.ZipFile(sb3_zips["td3"]) as z:
        data = json.loads(z.read("data"))
    data["policy_class"][":serialized:"] = base64.b64encode(payload).decode()
    data["observation_space"][":serialized:"] = base64.b64encode(payload).decode()
    hidden = _rezip(
        sb3_zips["td3"],
        tmp_path / "hidden.zip",
        {"data": json.dumps(data).encode(), "pytorch_variables.pth": payload},
    )
    run = import_policy(tmp_path / "store", "cartpole", hidden)
    assert run.status == "imported"
    load_agent(tmp_path / "store", run.id).act(np.zeros((1, 1, 5)))
    assert not marker.exists()

    as_weights = _rezip(sb3_zips["td3"], tmp_path / "weights.zip", {"policy.pth": payload})
    with pytest.raises(PolicyFormatError, match=r"member 'policy.pth' is not a plain tensor"):
        import_policy(tmp_path / "store", "cartpole", as_weights)
    as_data = _rezip(sb3_zips["td3"], tmp_path / "data.zip", {"data": payload})
    with pytest.raises(PolicyFormatError, match=r"member 'data' is not JSON"):
        import_policy(tmp_path / "store", "cartpole", as_data)
    only = tmp_path / "only.zip"
    with zipfile.ZipFile(only, "w") as z:
        z.writestr("model.pkl", payload)
    with pytest.raises(
        PolicyFormatError, match=r"neither a Stable-Baselines3 zip .* holds model.pkl"
    ):
        import_policy(tmp_path / "store", "cartpole", only)
    assert not marker.exists()


def test_zip_bombs_and_crowded_zips_are_refused(tmp_path):
    bomb = tmp_path / "bomb.zip"
    with (
        zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as z,
        z.open("policy.pth", "w") as f,  # 257 MiB of zeros deflate to ~0.3 MiB
    ):
        chunk = bytes(2**20)
        for _ in range(257):
            f.write(chunk)
    assert bomb.stat().st_size < 2 * 2**20
    with pytest.raises(PolicyFormatError, match="inflates to more than 256 MiB"):
        import_policy(tmp_path, "cartpole", bomb)
    crowded = tmp_path / "crowded.zip"
    with zipfile.ZipFile(crowded, "w") as z:
        for i in range(MAX_MEMBERS + 1):
            z.writestr(f"m{i}", b"")
    with pytest.raises(PolicyFormatError, match=f"holds {MAX_MEMBERS + 1} members"):
        import_policy(tmp_path, "cartpole", crowded)
    with pytest.raises(PolicyFormatError, match="not a zip file"):
        (tmp_path / "x.zip").write_bytes(b"not a zip")
        import_policy(tmp_path, "cartpole", tmp_path / "x.zip")


# -- CleanRL-style state dicts with a manifest ----------------------------------------------
class CleanActor(nn.Module):
    """CleanRL's TD3 actor: fc1, fc2, fc_mu, tanh, then action_scale and action_bias."""

    def __init__(self, n_obs: int, n_act: int, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.fc1, self.fc2, self.fc_mu = (
            nn.Linear(n_obs, 32),
            nn.Linear(32, 32),
            nn.Linear(32, n_act),
        )
        self.register_buffer("action_scale", torch.tensor((high - low) / 2, dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2, dtype=torch.float32))

    def forward(self, x):
        x = torch.relu(self.fc2(torch.relu(self.fc1(x))))
        return torch.tanh(self.fc_mu(x)) * self.action_scale + self.action_bias


class CleanQ(nn.Module):
    def __init__(self, n_in: int) -> None:
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(n_in, 32), nn.Linear(32, 32), nn.Linear(32, 1)

    def forward(self, x, a):
        return self.fc3(torch.relu(self.fc2(torch.relu(self.fc1(torch.cat([x, a], 1))))))


MANIFEST = """
weights = "td3.cleanrl_model"
activation = "relu"
observations = {order}

[actor]
part = 0
layers = ["fc1", "fc2", "fc_mu"]
output = "tanh-affine"
scale = "action_scale"
offset = "action_bias"

[[critics]]
part = 1
layers = ["fc1", "fc2", "fc3"]
actions = "task"
"""


def test_a_state_dict_with_a_manifest_imports_as_cleanrl_wrote_it(tmp_path):
    """CleanRL saves ``(actor, qf1)`` state dicts in one file; the manifest names the
    layers and the order the network reads the observations in (here reversed)."""
    from flexrl_core.tasks import task_spec

    spec = task_spec("reacher")
    low, high = np.array(spec.action_low), np.array(spec.action_high)
    torch.manual_seed(0)
    actor, qf = (
        CleanActor(spec.n_observations, spec.n_actions, low, high),
        CleanQ(spec.n_observations + spec.n_actions),
    )
    torch.save((actor.state_dict(), qf.state_dict()), tmp_path / "td3.cleanrl_model")
    order = list(reversed(spec.observation_names))
    (tmp_path / "flexrl-policy.toml").write_text(MANIFEST.format(order=json.dumps(order)))
    run = import_policy(tmp_path / "store", "reacher", tmp_path / "flexrl-policy.toml")
    agent = load_agent(tmp_path / "store", run.id)
    obs = _random_states(spec.n_observations, seed=3)
    with torch.no_grad():
        net_obs = torch.from_numpy(obs[:, ::-1].copy())  # the network's own order
        want = actor(net_obs).numpy()
        acts = np.random.default_rng(4).uniform(low, high, size=(STATES, spec.n_actions))
        q_want = qf(net_obs, torch.from_numpy(acts.astype(np.float32))).numpy()[:, 0]
    np.testing.assert_allclose(agent.act(obs[None])[0], want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(
        agent.q_value(obs[None], acts[None])[0], q_want, atol=1e-5, rtol=1e-5
    )

    bundle = tmp_path / "bundle.zip"  # the same two files zipped, as the dashboard takes them
    with zipfile.ZipFile(bundle, "w") as z:
        z.write(tmp_path / "flexrl-policy.toml", "flexrl-policy.toml")
        z.write(tmp_path / "td3.cleanrl_model", "td3.cleanrl_model")
    again = load_agent(tmp_path / "store", import_policy(tmp_path / "store", "reacher", bundle).id)
    np.testing.assert_array_equal(again.act(obs[None]), agent.act(obs[None]))

    bad = tomllib.loads(MANIFEST.format(order=json.dumps(order)))
    bad["actor"]["layers"] = ["fc1", "fc9"]
    (tmp_path / "bad.toml").write_text(
        MANIFEST.format(order=json.dumps(order)).replace('"fc2", "fc_mu"]', '"fc9"]', 1)
    )
    with pytest.raises(
        PolicyFormatError, match=r"no tensor 'fc9.weight' .* its layers: fc1.weight"
    ):
        import_policy(tmp_path / "store", "reacher", tmp_path / "bad.toml")


# -- the imported run in the API ------------------------------------------------------------
def test_an_uploaded_policy_is_inspected_like_any_run(sb3_zips, tmp_path):
    """Upload through ``POST /api/imports``, then the views a trained run has: its
    rollout, actor and critic surfaces, coupling and calibration; a launch of algorithm
    'imported' is refused, naming the field."""
    app = create_app(Settings(data_dir=tmp_path, viewer_port=None, trusted_hosts=None))
    with TestClient(app) as client:
        body = sb3_zips["sac"].read_bytes()
        r = client.post(
            "/api/imports?task=cartpole&filename=sac.zip&name=sb3-sac",
            content=body,
            headers={"Content-Type": "application/octet-stream"},
        )
        assert r.status_code == 201, r.text
        run = r.json()
        assert run["status"] == "imported" and run["source"]["format"] == "sb3-sac"
        assert run["resumable"] is False and run["name"] == "sb3-sac"
        base = f"/api/runs/{run['id']}/checkpoints/imported"
        rollout = client.get(f"{base}/rollout?steps=50")
        assert rollout.status_code == 200, rollout.text
        states = np.asarray(rollout.json()["states"])[:-1]
        agent = load_agent(tmp_path, run["id"])
        np.testing.assert_allclose(rollout.json()["actions"], agent.act(states[None])[0], atol=1e-5)
        actor = client.post(f"{base}/surface", json={"x": "cart/x", "y": "cart/x_vel", "grid": 5})
        assert actor.status_code == 200, actor.text
        critic = client.post(
            f"{base}/surface", json={"kind": "critic", "x": "cart/x", "y": "cart/force", "grid": 5}
        )
        assert critic.status_code == 200, critic.text
        assert np.ptp(critic.json()["z"]) > 0
        for network in ("actor", "critic"):
            c = client.get(f"{base}/coupling?network={network}&starts=2")
            assert c.status_code == 200, c.text
        cal = client.get(f"{base}/calibration?starts=2")
        assert cal.status_code == 200, cal.text
        runs = f"/api/runs/{run['id']}"
        compare = client.get(f"{runs}/compare?a=imported&b=imported&steps=30")
        assert compare.status_code == 200, compare.text
        strip = client.get(f"{runs}/filmstrip.png?tag=imported&steps=30&every=10")
        assert strip.status_code in (200, 503), strip.text  # 503: no OpenGL here
        assert strip.status_code == 503 or strip.content[:4] == b"\x89PNG"

        wrong = client.post("/api/imports?task=pendulum&filename=sac.zip", content=body)
        assert wrong.status_code == 422 and "task 'pendulum' has 3" in wrong.text
        junk = client.post("/api/imports?task=cartpole&filename=x.zip", content=b"junk")
        assert junk.status_code == 422 and "not a zip file" in junk.text
        launch = client.post(
            "/api/runs", json={"config": {"task": "cartpole", "algorithm": "imported"}}
        )
        assert launch.status_code == 422
        assert launch.json()["detail"][0]["loc"][-1] == "algorithm"

        ppo = client.post(
            "/api/imports?task=cartpole&filename=ppo.zip", content=sb3_zips["ppo"].read_bytes()
        ).json()
        coupling = client.get(f"/api/runs/{ppo['id']}/checkpoints/imported/coupling?network=critic")
        assert coupling.status_code == 409 and "V(s)" in coupling.text
        assert (
            client.get(
                f"/api/runs/{ppo['id']}/checkpoints/imported/calibration?starts=2"
            ).status_code
            == 200
        )


# -- and back out ---------------------------------------------------------------------------
def test_export_policy_runs_in_onnxruntime_and_torchscript_as_agent_act(tmp_path):
    """A flexible DDPG run's stage-0 checkpoint: the exported actor applies the stage's
    masks (cartpole 2 unseen, its force 0) and equals ``agent.act`` to 1e-5."""
    ort = pytest.importorskip("onnxruntime")
    config = ExperimentConfig(
        task="two_cartpoles", experiments=2, episodes=2, episode_steps=20, device="cpu",
        actor_hidden=16, critic_hidden=16, batch_size=8, eval_starts=1, eval_interval=1,
        warmup_episodes=0, seed=3,
        curriculum=[{"states": ["cart1/*"], "actions": ["cart1/*"]}, {"start_episode": 1}],
    )  # fmt: skip
    result = train(config, data_dir=tmp_path)
    agent = load_agent(tmp_path, result.run_id, "stage-0-end")
    assert agent.stage == 0
    obs = _random_states(10, seed=5)
    want = agent.act(np.stack([obs, obs]))[1]  # experiment 1
    assert np.all(want[:, 1] == 0) and np.ptp(want[:, 0]) > 0
    out = tmp_path / "actor.onnx"
    cli = [sys.executable, "-m", "flexrl_core.cli", "--data", str(tmp_path), "export-policy"]
    done = subprocess.run(
        [*cli, result.run_id, "--checkpoint", "stage-0-end", "--experiment", "1",
         "--format", "onnx", "-o", str(out)],
        capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    session = ort.InferenceSession(str(out))
    got = session.run(None, {"observation": obs})[0]
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["flexrl.task"] == "two_cartpoles"
    script = export_policy(
        tmp_path, result.run_id, tmp_path / "a.pt", "torchscript", "stage-0-end", 1
    )
    with torch.no_grad():
        got = torch.jit.load(str(script))(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    bad = subprocess.run(
        [*cli, result.run_id, "--experiment", "7", "--format", "onnx"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2 and "experiments 0..1" in bad.stderr


def test_flexrl_import_on_the_command_line(sb3_zips, tmp_path):
    cli = [sys.executable, "-m", "flexrl_core.cli", "--data", str(tmp_path)]
    done = subprocess.run(
        [*cli, "import", str(sb3_zips["td3"]), "--task", "cartpole", "--name", "td3"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "sb3-td3" in done.stdout and "critic: q" in done.stdout
    listed = subprocess.run([*cli, "runs"], capture_output=True, text=True, timeout=60)
    assert "imported" in listed.stdout and "td3" in listed.stdout
    run_id = listed.stdout.splitlines()[1].split()[0]
    resumed = subprocess.run([*cli, "resume", run_id], capture_output=True, text=True, timeout=60)
    assert resumed.returncode != 0
    refused = subprocess.run(
        [*cli, "import", str(sb3_zips["td3"]), "--task", "reacher"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert refused.returncode == 2 and "task 'reacher' has" in refused.stderr
    assert "Traceback" not in refused.stderr
