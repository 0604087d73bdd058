"""Policies and the closed loop: msgpack-numpy, the openpi protocol on loopback, failure handling, VITA padding."""

import json
import re
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from echoarena.arena import START_JOINTS, EpisodeSpec, TwinEnvironment, run_episodes
from echoarena.twin.env import TwinConfig
from echoarena_client.msgpack_numpy import packb, unpackb
from policies import registry
from policies.base import PolicyObservation, PolicySpec
from policies.openpi import OpenPIPolicy, OpenPIServer
from policies.visual_servo import VisualServoPolicy


def test_msgpack_numpy_round_trip():
    msg = {
        "a": np.arange(12, dtype=np.float32).reshape(3, 4),
        "b": np.uint8(7),
        "c": [np.int64(3), "x"],
        "img": np.zeros((2, 8, 8, 3), np.uint8),
    }
    out = unpackb(packb(msg))
    np.testing.assert_array_equal(out["a"], msg["a"])
    assert out["a"].dtype == np.float32 and not out["a"].flags.writeable
    assert out["b"] == 7 and out["b"].dtype == np.uint8 and out["c"][1] == "x"
    with pytest.raises(ValueError, match="unsupported dtype"):
        packb({"x": np.array([1 + 2j])})


class _Hold:
    """Holds the start pose; variants break the contract in one way each."""

    def __init__(self, mode="ok"):
        self.mode = mode
        self.spec = PolicySpec(family="test", horizon=15, views=("side", "wrist", "front"), image_size=(48, 48))
        self.seen = []

    def reset(self, instruction):
        pass

    def infer(self, obs):
        self.seen.append(obs)
        a = np.tile(START_JOINTS, (15, 1))
        if self.mode == "shape":
            return a[:, :7]
        if self.mode == "nan":
            a[3, 2] = np.nan
        if self.mode == "limits":
            a[0, 0] = 5.0
        if self.mode == "raise":
            raise RuntimeError("bug in policy")
        if self.mode == "slow":
            import time

            time.sleep(3)
        return a


def test_loop_records_each_policy_failure_and_goes_on():
    modes = ["ok", "shape", "nan", "limits", "raise", "slow"]
    pols = {m: _Hold(m) for m in modes}
    env = TwinEnvironment(TwinConfig(image_size=(32, 32)))
    specs = [EpisodeSpec("push_blue_target", 3, m) for m in modes]
    recs = run_episodes(env, specs, lambda s: pols[s.policy], timeout_s=1.0)
    by = {r.spec.policy: r for r in recs}
    assert by["ok"].failure is None and by["ok"].steps == 60 and by["ok"].outcome["success"] is False
    assert len(by["ok"].frames["side"]) == 61 and len(by["ok"].ee_poses) == 60
    assert "expected [H, 8]" in by["shape"].failure
    assert "policy actions[3][2]" in by["nan"].failure and "finite" in by["nan"].failure
    assert "outside its limits" in by["limits"].failure
    assert "RuntimeError: bug in policy" in by["raise"].failure
    assert "timed out after 1 s" in by["slow"].failure
    # VITA: the view the twin lacks arrives zero-filled and masked; the others are resized to the policy's size.
    obs = pols["ok"].seen[0]
    assert obs.view_mask == {"side": True, "wrist": True, "front": False}
    assert obs.frames["front"].shape == (1, 48, 48, 3) and not obs.frames["front"].any()
    assert obs.frames["side"].shape == (1, 48, 48, 3) and obs.frames["side"].any()
    np.testing.assert_allclose(pols["ok"].seen[1].state, START_JOINTS)  # proprioception = last command


def test_visual_servo_expert_solves_the_twin_from_pixels():
    env = TwinEnvironment()
    specs = [EpisodeSpec("pick_place_red", 1000 + k, "servo-expert") for k in range(3)]
    recs = run_episodes(env, specs, lambda s: registry.make(s.policy, s.seed))
    assert sum(r.outcome["success"] for r in recs) >= 2, [r.outcome for r in recs]


def test_visual_servo_holds_for_a_whole_chunk_once_its_plan_is_done():
    """A world model pays one 15-frame round per call whatever the chunk's length: a finished plan must not drip
    single hold actions (one call per step), as the servo policy once did."""

    pol = registry.make("servo-shaky", seed=3)
    pol.reset("push the blue cube onto the orange target")
    frames = {v: np.zeros((1, 96, 96, 3), np.uint8) for v in ("side", "wrist")}
    obs = PolicyObservation(
        frames, START_JOINTS, "push the blue cube onto the orange target", 0, {"side": True, "wrist": True}
    )
    pol._plan = iter([START_JOINTS.copy() for _ in range(4)])  # four planned actions left
    assert pol.infer(obs).shape == (15, 8)  # the four, then holds
    assert pol.infer(obs).shape == (15, 8)  # plan exhausted: a whole chunk of holds
    pol._plan = iter([START_JOINTS.copy(), None, START_JOINTS.copy()])  # a servo point still ends a chunk early
    assert pol.infer(obs).shape == (1, 8)


def test_openpi_protocol_on_loopback_matches_in_process():
    spec = EpisodeSpec("pick_place_red", 1001, "served")
    env = TwinEnvironment()
    local = run_episodes(env, [spec], lambda s: VisualServoPolicy(seed=s.seed))[0]
    with OpenPIServer(lambda seed: VisualServoPolicy(seed=seed), metadata={"policy": "servo-expert"}) as srv:
        assert urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/healthz", timeout=5).status == 200
        remote_pol = OpenPIPolicy(srv.uri, VisualServoPolicy().spec, seed=1001)
        remote = run_episodes(env, [spec], lambda s: remote_pol)[0]
        assert remote_pol.metadata == {"policy": "servo-expert"}
    assert remote.failure is None
    np.testing.assert_array_equal(np.stack(remote.commands), np.stack(local.commands))
    assert remote.outcome == local.outcome


def test_openpi_server_error_becomes_a_recorded_failure():
    class Broken(_Hold):
        def infer(self, obs):
            raise ValueError("weights not loaded")

    with OpenPIServer(lambda seed: Broken()) as srv:
        pol = OpenPIPolicy(srv.uri, _Hold().spec)
        rec = run_episodes(
            TwinEnvironment(TwinConfig(image_size=(32, 32))), [EpisodeSpec("push_blue_target", 0, "x")], lambda s: pol
        )[0]
    assert rec.failure and "openpi server failed: ValueError: weights not loaded" in rec.failure
    pol = OpenPIPolicy("ws://127.0.0.1:9", _Hold().spec, timeout_s=2)
    rec = run_episodes(
        TwinEnvironment(TwinConfig(image_size=(32, 32))), [EpisodeSpec("push_blue_target", 0, "x")], lambda s: pol
    )[0]
    assert rec.failure and "cannot reach the openpi server" in rec.failure


def test_rdt_adapter_unified_vector_and_image_order():
    from echoarena.unified_vector import UNIFIED_DIM
    from policies.base import PolicyObservation
    from policies.rdt import RDTPolicy

    class HoldInUnified:
        """Stands in for RDT-1B's step(): records its inputs and answers 'hold', in the unified layout."""

        def step(self, proprio, images, text):
            self.args = (proprio, images, text)
            return np.repeat(proprio, 64, axis=1)

    model = HoldInUnified()
    pol = RDTPolicy(model, text_encoder=lambda s: np.full((1, 3, 8), len(s), np.float32))
    pol.reset("pick up the red cube")
    frames = {
        v: np.stack([np.full((96, 96, 3), 10 * k + i, np.uint8) for k in range(2)])
        for i, v in enumerate(("side", "wrist"))
    }
    obs = PolicyObservation(frames, START_JOINTS, "pick up the red cube", 0, {"side": True, "wrist": True})
    chunk = pol.infer(obs)
    assert chunk.shape == (15, 8)
    np.testing.assert_allclose(chunk, np.tile(START_JOINTS, (15, 1)), atol=1e-6)
    proprio, images, text = model.args
    assert proprio.shape == (1, 1, UNIFIED_DIM) and np.allclose(proprio[0, 0, :7], START_JOINTS[:7])
    assert proprio[0, 0, 10] == 1.0 and pol.state_mask[:7].all() and not pol.state_mask[50:].any()
    assert pol.state_mask[30:39].all()  # end-effector pose from FK
    assert [None if im is None else int(im[0, 0, 0]) for im in images] == [0, 1, None, 10, 11, None]
    assert text.shape == (1, 3, 8)


def test_http_policy_transport_on_loopback():
    from policies.http_policy import HTTPPolicy, HTTPPolicyServer

    spec = EpisodeSpec("pick_place_red", 1002, "served")
    env = TwinEnvironment()
    local = run_episodes(env, [spec], lambda s: VisualServoPolicy(seed=s.seed))[0]
    with HTTPPolicyServer(lambda seed: VisualServoPolicy(seed=seed)) as srv:
        assert urllib.request.urlopen(srv.url + "/healthz", timeout=5).status == 200
        remote = run_episodes(env, [spec], lambda s: HTTPPolicy(srv.url, VisualServoPolicy().spec, seed=s.seed))[0]
        bad = HTTPPolicy(srv.url, VisualServoPolicy().spec)
        bad.session = "nope"
        with pytest.raises(Exception, match="404: unknown session"):
            bad.infer(_obs_like())
    assert remote.failure is None
    np.testing.assert_array_equal(np.stack(remote.commands), np.stack(local.commands))


def _obs_like():
    from policies.base import PolicyObservation

    return PolicyObservation({"side": np.zeros((1, 96, 96, 3), np.uint8)}, START_JOINTS, "x", 0, {"side": True})


@pytest.mark.parametrize("family", ["act", "dp"])
def test_learned_policy_trains_saves_budgets_and_acts_in_the_loop(tmp_path, family):
    from echoarena.twin.generate import GenerateConfig, generate
    from policies.learned import LearnedPolicy
    from policies.train_policy import PolicyTrainConfig, train_policy

    data = tmp_path / "data"
    generate(
        GenerateConfig(
            tasks=("push_blue_target", "pick_place_red"), episodes=2, out=data, image_size=(32, 32), workers=1
        ),
        progress=False,
    )
    cfg = PolicyTrainConfig(
        family=family,
        data=[str(data)],
        out=str(tmp_path / "pol"),
        steps=4,
        save_at=[2],
        batch_size=4,
        image_size=32,
        all_episodes=True,
        hidden=32,
    )
    out = train_policy(cfg, progress=False)
    assert [p.split("/")[-1] for p in out["saved"]] == ["step-2", "step-4"]
    pol = LearnedPolicy(out["saved"][-1], seed=0)
    assert pol.spec.frames == (2 if family == "dp" else 1) and pol.spec.image_size == (32, 32)
    env = TwinEnvironment(TwinConfig(image_size=(32, 32)))
    rec = run_episodes(env, [EpisodeSpec("push_blue_target", 5, family)], lambda s: pol)[0]
    assert rec.failure is None and rec.steps == 60
    # Task-conditioned: one embedding per instruction seen in training; the task changes the chunk; a task it never
    # saw ends that episode with a recorded failure that names the tasks it knows.
    tasks = json.loads((Path(out["saved"][-1]) / "policy.json").read_text())["tasks"]
    assert tasks == sorted(["push the blue cube onto the orange target", "put the red cube on the plate"])
    obs = PolicyObservation({v: np.zeros((2, 32, 32, 3), np.uint8) for v in pol.spec.views}, START_JOINTS, "", 0)
    chunks = []
    for t in tasks:
        pol.reset(t)
        chunks.append(pol.infer(obs))
    assert chunks[0].shape == (15, 8) and not np.allclose(chunks[0], chunks[1])
    # Normalisation as in each paper: DP min–max to [-1, 1] (its sampler clips there), ACT mean/std.
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    ds = LeRobotV3Dataset(data)
    acts = np.concatenate([ds.arrays(e)["action"] for e in range(len(ds))])
    z = (acts - pol.mean) / pol.std
    if family == "dp":
        moving = acts.max(0) - acts.min(0) > 2e-3
        np.testing.assert_allclose(z.max(0)[moving], 1, atol=1e-4)
        np.testing.assert_allclose(z.min(0)[moving], -1, atol=1e-4)
    else:
        np.testing.assert_allclose(z.mean(0), 0, atol=1e-3)
    # DP's two proprioception steps are consecutive control steps as in training (the command before the last,
    # then the last), not the states of its last two calls, which lie a whole chunk apart.
    if family == "dp":
        last = chunks[-1]
        hist = pol._state_history(last[-1]) * pol.std + pol.mean
        np.testing.assert_allclose(hist, last[-2:], atol=1e-5)
        pol.reset(tasks[0])
        np.testing.assert_allclose(pol._state_history(START_JOINTS) * pol.std + pol.mean, [START_JOINTS] * 2, atol=1e-5)
    rec = run_episodes(env, [EpisodeSpec("stack_green_yellow", 5, family)], lambda s: pol)[0]
    assert "stack the green cube" in rec.failure and "was trained on" in rec.failure
    # Each budget's folder is a named reference policy once it sits in the registry's folder.
    found = registry.learned_policies(tmp_path / "pol")
    assert sorted(found) == ["step-2", "step-4"] and f"{family.upper()} trained on" in found["step-4"].description
    assert found["step-2"].build(0).spec.family == family
    assert found["step-2"].folder == tmp_path / "pol" / "step-2"  # its weights are its version in a leaderboard
    card = (tmp_path / "pol" / "step-4" / "README.md").read_text()
    assert "Command: `echoarena train-policy --family" in card and "Commit: `" in card
    dp_line = "backbone unet, image features: spatial_softmax, encoder stride 8; proprioception steps 2"
    assert (dp_line in card) == (family == "dp")
    with pytest.raises(FileNotFoundError, match="policy.json"):
        LearnedPolicy(tmp_path)
    # A checkpoint folder not (yet) shipped under a name is rolled out by its path, named by it in the summary.
    from echoarena.cli import main

    ckpt = out["saved"][0]
    assert registry.get(ckpt).folder == Path(ckpt) and registry.get(ckpt).build(0).spec.family == family
    args = ["rollout", "--policy", ckpt, "--task", "push_blue_target", "--episodes", "1", "--out", str(tmp_path / "ro")]
    assert main(args) == 0
    line = json.loads((tmp_path / "ro" / "summary.jsonl").read_text())
    assert line["policy"] == ckpt and line["failure"] is None and (tmp_path / "ro" / line["mcap"]).is_file()
    with pytest.raises(ValueError, match=r"holds no policy.json.*train-policy"):
        registry.get(str(tmp_path))
    with pytest.raises(ValueError, match="unknown.*servo-expert"):
        registry.make("no-such-policy")


def test_train_policy_cli_names_a_bad_budget(tmp_path):
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "train-policy", "--family", "dp", "--data", str(tmp_path)]
        + ["--out", str(tmp_path / "p"), "--save-at", "300,abc"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == (
        "echoarena: error: --save-at '300,abc': give whole step counts separated by commas, e.g. 300,1500"
    )
    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "train-policy", "--family", "act", "--data", str(tmp_path)]
        + ["--out", str(tmp_path / "p"), "--shift", "99"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.strip() == "echoarena: error: --shift 99: give 0 (off) up to 15 pixels"
    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "train-policy", "--family", "act", "--data", str(tmp_path)]
        + ["--out", str(tmp_path / "p"), "--image-size", "50"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert r.stderr.strip() == "echoarena: error: --image-size 50: give a multiple of 16 in [32, 256] (default 64)"
    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "train-policy", "--family", "act", "--data", str(tmp_path)]
        + ["--out", str(tmp_path / "p"), "--pool", "avg"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "--pool/--downsample/--state-steps/--backbone set DP's observation encoder" in r.stderr
    assert not (tmp_path / "p").exists()


def test_spatial_softmax_finds_the_hot_cell():
    """A keypoint is the softmax-weighted mean position of its map: one hot cell gives that cell's coordinates."""
    from policies.encoders import SpatialSoftmax

    ss = SpatialSoftmax(channels=2, keypoints=2)
    with torch.no_grad():
        ss.maps.weight.copy_(torch.eye(2)[:, :, None, None])
        ss.maps.bias.zero_()
        ss.log_temperature.fill_(np.log(0.05))  # sharp
    f = torch.zeros(1, 2, 8, 8)
    f[0, 0, 2, 6] = 1.0  # row 2, column 6
    f[0, 1, 7, 0] = 1.0
    kp = ss(f).detach().reshape(2, 2).numpy()  # (x, y) per keypoint, in [-1, 1]
    grid = np.linspace(-1, 1, 8)
    np.testing.assert_allclose(kp[0], [grid[6], grid[2]], atol=1e-3)
    np.testing.assert_allclose(kp[1], [grid[0], grid[7]], atol=1e-3)


def test_dp_checkpoint_without_the_pool_setting_loads_as_the_first_twin_dp(tmp_path):
    """The first shipped DP predates ``pool``: its config loads as the pooled-map encoder it was trained with."""
    from policies.diffusion import DPModel

    old = DPModel(num_views=1, image_size=32, hidden=32, tasks=["t"]).eval()
    old.save_pretrained(tmp_path)
    cfg = json.loads((tmp_path / "config.json").read_text())
    for k in ("pool", "keypoints", "downsample"):
        cfg.pop(k)
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    back = DPModel.from_pretrained(tmp_path, low_cpu_mem_usage=False).eval()
    assert back.config.pool == "avg" and back.config.downsample == 16
    imgs = torch.zeros(1, 1, 2, 32, 32, 3, dtype=torch.uint8)
    st, task = torch.zeros(1, 2, 8), torch.zeros(1, dtype=torch.long)
    torch.testing.assert_close(back.encode(imgs, st, task), old.encode(imgs, st, task))
    new = DPModel(num_views=1, image_size=32, hidden=32, tasks=["t"], pool="spatial_softmax", downsample=8)
    assert new.encode(imgs, st, task).shape == (1, 256)
    # DP-T: the chunk attends to feature-map tokens; the scene changes its noise prediction, and it saves and loads
    dpt = DPModel(num_views=1, image_size=32, hidden=32, tasks=["t"], backbone="transformer", layers=1).eval()
    mem = dpt.encode(imgs, st, task)
    assert mem.shape == (1, 2 * 4 + 2 + 1, 32)  # 2 frames × 2×2 cells, 2 state steps, the task
    x, t = torch.randn(1, 16, 8), torch.tensor([50])
    bright = torch.full_like(imgs, 200)
    assert not torch.allclose(dpt.denoise(x, t, mem), dpt.denoise(x, t, dpt.encode(bright, st, task)))
    dpt.save_pretrained(tmp_path / "dpt")
    back = DPModel.from_pretrained(tmp_path / "dpt", low_cpu_mem_usage=False).eval()
    torch.testing.assert_close(back.denoise(x, t, back.encode(imgs, st, task)), dpt.denoise(x, t, mem))
    # state_steps = 1 sees only the last command: the one before it cannot change the conditioning
    one = DPModel(num_views=1, image_size=32, hidden=32, tasks=["t"], state_steps=1).eval()
    st2 = st.clone()
    st2[:, 0] = 5.0
    torch.testing.assert_close(one.encode(imgs, st2, task), one.encode(imgs, st, task))
    st2[:, 1] = 5.0
    assert not torch.allclose(one.encode(imgs, st2, task), one.encode(imgs, st, task))


def test_random_shift_moves_each_view_rigidly_within_the_pad():
    from policies.train_policy import _random_shift

    imgs = np.zeros((6, 2, 2, 32, 32, 3), np.uint8)
    imgs[..., 16, 16, :] = 255  # one bright pixel in every frame
    out = _random_shift(imgs, 3, np.random.default_rng(0))
    assert out.shape == imgs.shape and out.dtype == np.uint8
    moves = set()
    for b in range(6):
        for v in range(2):
            where = [tuple(np.argwhere(out[b, v, k, :, :, 0] == 255)[0]) for k in range(2)]
            assert where[0] == where[1], "the frames of one sample's view move together"
            dy, dx = where[0][0] - 16, where[0][1] - 16
            assert max(abs(dy), abs(dx)) <= 3
            moves.add((dy, dx))
    assert len(moves) > 3  # a random shift, not a fixed one


def test_reference_benchmark_writes_a_learned_policys_rates_into_its_card_once(tmp_path):
    from benchmarks.common import write_section

    card = tmp_path / "README.md"
    card.write_text("# ACT twin policy\n\n- Command: `echoarena train-policy ...`\n")
    write_section(card, "twin-success", "## Twin success rates\n| all tasks | 0.10 |", "python -m benchmarks...")
    write_section(card, "twin-success", "## Twin success rates\n| all tasks | 0.20 |", "python -m benchmarks...")
    text = card.read_text()
    assert text.startswith("# ACT twin policy\n\n- Command:")
    assert text.count("## Twin success rates") == 1 and "0.20" in text and "0.10" not in text


def test_policy_looks_measures_where_the_gripper_closes():
    """The benchmark's reach point is where the gripper is first commanded to close (or the first half's lowest
    point), and a scripted policy that locates the cube by colour closes on it in every scene."""
    from benchmarks.policy_looks import measure, reach_point

    ee = np.array([[0, 0, 0.3], [0.1, 0, 0.2], [0.2, 0.1, 0.05], [0.3, 0, 0.01], [0.4, 0, 0.3], [0.5, 0, 0.0]])
    np.testing.assert_allclose(reach_point(ee, np.array([1, 1, 0.6, 0.4, 0, 0])), [0.3, 0.0])
    np.testing.assert_allclose(reach_point(ee, np.ones(6)), [0.2, 0.1])  # never closes: the first half's lowest
    m = measure("servo-expert", "pick_place_red", 3)
    assert m["distance_cm"] < 2.0 and m["object_spread_cm"] > 3.0
    assert abs(m["reach_spread_cm"] - m["object_spread_cm"]) < 2.0 and m["follows"] > 0.9  # it follows the cube


def test_train_policy_resumes_exactly(tmp_path):
    """A run split into legs (stopped, then the same command with more steps) gives the weights of a straight run;
    a resume with other settings is refused by name."""
    from safetensors.torch import load_file

    from echoarena.twin.generate import GenerateConfig, generate
    from policies.train_policy import PolicyTrainConfig, train_policy

    data = tmp_path / "data"
    generate(
        GenerateConfig(tasks=("push_blue_target",), episodes=2, out=data, image_size=(32, 32), workers=1),
        progress=False,
    )

    def cfg(out, steps, **kw):
        kw = dict(family="dp", data=[str(data)], out=str(out), steps=steps, batch_size=4, image_size=32) | kw
        return PolicyTrainConfig(all_episodes=True, hidden=32, ckpt_every=2, **kw)

    straight = train_policy(cfg(tmp_path / "a", 5), progress=False)
    first = train_policy(cfg(tmp_path / "b", 3), progress=False)
    assert first["step"] == 3 and first["saved"] == [str(tmp_path / "b" / "step-3")]
    legs = train_policy(cfg(tmp_path / "b", 5), progress=False)
    assert legs["loss"] == straight["loss"]
    a = load_file(tmp_path / "a" / "step-5" / "diffusion_pytorch_model.safetensors")
    b = load_file(tmp_path / "b" / "step-5" / "diffusion_pytorch_model.safetensors")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    with pytest.raises(ValueError, match=r"other settings \(lr\)"):
        train_policy(cfg(tmp_path / "b", 7, lr=1e-3), progress=False)
    with pytest.raises(ValueError, match="already at step 5; ask for more steps"):
        train_policy(cfg(tmp_path / "b", 5), progress=False)


def test_train_policy_vision_init_starts_from_another_policys_encoder(tmp_path):
    """--vision-init copies a trained policy's vision CNN (here ACT's into DP-T); a misfit is refused by name."""
    from safetensors.torch import load_file

    from echoarena.twin.generate import GenerateConfig, generate
    from policies.train_policy import PolicyTrainConfig, train_policy

    data = tmp_path / "data"
    generate(
        GenerateConfig(tasks=("push_blue_target",), episodes=1, out=data, image_size=(32, 32), workers=1),
        progress=False,
    )
    common = dict(data=[str(data)], batch_size=2, image_size=32, all_episodes=True, hidden=32)
    act = train_policy(PolicyTrainConfig("act", out=str(tmp_path / "act"), steps=2, **common), progress=False)
    src = act["saved"][-1]
    dp = PolicyTrainConfig(
        "dp", out=str(tmp_path / "dp"), steps=1, lr=0.0, backbone="transformer", vision_init=src, **common
    )
    out = train_policy(dp, progress=False)
    a = load_file(Path(src) / "diffusion_pytorch_model.safetensors")
    b = load_file(Path(out["saved"][-1]) / "diffusion_pytorch_model.safetensors")
    vision = [k for k in a if k.startswith("vision.")]
    assert vision
    for k in vision:  # lr 0: what it started from is what it saved
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    assert f"vision encoder initialised from `{src}`" in (Path(out["saved"][-1]) / "README.md").read_text()
    unet = PolicyTrainConfig("dp", out=str(tmp_path / "dpu"), steps=1, vision_init=src, **common)  # stride 8
    with pytest.raises(ValueError, match="does not fit this model's.*--downsample 16"):
        train_policy(unet, progress=False)
    with pytest.raises(ValueError, match="--vision-init .*no trained policy there"):
        PolicyTrainConfig("dp", out=str(tmp_path / "x"), vision_init=str(tmp_path), **common)


def test_train_policy_init_continues_a_policy_and_cosine_cools_it(tmp_path):
    """--init starts every weight and the normalisation from a trained policy (lr 0: it saves what it loaded); a
    policy of another shape is refused by name; --lr-schedule cosine runs from --lr down to 0 at --steps."""
    from safetensors.torch import load_file

    from echoarena.twin.generate import GenerateConfig, generate
    from policies.train_policy import PolicyTrainConfig, _lr_at, train_policy

    data = tmp_path / "data"
    generate(
        GenerateConfig(tasks=("push_blue_target",), episodes=1, out=data, image_size=(32, 32), workers=1),
        progress=False,
    )
    common = dict(data=[str(data)], batch_size=2, image_size=32, all_episodes=True, hidden=32)
    src = train_policy(PolicyTrainConfig("act", out=str(tmp_path / "act"), steps=2, **common), progress=False)
    src = src["saved"][-1]
    cool = PolicyTrainConfig("act", out=str(tmp_path / "cool"), steps=1, lr=0.0, init=src, **common)
    out = Path(train_policy(cool, progress=False)["saved"][-1])
    weights = "diffusion_pytorch_model.safetensors"
    a, b = load_file(Path(src) / weights), load_file(out / weights)
    assert set(a) == set(b)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    theirs, ours = json.loads((Path(src) / "policy.json").read_text()), json.loads((out / "policy.json").read_text())
    assert ours["action_mean"] == theirs["action_mean"] and ours["action_std"] == theirs["action_std"]
    assert f"initialised from `{src}` (2 steps before this run's)" in (out / "README.md").read_text()
    assert ours["init_steps"] == 2 and theirs["init_steps"] == 0
    wide = PolicyTrainConfig("act", out=str(tmp_path / "wide"), steps=1, init=src, **{**common, "hidden": 64})
    with pytest.raises(ValueError, match="--init .*another shape.*hidden 32 here 64"):
        train_policy(wide, progress=False)
    with pytest.raises(ValueError, match="--init .*no trained policy there"):
        PolicyTrainConfig("act", out=str(tmp_path / "x"), init=str(tmp_path), **common)
    with pytest.raises(ValueError, match="--lr-schedule 'linear'"):
        PolicyTrainConfig("act", out=str(tmp_path / "x"), lr_schedule="linear", **common)
    cos = PolicyTrainConfig("act", out=str(tmp_path / "x"), steps=100, lr=1e-3, lr_schedule="cosine", **common)
    assert _lr_at(cos, 1) == 1e-3 and abs(_lr_at(cos, 51) - 5e-4) < 1e-12 and _lr_at(cos, 100) < 1e-6
    assert _lr_at(PolicyTrainConfig("act", out="x", steps=100, lr=1e-3, **common), 100) == 1e-3


def test_a_policy_server_is_named_by_its_address():
    """``ws://HOST:PORT?…`` (openpi) and ``http://HOST:PORT?…`` name a served policy; the query is its spec, checked
    before any episode, and is not part of the address it connects to."""
    from policies import registry
    from policies.openpi import OpenPIPolicy

    name = "ws://127.0.0.1:8000/?views=base_0_rgb,wrist_0_rgb&size=224x224&horizon=10&format=droid&timeout=5"
    pol = registry.make(name, seed=3)
    assert isinstance(pol, OpenPIPolicy) and pol.uri == "ws://127.0.0.1:8000/" and pol.fmt == "droid"
    assert pol.spec.views == ("base_0_rgb", "wrist_0_rgb") and pol.spec.image_size == (224, 224)
    assert pol.spec.horizon == 10 and pol.timeout == 5.0 and pol.seed == 3
    assert registry.make("http://localhost:9000?views=front").spec.views == ("front",)
    bad = {
        "ws://127.0.0.1?views=front": "host and port",
        "ws://127.0.0.1:8000?view=front": "unknown query key(s) ['view']",
        "ws://127.0.0.1:8000?size=224": "give HxW",
        "ws://127.0.0.1:8000?horizon=0": "horizon=0 must be at least 1",
        "ws://127.0.0.1:8000?format=json": "format='json'",
        "http://127.0.0.1:8000?format=droid": "format= is for openpi",
        "ws://127.0.0.1:8000?state=pixels": "PolicySpec.state",
        "ws://127.0.0.1:8000?timeout=-1": "timeout=-1",
    }
    for n, message in bad.items():
        with pytest.raises(ValueError, match=re.escape(message)):
            registry.get(n)


def test_servo_spec_names_its_knobs_and_acts_as_the_named_servo_with_them():
    """``servo:noise=0.02`` is servo-shaky's skill by another name: the same commands on the same scene; bad knobs
    are refused with the knob named."""
    spec = registry.get("servo:noise=0.02,servo=on")
    assert spec.skill == "noise=0.02, servo=True"
    env = TwinEnvironment()
    named, knobs = (
        run_episodes(env, [EpisodeSpec("pick_place_red", 1002, p)], lambda s: registry.make(s.policy, s.seed))[0]
        for p in ("servo-shaky", "servo:noise=0.02")
    )
    np.testing.assert_array_equal(np.stack(named.commands), np.stack(knobs.commands))
    assert registry.get("servo:confusion=0.85,servo=off").build(0).skill == registry.get("servo-lost").build(0).skill
    for bad, says in [
        ("servo:nois=0.1", "unknown servo knob 'nois'"),
        ("servo:noise=lots", "noise='lots' is not a number"),
        ("servo:noise=nan", "outside"),
        ("servo:confusion=1.5", "confusion=1.5 is outside [0.0, 1.0]"),
        ("servo:servo=maybe", "servo=on or servo=off"),
        ("servo:noise", "is not key=value"),
        ("servo:noise=0.1,noise=0.2", "given twice"),
    ]:
        with pytest.raises(ValueError, match=re.escape(says)):
            registry.get(bad)
