"""World model: action interfaces, image metrics, VAE + DiT training (exact resume), sampling, fidelity, bad input."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from diffusers import DDPMScheduler

from echoarena import robots
from echoarena.data.lerobot_v3 import LeRobotV3Dataset
from echoarena.geometry import compose_deltas, pos_rot6d_to_pose
from echoarena.kinematics import Kinematics
from echoarena.twin.env import START_JOINTS
from echoarena.twin.generate import GenerateConfig, generate
from echoarena.wm.fidelity import FidelityConfig, run_fidelity
from echoarena.wm.interfaces import ActionInterface
from echoarena.wm.metrics_image import psnr, ssim
from echoarena.wm.train import TrainConfig, train
from echoarena.wm.vae import TwinVAEConfig, train_vae
from echoarena.wm.world_model import WorldModel

# -- interfaces ----------------------------------------------------------------------------------------------------


def _random_chunk(emb, rng, T):
    lo, hi = emb.action_bounds()
    return lo + (hi - lo) * rng.uniform(0.1, 0.9, size=(T, emb.action_dim))


@pytest.mark.parametrize("name", ["panda", "baxter"])
def test_interfaces_match_forward_kinematics(name):
    emb = robots.get(name)
    kin = Kinematics(emb)
    rng = np.random.default_rng(1)
    chunk, start = _random_chunk(emb, rng, 15), _random_chunk(emb, rng, 1)[0]
    joint = ActionInterface("joint", emb).raw_features(chunk, start)
    np.testing.assert_allclose(joint, chunk, atol=1e-6)
    pose = ActionInterface("ee_pose", emb).raw_features(chunk, start)
    delta = ActionInterface("ee_delta", emb).raw_features(chunk, start)
    per_arm = 10
    assert pose.shape == delta.shape == (15, per_arm * len(emb.arms))
    g = kin.fk_all(chunk)
    g0 = kin.fk_all(start[None])[0]
    for k, (_, _, gi) in enumerate(emb.arm_slices()):
        cols = slice(k * per_arm, k * per_arm + 9)
        np.testing.assert_allclose(pos_rot6d_to_pose(pose[:, cols].astype(np.float64)), g[:, k], atol=1e-5)
        # Composing the IRASim deltas from the start pose gives back the absolute poses.
        d = pos_rot6d_to_pose(delta[:, cols].astype(np.float64))
        np.testing.assert_allclose(compose_deltas(g0[k], d)[1:], g[:, k], atol=1e-4)
        np.testing.assert_allclose(pose[:, k * per_arm + 9], chunk[:, gi], atol=1e-6)


def test_interface_rejects_bad_input():
    emb = robots.get("panda")
    it = ActionInterface("joint", emb)
    chunk = _random_chunk(emb, np.random.default_rng(0), 5)
    chunk[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"actions\[2\]\[3\]"):
        it.raw_features(chunk, chunk[0])
    with pytest.raises(ValueError, match="unknown"):
        ActionInterface("cartesian", emb)
    with pytest.raises(RuntimeError, match="normalisation"):
        it.features(_random_chunk(emb, np.random.default_rng(0), 5), chunk[0])


# -- metrics -------------------------------------------------------------------------------------------------------


def test_psnr_and_ssim():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, size=(4, 32, 32, 3), dtype=np.uint8)
    assert np.all(psnr(a, a) == 100.0)
    np.testing.assert_allclose(ssim(a, a), 1.0, atol=1e-9)
    b = a.astype(np.int16) + 10  # a constant offset of 10 grey levels: MSE 100 where nothing clips
    b = np.clip(b, 0, 255).astype(np.uint8)
    mask = a.astype(int) + 10 <= 255
    mse = np.where(mask, 100.0, (b.astype(float) - a) ** 2).mean(axis=(1, 2, 3))
    np.testing.assert_allclose(psnr(b, a), 10 * np.log10(255**2 / mse), rtol=1e-9)
    noise = rng.integers(0, 256, size=a.shape, dtype=np.uint8)
    s = ssim(noise, a)
    assert s.shape == (4,) and np.all(s < 0.1)
    np.testing.assert_allclose(ssim(noise, a), ssim(a, noise), atol=1e-12)
    smooth = np.repeat(np.repeat(a[:, ::4, ::4], 4, 1), 4, 2)
    assert np.all(ssim(smooth, smooth) > ssim(smooth, noise))
    # The separable filter equals SSIM's definition with the full 11×11 Gaussian window, computed directly.
    g = np.exp(-((np.arange(11) - 5.0) ** 2) / (2 * 1.5**2))
    win = np.outer(g, g) / np.outer(g, g).sum()
    x, y = smooth[0].astype(np.float64), noise[0].astype(np.float64)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    vals = []
    for c in range(3):
        for i in range(32 - 10):
            for j in range(32 - 10):
                px, py = x[i : i + 11, j : j + 11, c], y[i : i + 11, j : j + 11, c]
                mx, my = (win * px).sum(), (win * py).sum()
                vx, vy = (win * px * px).sum() - mx**2, (win * py * py).sum() - my**2
                cxy = (win * px * py).sum() - mx * my
                vals.append(((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2)))
    np.testing.assert_allclose(ssim(smooth[:1], noise[:1])[0], np.mean(vals), rtol=1e-10)


# -- training, sampling, fidelity (tiny models on a tiny twin dataset) -------------------------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("wm")
    data = root / "data"
    generate(
        GenerateConfig(tasks=("push_blue_target",), episodes=3, out=data, image_size=(32, 32), workers=1, seed=7),
        progress=False,
    )
    vae = root / "vae"
    metrics = train_vae([data], vae, TwinVAEConfig(steps=3, batch_size=4), progress=False)
    return {"root": root, "data": data, "vae": vae, "vae_metrics": metrics, "cache": root / "cache"}


def _cfg(tiny, out, **kw):
    return TrainConfig(
        data=[str(tiny["data"])],
        out=str(out),
        vae=str(tiny["vae"]),
        preset="tiny",
        cache=str(tiny["cache"]),
        ckpt_every=2,
        val_every=2,
        val_clips=4,
        **kw,
    )


def _weights(run):
    from echoarena.wm.dit import ActionDiT

    return {
        k: v.clone()
        for k, v in ActionDiT.from_pretrained(run / "checkpoint" / "dit", low_cpu_mem_usage=False).state_dict().items()
    }


def test_vae_folder_is_a_diffusers_autoencoder(tiny):
    from diffusers import AutoencoderKL

    vae = AutoencoderKL.from_pretrained(tiny["vae"], low_cpu_mem_usage=False)
    assert vae.config.scaling_factor == pytest.approx(tiny["vae_metrics"]["scaling_factor"])
    assert tiny["vae_metrics"]["image_size"] == [32, 32]


def test_latent_blend_pairs_frames_of_one_view_and_targets_the_mean_of_their_pixels(tiny, tmp_path):
    """--latent-blend: a frame is paired with one of the same clip (episode and camera) at most --blend-gap frames
    away — never a validation frame, itself where its clip has no other — and the decoder is trained to draw the
    mean of the two frames from the mean of their latents (the same weight on both); vae-eval measures that mean
    and counts the task-object colours that neither frame shows."""
    from dataclasses import replace as _replace

    from echoarena.wm.vae.evaluation import evaluate_vae, foreign_object_pixels
    from echoarena.wm.vae.training import _blend, blend_partners, load_frame_clips

    clips = np.array([0, 0, 0, 0, 0, 1, -1, 2, 2])
    rng = np.random.default_rng(0)
    for _ in range(50):
        idx = np.array([0, 2, 4, 5, 7, 8])
        j = blend_partners(clips, idx, 2, rng)
        assert (clips[j] == clips[idx]).all() and (np.abs(j - idx) <= 2).all()
        assert j[3] == 5 and set(j[4:]) <= {7, 8}  # a one-frame clip pairs with itself; the -1 frame with none
        assert (j[[0, 1, 2]] != idx[[0, 1, 2]]).all()
    frames, fc = load_frame_clips([tiny["data"]])
    ds = LeRobotV3Dataset(tiny["data"])
    assert len(np.unique(fc)) == len(ds) * len(ds.cameras) and len(frames) == len(fc)
    from diffusers import AutoencoderKL

    vae = AutoencoderKL.from_pretrained(tiny["vae"], low_cpu_mem_usage=False)
    order = np.arange(len(frames))
    cfg = _replace(TwinVAEConfig(), latent_blend=1.0, blend_gap=3, object_weight=20.0)
    idx = np.array([1, 10, 20])
    x = torch.from_numpy(frames[idx]).permute(0, 3, 1, 2).float().div(127.5).sub(1.0)
    with torch.no_grad():
        z = vae.encode(x).latent_dist.mean
        torch.manual_seed(5)
        zb, xb, w2 = _blend(vae, z, x, frames, order, order, fc, idx, False, cfg, np.random.default_rng(1))
        replay = np.random.default_rng(1)  # the same draws: which frames blend, their partners, then the weights
        assert (replay.random(3) < 1.0).all()
        j = blend_partners(fc, idx, 3, replay)
        a = torch.from_numpy(replay.random(3)).float()[:, None, None, None]
        x2 = torch.from_numpy(frames[j]).permute(0, 3, 1, 2).float().div(127.5).sub(1.0)
        torch.manual_seed(5)
        z2 = vae.encode(x2).latent_dist.sample()
    assert (fc[j] == fc[idx]).all() and (j != idx).all() and (np.abs(j - idx) <= 3).all()
    assert torch.allclose(xb, a * x + (1 - a) * x2) and torch.allclose(zb, a * z + (1 - a) * z2)
    assert not torch.equal(xb, x) and w2.shape == (3, 1, 32, 32)
    dec = tmp_path / "dec-blend"
    train_vae(
        [tiny["data"]],
        dec,
        TwinVAEConfig(steps=2, batch_size=4, init=str(tiny["vae"]), decoder_only=True, latent_blend=0.5),
        False,
    )
    from echoarena.wm.vae import codec_card

    ev = evaluate_vae(dec, [tiny["data"]], every=1, blend_gap=4)
    lengths = [int(ds.episodes[e]["length"]) for e in range(len(ds))] * len(ds.cameras)
    assert ev["blend"]["pairs"] == sum(max(0, n - 4) for n in lengths) and ev["blend"]["foreign_object_px"] >= 0
    card = codec_card(dec, ev)
    assert "0.5 of each batch decoded from blends of latents up to 8 frames apart" in card
    assert "The mean of two frames' latents (4 frames apart" in card
    for bad, match in (({"latent_blend": 1.5}, "--latent-blend 1.5"), ({"blend_gap": 0}, "--blend-gap 0")):
        with pytest.raises(ValueError, match=match):
            train_vae([tiny["data"]], tmp_path / "bad", TwinVAEConfig(steps=1, **bad), False)
    grey = np.full((2, 16, 16, 3), 128, np.uint8)
    painted = grey.copy()
    painted[:, 4:8, 4:8] = (20, 200, 30)  # a green patch
    assert foreign_object_pixels(painted, grey, grey).tolist() == [16, 16]
    assert foreign_object_pixels(painted, painted, grey).tolist() == [0, 0]  # a colour the scene shows is not foreign


def test_codec_continues_and_fine_tunes_its_decoder_only(tiny, tmp_path):
    """train-vae --init continues a codec in its own shape; --decoder-only leaves the encoder — so the latents a
    world model was trained on, and their scale — exactly as they were, with --latent-noise robustness training."""
    from diffusers import AutoencoderKL

    base = AutoencoderKL.from_pretrained(tiny["vae"], low_cpu_mem_usage=False)
    cont = tmp_path / "cont"
    m = train_vae(
        [tiny["data"]], cont, TwinVAEConfig(steps=4, batch_size=4, init=str(tiny["vae"]), stop_after=2), False
    )
    assert m["steps"] == 2
    cfg = json.loads((cont / "training.json").read_text())["config"]
    assert (cfg["downsample"], cfg["latent_channels"]) == (8, 4)  # the shape is the initial codec's
    dec = tmp_path / "dec"
    train_vae(
        [tiny["data"]],
        dec,
        TwinVAEConfig(steps=2, batch_size=4, init=str(tiny["vae"]), decoder_only=True, latent_noise=0.3),
        False,
    )
    tuned = AutoencoderKL.from_pretrained(dec, low_cpu_mem_usage=False)
    assert tuned.config.scaling_factor == base.config.scaling_factor
    enc = {k: v for k, v in tuned.state_dict().items() if k.startswith(("encoder.", "quant_conv."))}
    assert enc and all(torch.equal(v, base.state_dict()[k]) for k, v in enc.items())
    assert any(
        not torch.equal(v, base.state_dict()[k]) for k, v in tuned.state_dict().items() if k.startswith("decoder.")
    )
    # what decides the latents (the cache's key, the resume check) is the encoder side alone
    from echoarena.wm.vae.codec import latent_fingerprint

    assert latent_fingerprint(tuned) == latent_fingerprint(base)
    assert latent_fingerprint(AutoencoderKL.from_pretrained(cont, low_cpu_mem_usage=False)) != latent_fingerprint(base)
    from echoarena.wm.vae import codec_card, evaluate_vae

    card = codec_card(dec, evaluate_vae(dec, [tiny["data"]]))
    assert f"1. `{dec}`: 2 of 2 steps" in card and "decoder only, latent noise up to 0.3" in card
    assert f"2. `{tiny['vae']}`: 3 of 3 steps" in card and "Held-out round trip" in card
    # continued from `dec` and copied back over it (a candidate replaced in place): the history travels in the
    # record, so the card still lists every stage, and neither the walk nor the card loops
    more = tmp_path / "more"
    train_vae([tiny["data"]], more, TwinVAEConfig(steps=1, batch_size=4, init=str(dec), decoder_only=True), False)
    shutil.rmtree(dec)
    shutil.copytree(more, dec)
    shutil.rmtree(more)
    card = codec_card(dec)
    assert f"1. `{dec}`: 1 of 1 steps" in card and f"2. `{dec}`: 2 of 2 steps" in card
    assert f"3. `{tiny['vae']}`: 3 of 3 steps" in card
    rec = json.loads((dec / "training.json").read_text())
    del rec["earlier"]  # a record from before train-vae carried its history, continued in place
    (dec / "training.json").write_text(json.dumps(rec))
    assert codec_card(dec).count(f"`{dec}`") == 1
    with pytest.raises(ValueError, match="no training.json"):
        codec_card(tmp_path)
    with pytest.raises(ValueError, match="--stop-after 9"):
        train_vae([tiny["data"]], tmp_path / "bad", TwinVAEConfig(steps=4, stop_after=9), False)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "echoarena",
            "train-vae",
            "--data",
            str(tiny["data"]),
            "--out",
            str(tmp_path / "x"),
            "--init",
            str(tiny["vae"]),
            "--downsample",
            "4",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "--downsample: the --init VAE fixes the codec's shape" in r.stderr


def test_training_resumes_exactly(tiny):
    root = tiny["root"]
    last = train(_cfg(tiny, root / "straight", steps=6), progress=False)
    assert last["step"] == 6 and np.isfinite(last["loss"]) and np.isfinite(last["val_loss"])
    # The object cells' own MSE is logged beside it (the tiny twin scenes have cubes in view) and carded.
    assert np.isfinite(last["val_object_loss"]) and last["val_object_loss"] != last["val_loss"]
    assert f"task object: {last['val_object_loss']}" in (root / "straight" / "model" / "README.md").read_text()
    train(_cfg(tiny, root / "split", steps=3), progress=False)
    assert json.loads((root / "split" / "model" / "echoarena.json").read_text())["train"]["step"] == 3
    # A process killed between checkpoints has logged steps past the last checkpoint (step 5 after the checkpoint at
    # 3), and an earlier attempt killed before its first checkpoint left lines that the run then logged again (the
    # step number goes back): the resume keeps one history, the run's own lines.
    log_path = root / "split" / "log.jsonl"
    stale = [json.dumps({"step": s, "loss": 9.9, "val_loss": 9.9}) + "\n" for s in (2, 5)]
    log_path.write_text("".join(stale) + log_path.read_text() + stale[1])
    train(_cfg(tiny, root / "split", steps=6), progress=False)  # same command, more steps: resumes at 3
    a, b = _weights(root / "straight"), _weights(root / "split")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    log = [json.loads(x) for x in (root / "split" / "log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log if "val_loss" in e] == [2, 3, 4, 6]
    assert all(e["loss"] != 9.9 for e in log)
    assert all(a["step"] < b["step"] for a, b in zip(log, log[1:], strict=False)), "one history, no repeated steps"
    with pytest.raises(ValueError, match="different settings.*lr"):
        train(_cfg(tiny, root / "split", steps=6, lr=1e-2), progress=False)
    # --stop-after: a leg that ends at a step of the same 6-step schedule, checkpointed and exported there, then
    # resumed by the same command to the end, is the straight run.
    stopped = train(_cfg(tiny, root / "stopped", steps=6), progress=False, stop_after=4)
    assert stopped["step"] == 4 and np.isfinite(stopped["val_loss"])
    assert json.loads((root / "stopped" / "model" / "echoarena.json").read_text())["train"]["step"] == 4
    train(_cfg(tiny, root / "stopped", steps=6), progress=False)
    c = _weights(root / "stopped")
    for k in a:
        torch.testing.assert_close(a[k], c[k], rtol=0, atol=0, msg=k)
    with pytest.raises(ValueError, match="--stop-after 9"):
        train(_cfg(tiny, root / "bad", steps=6), progress=False, stop_after=9)
    assert train(_cfg(tiny, root / "stopped", steps=6), progress=False, stop_after=4) == {}  # already past it
    for k in a:  # and untouched
        torch.testing.assert_close(a[k], _weights(root / "stopped")[k], rtol=0, atol=0, msg=k)


def test_a_new_machine_resumes_from_the_committed_fp16_export(tiny):
    """`--resume-from MODEL`: with no run folder (a fresh checkout), the run continues from its own fp16 export — the
    step count, the EMA weights and the action normalisation — on a machine whose paths differ; an export of other
    settings, another codec, or one already past --steps is refused by name."""
    import shutil

    from echoarena.wm.dit import ActionDiT

    root = tiny["root"] / "resume-fp16"
    train(_cfg(tiny, root / "first", steps=3), progress=False)
    committed = root / "committed"
    shutil.copytree(root / "first" / "model", committed)  # what a session commits: no checkpoint, no optimiser
    assert not list(committed.rglob("trainer.pt"))
    other = root / "machine2"  # same folder names, other paths
    shutil.copytree(tiny["data"], other / "data")
    shutil.copytree(tiny["vae"], other / "vae")
    cfg = dict(
        data=[str(other / "data")],
        vae=str(other / "vae"),
        preset="tiny",
        cache=str(tiny["cache"]),
        ckpt_every=1,
        val_every=1,
        val_clips=4,
    )
    last = train(TrainConfig(out=str(other / "run"), steps=5, resume_from=str(committed), **cfg), progress=False)
    assert last["step"] == 5 and np.isfinite(last["val_loss"])
    log = [json.loads(x) for x in (other / "run" / "log.jsonl").read_text().splitlines()]
    assert log[0]["step"] == 3 and log[0]["resumed_from"] == str(committed)
    assert [e["step"] for e in log if "val_loss" in e] == [4, 5]
    meta = json.loads((other / "run" / "model" / "echoarena.json").read_text())
    assert meta["train"]["step"] == 5 and meta["train"]["resumed_from"][0]["step"] == 3
    assert meta["interface"] == json.loads((committed / "echoarena.json").read_text())["interface"]
    assert "Resumed at step 3 from the fp16 export" in (other / "run" / "model" / "README.md").read_text()
    # The live weights start at the export's: one warm-up step (lr / 100) later they are still within a hair of it.
    start = ActionDiT.from_pretrained(committed / "dit", torch_dtype=torch.float32, low_cpu_mem_usage=False)
    train(TrainConfig(out=str(other / "run4"), steps=4, resume_from=str(committed), **cfg), progress=False)
    after = _weights(other / "run4")
    fresh = ActionDiT.from_config(start.config).state_dict()
    moved = max(float((v - fresh[k]).abs().max()) for k, v in start.state_dict().items())
    assert moved > 1e-3, "the export is a trained model, not its initialisation"
    assert max(float((v - after[k]).abs().max()) for k, v in start.state_dict().items()) < 2e-4
    # The resumed run resumes from its own checkpoint afterwards, exactly as any run (the export is then ignored).
    train(TrainConfig(out=str(other / "run4"), steps=5, resume_from=str(committed), **cfg), progress=False)
    a, b = _weights(other / "run"), _weights(other / "run4")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    with pytest.raises(ValueError, match="other settings.*lr"):
        train(TrainConfig(out=str(root / "x1"), steps=5, lr=1e-2, resume_from=str(committed), **cfg), progress=False)
    with pytest.raises(ValueError, match="already has 3 steps; pass --steps above 3"):
        train(TrainConfig(out=str(root / "x2"), steps=3, resume_from=str(committed), **cfg), progress=False)
    codec2 = root / "codec2" / "vae"
    train_vae([tiny["data"]], codec2, TwinVAEConfig(steps=2, batch_size=4, seed=11), progress=False)
    with pytest.raises(ValueError, match="is not the codec that model was trained on"):
        train(
            TrainConfig(**dict(cfg, vae=str(codec2)), out=str(root / "x3"), steps=5, resume_from=str(committed)),
            progress=False,
        )
    # ... but the same codec with its decoder fine-tuned since makes the same latents: accepted
    dec = root / "codec-dec" / "vae"
    train_vae(
        [tiny["data"]], dec, TwinVAEConfig(steps=2, batch_size=4, init=str(other / "vae"), decoder_only=True), False
    )
    last = train(
        TrainConfig(**dict(cfg, vae=str(dec)), out=str(root / "x4"), steps=4, resume_from=str(committed)), False
    )
    assert last["step"] == 4


def test_latent_object_mask_marks_the_cells_under_a_cube():
    from echoarena.wm.latents import latent_object_mask

    frames = np.full((2, 32, 32, 3), (200, 160, 110), np.uint8)  # tan table, no object colour
    frames[1, 9:14, 17:22] = (220, 20, 20)  # a red cube: rows 9–13, columns 17–21, all inside latent cell (1, 2)
    m = latent_object_mask(frames, 8)
    assert m.shape == (2, 4, 4) and m.dtype == torch.bool
    assert not m[0].any()
    assert {tuple(ij) for ij in torch.nonzero(m[1]).tolist()} == {(1, 2)}


def test_latent_cache_holds_object_masks_and_upgrades_old_files(tiny, tmp_path):
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset
    from echoarena.wm.latents import encode_dataset, latent_object_mask
    from echoarena.wm.vae import FrameCodec

    codec = FrameCodec.from_pretrained(tiny["vae"])
    ds = encode_dataset(tiny["data"], codec, cache=tmp_path, progress=False)
    raw = LeRobotV3Dataset(tiny["data"])
    for e in ds.episodes:
        want = torch.stack([latent_object_mask(raw.video(e.index, c), 8) for c in ds.cameras], 1)
        assert e.objects.shape == e.latents.shape[:2] + e.latents.shape[3:]
        assert torch.equal(e.objects, want)
    assert any(e.objects.any() for e in ds.episodes)  # the blue cube or the target shows somewhere
    (path,) = tmp_path.glob("*.pt")  # a cache written before the masks existed: they are added, latents kept
    blob = torch.load(path, weights_only=False)
    for e in blob["episodes"]:
        del e["objects"]
    torch.save(blob, path)
    again = encode_dataset(tiny["data"], codec, cache=tmp_path, progress=False)
    for a, b in zip(ds.episodes, again.episodes, strict=True):
        assert torch.equal(a.objects, b.objects) and torch.equal(a.latents, b.latents)
    assert "objects" in torch.load(path, weights_only=False)["episodes"][0]
    # the same codec copied to another folder (another checkout, a worktree) finds that cache: no second file
    moved = FrameCodec.from_pretrained(shutil.copytree(tiny["vae"], tmp_path / "elsewhere" / "vae"))
    encode_dataset(tiny["data"], moved, cache=tmp_path, progress=False)
    assert list(tmp_path.glob("*.pt")) == [path]


def test_object_weighted_loss_is_a_setting_of_the_run(tiny):
    root = tiny["root"]
    plain = train(_cfg(tiny, root / "ow0", steps=2), progress=False)
    weighted = train(_cfg(tiny, root / "ow5", steps=2, object_weight=5.0), progress=False)
    assert weighted["loss"] != plain["loss"]  # same seed, clips and noise: only the weighting differs
    meta = json.loads((root / "ow5" / "model" / "echoarena.json").read_text())
    assert meta["objective"]["object_weight"] == 5.0 and meta["train"]["config"]["object_weight"] == 5.0
    assert "object-weighted loss (×6" in (root / "ow5" / "model" / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*object_weight"):
        train(_cfg(tiny, root / "ow5", steps=4), progress=False)
    # A run from before the setting (no object_weight in its config) resumes as the plain loss it used.
    cfg_path = root / "ow0" / "config.json"
    old = json.loads(cfg_path.read_text())
    del old["object_weight"]
    cfg_path.write_text(json.dumps(old))
    assert train(_cfg(tiny, root / "ow0", steps=4), progress=False)["step"] == 4
    with pytest.raises(ValueError, match="--object-weight -1: must be a finite number ≥ 0"):
        train(_cfg(tiny, root / "ow-bad", steps=2, object_weight=-1.0), progress=False)


def test_cosine_lr_schedule_cools_a_stage_down_to_zero(tiny):
    """``--lr-schedule cosine``: each logged step's optimiser lr follows the half cosine from --lr to 0 at --steps; it
    is a setting of the run (a resume with another schedule is refused) and the card says it; a run from before the
    setting resumes as the constant lr it used."""
    import math

    from echoarena.wm.train import scheduled_lr

    root = tiny["root"]
    train(_cfg(tiny, root / "cos", steps=4, lr=1e-3, lr_schedule="cosine"), progress=False)
    lrs = {e["step"]: e["lr"] for e in map(json.loads, (root / "cos" / "log.jsonl").read_text().splitlines())}
    # the lr of logged step s (1-based) is scheduled after s - 1 steps: down the cosine, the last one above 0
    assert sorted(lrs) == [2, 4]
    assert lrs == pytest.approx({s: 1e-3 * 0.5 * (1 + math.cos(math.pi * (s - 1) / 4)) for s in lrs}, rel=1e-3)
    assert scheduled_lr({"lr": 1e-3, "steps": 4, "lr_schedule": "cosine"}, 4) == 0.0
    assert scheduled_lr({"lr": 1e-3, "steps": 4}, 3) == 1e-3  # a config without the key: constant
    assert "on a cosine to 0 at the last step" in (root / "cos" / "model" / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*lr_schedule"):
        train(_cfg(tiny, root / "cos", steps=6, lr=1e-3), progress=False)
    # a cooled export is a branch, not a leg: a constant-lr run does not resume from it on a new machine
    with pytest.raises(ValueError, match="other settings \\(lr_schedule\\)"):
        train(_cfg(tiny, root / "cos-leg", steps=6, lr=1e-3, resume_from=str(root / "cos" / "model")), progress=False)
    with pytest.raises(ValueError, match="--lr-schedule 'linear': choose constant or cosine"):
        train(_cfg(tiny, root / "cos-bad", steps=2, lr_schedule="linear"), progress=False)
    plain = root / "cos-legacy"
    train(_cfg(tiny, plain, steps=2), progress=False)
    old = json.loads((plain / "config.json").read_text())
    del old["lr_schedule"]
    (plain / "config.json").write_text(json.dumps(old))
    assert train(_cfg(tiny, plain, steps=3), progress=False)["step"] == 3
    assert "lr" not in json.loads((plain / "log.jsonl").read_text().splitlines()[-1])


def _straight_model(tiny):
    """A tiny model trained for a few steps (shared by the sampling tests), episode 0's arrays and first frames."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    run = tiny["root"] / "straight"
    if not (run / "model").is_dir():
        train(_cfg(tiny, run, steps=6), progress=False)
    wm = WorldModel.from_pretrained(run)
    ds = LeRobotV3Dataset(tiny["data"])
    return wm, ds.arrays(0), {c: ds.video(0, c)[0] for c in wm.cameras}


def test_world_model_rounds_are_deterministic_and_batch_independent(tiny):
    wm, arr, first = _straight_model(tiny)
    chunk = arr["action"][:20]  # 2 rounds, the second padded and trimmed
    out = []
    for seeds in ([5], [5, 6]):
        states = wm.start([first] * len(seeds), [arr["observation.state"][0]] * len(seeds), seeds)
        res = wm.step(states, [chunk] * len(seeds), steps=3, sampler="ddim")
        assert res[0].frames.shape == (20, 2, 32, 32, 3) and res[0].frames.dtype == np.uint8
        assert res[0].ee_poses.shape == (20, 1, 4, 4)
        assert states[0].rounds == 2
        out.append(res)
    assert np.abs(out[0][0].frames.astype(int) - out[1][0].frames.astype(int)).max() <= 1
    assert not np.array_equal(out[1][0].frames, out[1][1].frames)  # another seed, other frames
    states = wm.start([first], [arr["observation.state"][0]], [5])
    last = wm.step(states, [chunk[:15]], steps=2, sampler="dpmsolver++", decode_last=2)[0]
    assert last.frames.shape == (2, 2, 32, 32, 3) and last.latents.shape[0] == 15
    with pytest.raises(ValueError, match="sampler"):
        wm.step(states, [chunk[:15]], steps=2, sampler="euler-magic")
    bad = chunk[:15].copy()
    bad[4, 0] = 99.0
    with pytest.raises(robots.JointLimitError, match=r"actions\[0\]\[4\]\[0\]|actions\[0\]"):
        wm.step(states, [bad], steps=2)
    ddpm = [
        wm.step(wm.start([first], [arr["observation.state"][0]], [9]), [chunk[:15]], steps=3, sampler="ddpm")[0]
        for _ in range(2)
    ]
    np.testing.assert_array_equal(ddpm[0].frames, ddpm[1].frames)  # ancestral noise comes from the episode's seed
    with pytest.raises(ValueError, match="'joint' model.*'ee_delta'"):
        WorldModel.from_pretrained(tiny["root"] / "straight", interface="ee_delta")
    with pytest.raises(ValueError, match="missing view"):
        wm.start([{"side": first["side"]}], [arr["observation.state"][0]], [0])


def test_bf16_world_model_gives_the_float32_frames_within_rounding(tiny):
    """with_precision("bf16"): the DiT and the codec under CPU autocast — other bits, the same frames to within
    bfloat16's rounding; a compiled DiT keeps it; an unknown precision is refused by name."""
    wm, arr, first = _straight_model(tiny)
    chunk = arr["action"][:15]

    def frames(model):
        states = model.start([first], [arr["observation.state"][0]], [5])
        return model.step(states, [chunk], steps=2, sampler="ddim")[0].frames.astype(int)

    fp32 = frames(wm)
    bf16 = frames(WorldModel.from_pretrained(tiny["root"] / "straight").with_precision("bf16"))
    assert not np.array_equal(fp32, bf16) and np.abs(fp32 - bf16).mean() < 2.0
    assert wm.with_precision("bf16").compile().precision == "bf16" and wm._forward is not wm._compiled
    assert wm.with_precision("fp32")._forward is wm._compiled
    with pytest.raises(ValueError, match=r"precision: 'fp16' is not one of \['fp32', 'bf16'\]"):
        wm.with_precision("fp16")


def test_detail_carry_gives_back_the_first_frame_where_nothing_changed():
    """carry_detail: a prediction equal to the first frame's round trip becomes the first frame itself; one that
    differs by the threshold or more is left as decoded; in between the residual fades linearly; 0 is off."""
    from echoarena.wm.detail_carry import carry_detail, check_detail_carry

    rng = np.random.default_rng(0)
    first = rng.integers(0, 256, (2, 8, 8, 3), dtype=np.uint8)
    dec = np.clip(first.astype(int) + rng.integers(-6, 7, first.shape), 0, 255).astype(np.uint8)  # codec's loss
    kept = np.stack([dec, np.clip(dec.astype(int) + 100, 0, 255).astype(np.uint8)])  # [n=2]: unchanged, changed
    out = carry_detail(kept, first, dec, 0.2)
    np.testing.assert_array_equal(out[0], first)  # nothing changed: the real first frame, not its round trip
    moved = np.abs(kept[1].astype(int) - dec.astype(int)).max(-1) >= 0.2 * 255
    assert moved.mean() > 0.9
    np.testing.assert_array_equal(out[1][moved], kept[1][moved])  # the model changed these: left as it drew them
    half = np.clip(dec.astype(int) + 25, 0, 255).astype(np.uint8)[None]  # ~half the threshold away: half the residual
    got = carry_detail(half, first, dec, 0.2).astype(int) - half.astype(int)
    inside = (np.abs(half[0].astype(int) - dec.astype(int)).max(-1) == 25) & (half[0] < 249).all(-1)
    want = (1 - 25 / 51) * (first.astype(int) - dec.astype(int))
    assert np.abs(got[0][inside] - want[inside]).max() <= 0.5 + 1e-9
    np.testing.assert_array_equal(carry_detail(kept, first, dec, 0.0), kept)
    for bad in (-0.1, 1.5, float("nan"), "x"):
        with pytest.raises(ValueError, match=r"detail_carry: expected a number in \[0, 1\]"):
            check_detail_carry(bad)


def test_world_model_carries_the_first_frames_detail_into_every_decoded_frame(tiny):
    """The wiring: ``start`` keeps each episode's first observation and its codec round trip, ``step`` applies the
    carry to whatever it decodes (all frames, or only the last few), the latents — and so later rounds — are the same
    with and without it, and ``with_detail_carry(0)`` decodes as before."""
    from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY, carry_detail

    wm, arr, first = _straight_model(tiny)
    chunk = arr["action"][:20]
    views = np.stack([first[c] for c in wm.cameras])

    def run(t, **kw):
        wm.with_detail_carry(t)
        states = wm.start([first], [arr["observation.state"][0]], [4])
        return states[0], wm.step(states, [chunk], steps=2, sampler="ddim", **kw)[0]

    assert wm.with_detail_carry(DEFAULT_DETAIL_CARRY).detail_carry == DEFAULT_DETAIL_CARRY > 0
    plain_state, plain = run(0.0)
    assert plain_state.first is None  # off at the start: nothing kept
    state, carried = run(DEFAULT_DETAIL_CARRY)
    torch.testing.assert_close(carried.latents, plain.latents, rtol=0, atol=0)
    np.testing.assert_array_equal(state.first, views)
    round_trip = wm.codec.decode(wm.codec.encode(views))
    np.testing.assert_array_equal(state.first_decoded, round_trip)
    np.testing.assert_array_equal(carried.frames, carry_detail(plain.frames, views, round_trip, DEFAULT_DETAIL_CARRY))
    _, tail = run(DEFAULT_DETAIL_CARRY, decode_last=3)
    _, plain_tail = run(0.0, decode_last=3)
    want = carry_detail(plain_tail.frames, views, round_trip, DEFAULT_DETAIL_CARRY)
    np.testing.assert_array_equal(tail.frames, want)
    with pytest.raises(ValueError, match="detail_carry"):
        wm.with_detail_carry(2.0)
    wm.with_detail_carry(DEFAULT_DETAIL_CARRY)


def test_fidelity_report_and_card(tiny):
    run = tiny["root"] / "straight"
    if not (run / "model").is_dir():
        train(_cfg(tiny, run, steps=6), progress=False)
    out = tiny["root"] / "fid" / "f.json"
    cfg = FidelityConfig(
        data=str(tiny["data"]), out=str(out), model=str(run / "model"), rounds=2, steps=2, still=True, frames=2
    )
    rep = run_fidelity(cfg, progress=False, update_card_=True, command="echoarena fidelity ...")
    s = rep["summary"]
    # --frames 2: the first two episodes drawn, per view the recorded row above the predicted one, every 3rd step
    from PIL import Image

    from echoarena.wm.fidelity import frames_path

    assert s["frames"]["path"] == "f-frames.jpg" and s["frames"]["steps"] == list(range(0, 31, 3))
    sheet = np.asarray(Image.open(frames_path(out)))
    ds = LeRobotV3Dataset(tiny["data"])
    e0, cams = s["frames"]["episodes"][0], s["frames"]["views"]
    H, W = ds.video(e0, cams[0]).shape[1:3]
    assert sheet.shape == (2 * (2 * len(cams) * H) + 6, 11 * W, 3)
    for row, view in ((0, cams[0]), (2, cams[1])):  # recorded rows: the episode's own frames, step 0 and step 3
        for col, step in ((0, 0), (1, 3)):
            tile = sheet[row * H : (row + 1) * H, col * W : (col + 1) * W].astype(float)
            assert np.abs(tile - ds.video(e0, view)[step]).mean() < 8  # JPEG
    with pytest.raises(ValueError, match="--frames"):
        run_fidelity(FidelityConfig(data=str(tiny["data"]), out=str(out), model=str(run / "model"), frames=-1))
    # push episodes are 61 frames: five rounds (76) leave every one out, and the error says which task
    with pytest.raises(ValueError, match=r"76 frames that 5 rounds need \(push_blue_target: 3 shorter\)"):
        run_fidelity(FidelityConfig(data=str(tiny["data"]), out=str(out), model=str(run / "model"), rounds=5))
    assert s["episodes_too_short"] == {}
    assert set(s["per_task"]["push_blue_target"]) >= {"objects_model_rollout", "psnr_repeat_step15"}
    assert s["episodes"] == 3 and len(s["psnr_model_per_step"]) == 30
    # The still-arm probe: scored against the first frame, a frame per step; the rows keep it per episode and view.
    assert len(s["psnr_still_per_step"]) == 30 and np.isfinite(s["psnr_still_step30"])
    assert np.array(rep["episodes"][0]["psnr_still"]).shape == (30, 2)
    assert "Arm held still" in (run / "model" / "README.md").read_text()
    for k in ("psnr_model_step15", "psnr_repeat_step15", "psnr_vae_rollout", "ssim_model_rollout"):
        assert np.isfinite(s[k])
    assert s["psnr_repeat_per_step"][0] > s["psnr_repeat_per_step"][-1] or s["psnr_repeat_per_step"][0] == 100
    assert out.with_suffix(".png").stat().st_size > 1000
    card = (run / "model" / "README.md").read_text()
    assert "PSNR at step 15" in card and "echoarena fidelity ..." in card


def test_swap_decoder_takes_only_a_decoder_fine_tuned_on_the_models_own_latents(tiny, tmp_path):
    """`echoarena swap-decoder`: a decoder-only fine-tune of the model's codec goes in (same latents, so the rounds
    are the same and only the decoded frames change), recorded in echoarena.json and the card, the stale fidelity
    report dropped; a codec with another encoder, or the same weights again, is refused before anything changes."""
    from dataclasses import replace

    from echoarena.wm.decoder_swap import swap_decoder

    run = tmp_path / "run"
    train(_cfg(tiny, run, steps=2), progress=False)
    model = tmp_path / "model"
    shutil.copytree(run / "model", model)
    (model / "fidelity.json").write_text("{}")  # as if measured under the old decoder
    dec, other = tmp_path / "dec", tmp_path / "other"
    base = TwinVAEConfig(steps=2, batch_size=4, init=str(model / "vae"))
    train_vae([tiny["data"]], dec, replace(base, decoder_only=True), False)
    train_vae([tiny["data"]], other, base, False)  # encoder and decoder: other latents

    def rollout():
        wm = WorldModel.from_pretrained(model)
        ds = LeRobotV3Dataset(tiny["data"])
        first = np.stack([ds.video(0, c)[0] for c in wm.cameras])
        arr = ds.arrays(0)
        st = wm.start([first], [arr["observation.state"][0]], [0], recorded=True)
        return wm.step(st, [arr["action"][:15]])[0]

    before = rollout()
    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "swap-decoder", "--model", str(model), "--vae", str(other)],
        capture_output=True,
        text=True,
    )
    assert (
        r.returncode == 2 and "--vae" in r.stderr and "latent fingerprint" in r.stderr and "Traceback" not in r.stderr
    )
    assert (model / "fidelity.json").is_file() and "decoder_swaps" not in json.loads(
        (model / "echoarena.json").read_text()
    )
    rec = swap_decoder(model, dec, command="echoarena swap-decoder …", commit="abc")
    meta = json.loads((model / "echoarena.json").read_text())
    assert (
        meta["decoder_swaps"] == [rec] and rec["vae"] == str(dec) and rec["replaced_weights"] != rec["decoder_weights"]
    )
    for f in dec.iterdir():
        assert (model / "vae" / f.name).read_bytes() == f.read_bytes()
    assert not (model / "fidelity.json").exists() and not (model / "vae.swap").exists()
    card = (model / "README.md").read_text()
    assert f"- Decoder replaced by `{dec}`'s" in card and "\n\n## Metrics" in card
    after = rollout()
    torch.testing.assert_close(after.latents, before.latents, rtol=0, atol=0)  # the same latents, round after round
    assert not np.array_equal(after.frames, before.frames)  # decoded by the new decoder
    with pytest.raises(ValueError, match="same weights"):
        swap_decoder(model, dec)
    with pytest.raises(ValueError, match="not an exported world model"):
        swap_decoder(other, dec)


def test_bad_training_input_is_refused(tiny):
    root = tiny["root"]
    # The preset gives the backbone and the recipe, not the layout: the twin preset (2 views at 128²) takes this
    # 32x32 data, and the model's size is the data's (tests/test_scenes.py trains on other views and sizes).
    out = root / "layout-twin"
    train(
        TrainConfig(
            data=[str(tiny["data"])],
            out=str(out),
            vae=str(tiny["vae"]),
            preset="twin",
            cache=str(tiny["cache"]),
            steps=1,
            batch_size=1,
            val_clips=1,
        ),
        progress=False,
    )
    meta = json.loads((out / "model" / "echoarena.json").read_text())
    assert meta["cameras"] == ["side", "wrist"] and meta["image_size"] == [32, 32] and meta["preset"] == "twin"
    # (an --init model of another interface is not refused: it gives its video layers, see
    # test_another_interfaces_model_gives_its_video_layers)


def test_cli_errors_are_one_line(tiny):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "echoarena",
            "train",
            "--data",
            str(tiny["data"]),
            "--out",
            str(tiny["root"] / "cli"),
            "--vae",
            str(tiny["vae"]),
            "--preset",
            "nope",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.strip().startswith("echoarena: error: --preset 'nope' is unknown")
    assert "Traceback" not in r.stderr
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "echoarena",
            "fidelity",
            "--model",
            str(tiny["root"]),
            "--data",
            str(tiny["data"]),
            "--out",
            str(tiny["root"] / "f.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "no world model there" in r.stderr


def test_non_finite_actions_in_data_are_refused(tiny):
    from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData, LeRobotV3Dataset

    src = LeRobotV3Dataset(tiny["data"])
    names = src.info["features"]["action"]["names"]
    root = tiny["root"] / "nan_data"
    w = DatasetWriter(
        root,
        fps=10,
        robot_type="panda",
        cameras=("side", "wrist"),
        image_size=(32, 32),
        state_names=names,
        action_names=names,
    )
    arr = src.arrays(0)
    w.add_episode(
        EpisodeData(
            images={c: src.video(0, c) for c in ("side", "wrist")},
            state=arr["observation.state"],
            action=arr["action"],
            task="push",
        )
    )
    # Our writer refuses NaN, so corrupt the parquet the way a foreign tool might have written it.
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = next((root / "data").rglob("*.parquet"))
    table = pq.read_table(path)
    action = np.stack(table.column("action").to_numpy(zero_copy_only=False)).astype(np.float32)
    action[5, 2] = np.nan
    col = pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), action.shape[1])
    pq.write_table(table.set_column(table.schema.get_field_index("action"), "action", col), path)
    with pytest.raises(ValueError, match="episode 0 has a non-finite action at frame 5"):
        train(
            TrainConfig(
                data=[str(root)],
                out=str(tiny["root"] / "nan_run"),
                vae=str(tiny["vae"]),
                preset="tiny",
                cache=str(tiny["cache"]),
            ),
            progress=False,
        )


def test_shipped_model_beats_repeating_the_first_frame(tmp_path):
    """The default twin model, on twin episodes it never saw, predicts better than "nothing moves"."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset
    from echoarena.wm.fidelity import evaluate, summarise
    from echoarena.wm.world_model import default_model_path

    assert (default_model_path() / "echoarena.json").is_file(), "the shipped twin model is missing"
    data = tmp_path / "fresh"
    wm = WorldModel.from_pretrained(interface="joint")
    gen = GenerateConfig(
        tasks=("pick_place_red",), episodes=2, out=data, workers=1, seed=31337, image_size=tuple(wm.image_size)
    )
    generate(gen, progress=False)
    cfg = FidelityConfig(data=str(data), out="", rounds=1, steps=1, sampler="ddim")
    s = summarise(evaluate(wm, LeRobotV3Dataset(data), cfg, progress=False)["rows"], wm.cameras, 15, 1)
    assert s["psnr_model_step15"] > s["psnr_repeat_step15"] + 2.0, s


def test_fidelity_summary_splits_object_iou_by_view_and_step():
    """The summary's per-view, per-step object IoU (where the wrist view loses objects the side view keeps) is the
    mean over episodes of each view's own column; NaN (no object in view) is left out, not counted as 0."""
    from echoarena.wm.fidelity import summarise

    side, wrist = [0.9, 0.8], [0.5, float("nan")]
    rows = [
        {"task": "t", "objects_model": [[side[t], wrist[t]] for t in range(2)]},
        {"task": "t", "objects_model": [[side[t] - 0.2, 0.1] for t in range(2)]},
    ]
    for r in rows:
        r["psnr_model"] = r["psnr_repeat"] = [[20.0, 20.0]] * 2
    s = summarise(rows, ["side", "wrist"], 1, 2)
    assert s["objects_model_per_view_per_step"] == {"side": [0.8, 0.7], "wrist": [0.3, 0.1]}
    assert s["objects_model_per_step"] == [round((0.9 + 0.5 + 0.7 + 0.1) / 4, 3), round((0.8 + 0.6 + 0.1) / 3, 3)]
    # per task, object IoU as PSNR: a task that loses its objects open loop shows in its own row
    rows.append({"task": "u", "objects_model": [[0.0, 0.0]] * 2, "psnr_model": [[10.0, 10.0]] * 2})
    rows[-1]["psnr_repeat"] = rows[-1]["psnr_model"]
    for r in rows:
        r["objects_repeat"] = r["objects_model"]
    pt = summarise(rows, ["side", "wrist"], 1, 2)["per_task"]
    assert pt["u"]["objects_model_rollout"] == 0.0 and pt["u"]["psnr_model_rollout"] == 10.0
    assert pt["t"]["objects_model_step1"] == round((0.9 + 0.5 + 0.7 + 0.1) / 4, 3)
    assert pt["t"]["objects_model_rollout"] == s["objects_model_rollout"]


def test_object_iou_sees_what_psnr_misses():
    """A frame with the cube blurred away keeps most of its PSNR but loses all of its object IoU."""
    from echoarena.wm.metrics_image import object_iou, psnr

    table = np.full((2, 32, 32, 3), (200, 160, 110), np.uint8)  # tan, no object colour
    gt = table.copy()
    gt[:, 10:16, 10:16] = (30, 40, 220)  # a blue cube
    blurred = table.copy()
    moved = table.copy()
    moved[:, 13:19, 10:16] = (30, 40, 220)  # half overlapping
    iou = object_iou(np.stack([gt, blurred, moved]), np.stack([gt, gt, gt]))
    assert iou.shape == (3, 2)
    np.testing.assert_allclose(iou[0], 1.0)
    np.testing.assert_allclose(iou[1], 0.0)
    np.testing.assert_allclose(iou[2], 18 / 54)  # 3 shared rows of 6 px over 9 rows
    assert psnr(blurred, gt).mean() > 20  # PSNR still looks fine
    assert np.isnan(object_iou(table, table)).all()


def test_concat_condition_is_a_setting_of_the_run(tiny):
    root = tiny["root"]
    train(_cfg(tiny, root / "cc", steps=2, concat_condition=True), progress=False)
    model = root / "cc" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert meta["train"]["config"]["concat_condition"] is True
    assert json.loads((model / "dit" / "config.json").read_text())["concat_condition"] is True
    assert "also concatenated to every frame's latent channels" in (model / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*concat_condition"):
        train(_cfg(tiny, root / "cc", steps=4, concat_condition=False), progress=False)
    with pytest.raises(ValueError, match="concat_condition=True.*pass --concat-condition"):
        train(_cfg(tiny, root / "cc-ft", steps=2, init=str(root / "cc"), concat_condition=False), progress=False)
    # The world model samples with it (its DiT concatenates inside the forward).
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    wm = WorldModel.from_pretrained(model)
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    st = wm.start([{c: ds.video(0, c)[0] for c in wm.cameras}], [arr["observation.state"][0]], [0])
    assert wm.step(st, [arr["action"][:3]], steps=2)[0].frames.shape == (3, 2, 32, 32, 3)


def test_patch_size_is_a_setting_of_the_run(tiny):
    """--patch-size overrides the preset's, is checked on resume and --init, and the model samples with it."""
    root = tiny["root"]
    train(_cfg(tiny, root / "p1", steps=2, patch_size=1), progress=False)
    model = root / "p1" / "model"
    assert json.loads((model / "dit" / "config.json").read_text())["patch_size"] == 1
    assert "patch size 1" in (model / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*patch_size"):
        train(_cfg(tiny, root / "p1", steps=4), progress=False)  # the preset's is 2
    with pytest.raises(ValueError, match="patch size 1, this run asks for 2; pass --patch-size 1"):
        train(_cfg(tiny, root / "p1-ft", steps=2, init=str(root / "p1")), progress=False)
    with pytest.raises(ValueError, match="--patch-size 3: the VAE's latents are 4x4"):
        train(_cfg(tiny, root / "p3", steps=2, patch_size=3), progress=False)
    with pytest.raises(ValueError, match="--patch-size 0: must be a whole number"):
        train(_cfg(tiny, root / "p0", steps=2, patch_size=0), progress=False)
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    wm = WorldModel.from_pretrained(model)
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    st = wm.start([{c: ds.video(0, c)[0] for c in wm.cameras}], [arr["observation.state"][0]], [0])
    assert wm.step(st, [arr["action"][:3]], steps=2)[0].frames.shape == (3, 2, 32, 32, 3)


def test_strength_starts_from_the_noised_still_frame(tiny):
    wm, arr, first = _straight_model(tiny)
    chunk = arr["action"][:15]

    def sample(**kw):
        st = wm.start([first], [arr["observation.state"][0]], [7])
        cond = st[0].latent.clone()
        return wm.step(st, [chunk], fk=False, **kw)[0].latents, cond

    a, cond = sample(steps=2, strength=0.5)
    assert torch.equal(a, sample(steps=2, strength=0.5)[0])  # deterministic for a seed
    full, _ = sample(steps=2)
    assert not torch.allclose(a, full)
    # Near the clean end of the schedule the sample is the conditioning frame, whatever the model says.
    near, _ = sample(steps=100, strength=0.01)
    assert (near - cond).abs().mean() < 0.1 < (full - cond).abs().mean()
    assert sample(steps=4, strength=0.5, sampler="dpmsolver++")[0].shape == a.shape
    for kw, msg in [
        (dict(steps=2, strength=0.0), "strength must lie in"),
        (dict(steps=2, strength=1.5), "strength must lie in"),
        (dict(steps=2, strength=0.3), "raise steps to at least 4"),
    ]:
        with pytest.raises(ValueError, match=msg):
            sample(**kw)


def test_cond_noise_is_a_setting_of_the_run(tiny):
    """--cond-noise trains on noised conditioning latents (the DiT told their level): recorded on the card, checked on
    resume and --init, sampled with a level at inference; a model without it refuses a level by name."""
    root = tiny["root"]
    train(_cfg(tiny, root / "cn", steps=2, cond_noise=0.5), progress=False)
    model = root / "cn" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert meta["objective"]["cond_noise"] == 0.5 and meta["train"]["config"]["cond_noise"] == 0.5
    assert json.loads((model / "dit" / "config.json").read_text())["cond_noise_conditioning"] is True
    assert "noised in training with a std drawn from U[0, 0.5]" in (model / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*cond_noise"):
        train(_cfg(tiny, root / "cn", steps=4), progress=False)
    with pytest.raises(ValueError, match="trained on noised conditioning frames; pass --cond-noise S > 0"):
        train(_cfg(tiny, root / "cn-ft", steps=2, init=str(root / "cn")), progress=False)
    # A model trained without it can be fine-tuned with it: the DiT grows the level input.
    _straight_model(tiny)
    train(_cfg(tiny, root / "cn-grow", steps=2, init=str(root / "straight"), cond_noise=0.3), progress=False)
    assert json.loads((root / "cn-grow" / "model" / "dit" / "config.json").read_text())["cond_noise_conditioning"]
    with pytest.raises(ValueError, match="--cond-noise -1: give the largest std"):
        train(_cfg(tiny, root / "cn-bad", steps=2, cond_noise=-1), progress=False)
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    wm = WorldModel.from_pretrained(model)
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)

    def frames(level):
        st = wm.start([{c: ds.video(0, c)[0] for c in wm.cameras}], [arr["observation.state"][0]], [0])
        return wm.step(st, [arr["action"][:3]], steps=2, cond_noise_level=level)[0].latents

    clean, noisy = frames(0.0), frames(0.4)
    assert clean.shape == noisy.shape and not torch.allclose(clean, noisy)
    torch.testing.assert_close(frames(0.0), clean)  # same seed, same level: the same sample
    plain = _straight_model(tiny)[0]
    st = plain.start([{c: ds.video(0, c)[0] for c in plain.cameras}], [arr["observation.state"][0]], [0])
    with pytest.raises(ValueError, match="not trained on noised conditioning frames.*--cond-noise"):
        plain.step(st, [arr["action"][:3]], steps=1, cond_noise_level=0.3)


def test_anchor_and_pushforward_are_settings_of_the_run(tiny):
    """--anchor gives the DiT the episode's first latent (recorded, checked on resume and --init, grown onto a plain
    model); --pushforward K trains on conditioning latents the model generated itself and still resumes exactly."""
    root = tiny["root"]
    kw = dict(anchor=True, pushforward=2)
    train(_cfg(tiny, root / "pf-straight", steps=4, **kw), progress=False)
    train(_cfg(tiny, root / "pf-split", steps=2, **kw), progress=False)
    train(_cfg(tiny, root / "pf-split", steps=4, **kw), progress=False)
    a, b = _weights(root / "pf-straight"), _weights(root / "pf-split")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    model = root / "pf-straight" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert meta["objective"]["anchor"] is True and meta["objective"]["pushforward"] == 2
    assert json.loads((model / "dit" / "config.json").read_text())["anchor_condition"] is True
    card = (model / "README.md").read_text()
    assert "after up to 2 closed-loop rounds (pushforward)" in card and "first latent concatenated" in card
    with pytest.raises(ValueError, match="different settings.*pushforward"):
        train(_cfg(tiny, root / "pf-split", steps=6, anchor=True), progress=False)
    with pytest.raises(ValueError, match="reads an anchor frame; pass --anchor"):
        train(_cfg(tiny, root / "pf-ft", steps=2, init=str(root / "pf-straight")), progress=False)
    with pytest.raises(ValueError, match="--pushforward 7: give how many rounds"):
        train(_cfg(tiny, root / "pf-bad", steps=2, pushforward=7), progress=False)
    _straight_model(tiny)
    train(_cfg(tiny, root / "anchor-grow", steps=2, init=str(root / "straight"), anchor=True), progress=False)
    assert json.loads((root / "anchor-grow" / "model" / "dit" / "config.json").read_text())["anchor_condition"]


def test_pushed_conditioning_is_the_models_own_chained_rounds(tiny):
    """A clip that starts before its first whole round keeps its true conditioning latent; one with k rounds gets the
    model's k-th chained prediction — the same as running the rounds by hand with `denoise`."""
    from echoarena.wm.dit import ActionDiT
    from echoarena.wm.latents import encode_dataset
    from echoarena.wm.sampling import denoise, make_sampler
    from echoarena.wm.train import _ClipBank, pushed_conditioning, training_scheduler
    from echoarena.wm.vae import FrameCodec

    _straight_model(tiny)
    run = tiny["root"] / "straight" / "model"
    dit = ActionDiT.from_pretrained(run / "dit", torch_dtype=torch.float32, low_cpu_mem_usage=False)
    meta = json.loads((run / "echoarena.json").read_text())
    codec = FrameCodec.from_pretrained(run / "vae")
    ds = encode_dataset(tiny["data"], codec, meta["cameras"], tiny["cache"], progress=False)
    it = ActionInterface.from_dict(meta["interface"], robots.get("panda"))
    bank = _ClipBank([ds], it, 16)
    idx = np.array([3, 40, 40])  # episode 0 from frame 3 (no whole round before it), and from frame 40 twice
    x0 = bank.batch(idx)[0]
    sampler = make_sampler("ddim", dict(training_scheduler("v_prediction").config))
    sampler.set_timesteps(1)
    rng = np.random.default_rng(0)
    draws = np.random.default_rng(0).integers(0, 3, size=3)
    cond, ks = pushed_conditioning(dit, bank, idx, x0, None, 2, rng, torch.Generator().manual_seed(1), sampler, True)
    assert ks == [0, int(draws[1]), int(draws[2])] and cond.shape == x0[:, :1].shape
    torch.testing.assert_close(cond[0, 0], x0[0, 0])
    gen = torch.Generator().manual_seed(1)
    for b in (1, 2):
        if ks[b] == 0:
            torch.testing.assert_close(cond[b, 0], x0[b, 0])
    # By hand, for the rows in the same order as the function draws their noise (round by round).
    hand = x0[:, 0].clone()
    for m in range(1, max(ks) + 1):
        rows = [b for b in range(3) if ks[b] >= m]
        true, feats, _ = bank.batch(np.array([40 - 15 * (ks[b] - m + 1) for b in rows]))  # episode 0's windows
        c_in = true[:, 0] if m == 1 else hand[rows]
        x = torch.randn((len(rows), 16, *c_in.shape[1:]), generator=gen)
        x = denoise(dit, sampler, sampler.timesteps, x, c_in, feats)
        hand[rows] = x[:, -1] + c_in
    torch.testing.assert_close(cond[:, 0], hand)
    if max(ks):
        assert (cond[:, 0] - x0[:, 0]).abs().max() > 1e-3  # a model-made context is not the true frame


def test_pushforward_rounds_are_the_closed_loops_own_with_maps_warps_and_state(tiny):
    """--pushforward beside every per-frame input the long recipe uses (EE and robot maps, the wrist warp, the chunk
    start, held-still clips): the conditioning latent it trains on is exactly what `WorldModel.step` makes from the
    true frame k rounds earlier with the episode's commands — the same features, maps and warps, the same noise."""
    from echoarena.wm.dit import ActionDiT
    from echoarena.wm.latents import encode_dataset
    from echoarena.wm.robot_maps import frame_maps
    from echoarena.wm.sampling import DEFAULT_SAMPLER, DEFAULT_STEPS, make_sampler
    from echoarena.wm.train import _ClipBank, pushed_conditioning, training_scheduler
    from echoarena.wm.vae import FrameCodec

    root = tiny["root"]
    if not (root / "straight" / "model").is_dir():
        train(_cfg(tiny, root / "straight", steps=2), progress=False)
    flags = dict(ee_maps=True, reproject=True, robot_maps=True, state_conditioning=True, still_clips=0.25)
    train(_cfg(tiny, root / "pf-all", steps=3, init=str(root / "straight"), pushforward=2, **flags), progress=False)
    model = root / "pf-all" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert meta["objective"]["pushforward"] == 2 and meta["interface"]["with_start"]
    wm = WorldModel.from_pretrained(model)
    dit = ActionDiT.from_pretrained(model / "dit", torch_dtype=torch.float32, low_cpu_mem_usage=False)
    with torch.no_grad():  # 3 steps barely move the grown inputs' zero weights: make maps and warps matter
        dit.patch.weight += 0.05 * torch.randn(dit.patch.weight.shape, generator=torch.Generator().manual_seed(3))
    wm.dit.load_state_dict(dit.state_dict())

    # The bank as training builds it, from the model's own interface, mappers and warps.
    lat = encode_dataset(tiny["data"], FrameCodec.from_pretrained(model / "vae"), wm.cameras, tiny["cache"], False)
    ee, robot = wm.mapper.parts
    own = root / "pf-all-maps"  # (not the shared cache: the robot-maps test counts the selections drawn there)
    own.mkdir(exist_ok=True)
    for e, m in zip(lat.episodes, frame_maps(lat, robot, own, progress=False), strict=True):
        e.robot = m
    bank = _ClipBank([lat], wm.interface, 16)
    bank.mapper, bank.reprojector, bank.robot_maps = ee, wm.reprojector, True
    sampler = make_sampler(DEFAULT_SAMPLER, dict(training_scheduler(meta["objective"]["prediction_type"]).config))
    sampler.set_timesteps(DEFAULT_STEPS)

    ep = lat.episodes[0]
    for draw_seed in range(20):  # a draw that gives the clip from frame 40 both rounds before it
        if np.random.default_rng(draw_seed).integers(0, 3) == 2:
            break
    idx = np.array([bank.recorded(0, 40)])
    x0 = bank.batch(idx)[0]
    rng, gen = np.random.default_rng(draw_seed), torch.Generator().manual_seed(7)
    cond, ks = pushed_conditioning(dit, bank, idx, x0, None, 2, rng, gen, sampler, wm.residual)
    assert ks == [2]
    # The closed loop: from the true latent at frame 10, the commands that led from there to frame 40.
    (st,) = wm.start([{c: np.zeros((*wm.image_size, 3), np.uint8) for c in wm.cameras}], [ep.state[0]], [0])
    st.latent, st.joints = ep.latents[10].float(), np.asarray(ep.actions[9], np.float64)
    st.generator = torch.Generator().manual_seed(7)
    (res,) = wm.step([st], [np.asarray(ep.actions[10:40])], steps=DEFAULT_STEPS, sampler=DEFAULT_SAMPLER, fk=False)
    torch.testing.assert_close(cond[0, 0], res.latents[-1], atol=1e-5, rtol=1e-5)
    assert (cond[0, 0] - x0[0, 0]).abs().max() > 1e-3  # a model-made context is not the true frame
    # With the robot maps blanked the rounds come out otherwise: the earlier rounds really read them.
    drawn, ep.robot = ep.robot, np.zeros_like(ep.robot)
    blank, _ = pushed_conditioning(
        dit, bank, idx, x0, None, 2, np.random.default_rng(draw_seed), torch.Generator().manual_seed(7), sampler, True
    )
    assert (blank - cond).abs().max() > 1e-4
    ep.robot = drawn
    still = bank.draw(np.random.default_rng(0), 1, still=1.0)  # a held-still clip keeps its rest frame
    assert still[0] >= len(bank)
    c_still, k_still = pushed_conditioning(dit, bank, still, bank.batch(still)[0], None, 2, rng, gen, sampler, True)
    assert k_still == [0]
    torch.testing.assert_close(c_still[0, 0], bank.batch(still)[0][0, 0])
    with pytest.raises(IndexError, match="no 16-frame window from frame"):
        bank.recorded(0, ep.latents.shape[0] - 10)


def test_an_anchored_model_carries_the_first_latent_through_the_closed_loop(tiny):
    """The world model stores each episode's first latent and hands it to every round; a different anchor changes
    the rounds that follow, so it is really read."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    root = tiny["root"]
    if not (root / "pf-straight" / "model").is_dir():
        train(_cfg(tiny, root / "pf-straight", steps=4, anchor=True, pushforward=2), progress=False)
    wm = WorldModel.from_pretrained(root / "pf-straight")
    assert wm.has_anchor and not _straight_model(tiny)[0].has_anchor
    with torch.no_grad():  # training 4 steps barely moves the new weights: make the anchor's influence visible
        wm.dit.patch.weight[:, -wm.dit.patch.weight.shape[1] // 2 :] += 0.3 * torch.randn(
            wm.dit.patch.weight.shape[0], wm.dit.patch.weight.shape[1] // 2
        )
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    first = {c: ds.video(0, c)[0] for c in wm.cameras}
    st = wm.start([first], [arr["observation.state"][0]], [0])
    anchor = st[0].anchor.clone()
    torch.testing.assert_close(anchor, st[0].latent)
    out = wm.step(st, [arr["action"][:30]], steps=1)[0].latents
    torch.testing.assert_close(st[0].anchor, anchor)  # two rounds later: still the first observation's latent
    st2 = wm.start([first], [arr["observation.state"][0]], [0])
    st2[0].anchor = torch.zeros_like(anchor)
    other = wm.step(st2, [arr["action"][:30]], steps=1)[0].latents
    assert (other - out).abs().max() > 1e-3
    with pytest.raises(ValueError, match="pass anchor"):
        wm.sample_latents(st[0].latent[None], torch.zeros(1, 15, wm.dit.config.action_dim), [torch.Generator()])


def test_x_prediction_is_a_setting_of_the_run(tiny):
    """--prediction-type sample (x-prediction): the scheduler the model ships with predicts samples, and the loss
    target is the clean (residual) clip, which a DiT that outputs it exactly would score 0 on."""
    root = tiny["root"]
    train(_cfg(tiny, root / "xpred", steps=2, prediction_type="sample", residual=False), progress=False)
    model = root / "xpred" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert meta["objective"]["prediction_type"] == "sample" and meta["objective"]["residual"] is False
    assert json.loads((model / "scheduler" / "scheduler_config.json").read_text())["prediction_type"] == "sample"
    assert "DDPM, sample" in (model / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*objective"):
        train(_cfg(tiny, root / "xpred", steps=4, prediction_type="v_prediction", residual=False), progress=False)
    with pytest.raises(ValueError, match="--prediction-type 'x0'.*sample"):
        _cfg(tiny, root / "bad", prediction_type="x0").resolved()
    # With x-prediction and one DDIM step the sample is the network's output, up to DDIM's last-step remix with
    # the implied noise (alpha_cumprod[0] = 1 - 1e-4 with set_alpha_to_one=False): what the arena gets at 1 step.
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    wm = WorldModel.from_pretrained(model)
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    st = wm.start([{c: ds.video(0, c)[0] for c in wm.cameras}], [arr["observation.state"][0]], [3])
    cond = st[0].latent[None].clone()
    feats = torch.from_numpy(wm.interface.features(arr["action"][:15], arr["observation.state"][0])[None])
    g = torch.Generator().manual_seed(3)
    lat = wm.sample_latents(cond, feats, [g], steps=1)
    x = torch.randn((16, *cond.shape[1:]), generator=torch.Generator().manual_seed(3))[None]
    x[:, 0] = cond
    t = wm.train_scheduler["num_train_timesteps"] - 1
    with torch.no_grad():
        x0 = wm.dit(x, torch.tensor([t]), feats.float())[:, 1:]
    ac = DDPMScheduler.from_config(wm.train_scheduler).alphas_cumprod
    eps = (x[:, 1:] - ac[t].sqrt() * x0) / (1 - ac[t]).sqrt()
    torch.testing.assert_close(lat, ac[0].sqrt() * x0 + (1 - ac[0]).sqrt() * eps, atol=1e-5, rtol=1e-4)
    assert float((lat - x0).abs().max()) < 0.05 * float(x.abs().max())


def test_context_frames_condition_a_round_on_the_last_k_latents(tiny):
    """--context-frames 2: clips are 2 clean frames + 15 predicted; the closed loop hands each round the last two
    latents (the first one repeated at the start), across rounds and a partial last round."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    root = tiny["root"]
    train(_cfg(tiny, root / "ctx2", steps=2, context_frames=2), progress=False)
    model = root / "ctx2" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert meta["context_frames"] == 2 and meta["num_frames"] == 17
    assert json.loads((model / "dit" / "config.json").read_text())["context_frames"] == 2
    assert "the last 2 frames condition each round" in (model / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*context_frames"):
        train(_cfg(tiny, root / "ctx2", steps=4, context_frames=1), progress=False)
    with pytest.raises(ValueError, match="reads 2 context frame.*--context-frames 2"):
        train(_cfg(tiny, root / "ctx2-ft", steps=2, init=str(root / "ctx2")), progress=False)
    with pytest.raises(ValueError, match="--context-frames 9"):
        _cfg(tiny, root / "bad", context_frames=9).resolved()
    with pytest.raises(ValueError, match="--pushforward.*one context frame"):
        _cfg(tiny, root / "bad", context_frames=2, pushforward=1).resolved()

    wm = WorldModel.from_pretrained(model)
    assert wm.round_len == 15 and wm.context_frames == 2
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    first = {c: ds.video(0, c)[0] for c in wm.cameras}
    st = wm.start([first], [arr["observation.state"][0]], [4])
    torch.testing.assert_close(st[0].context(), st[0].latent[None].repeat(2, 1, 1, 1, 1))
    res = wm.step(st, [arr["action"][:20]], steps=1)[0]  # a whole round, then 5 steps of a padded one
    assert res.frames.shape == (20, 2, 32, 32, 3) and st[0].rounds == 2
    torch.testing.assert_close(st[0].latent, res.latents[19])
    torch.testing.assert_close(st[0].history[0], res.latents[18])
    # The same chunk in two calls gives the same frames: the history crosses step() calls as it crosses rounds.
    st2 = wm.start([first], [arr["observation.state"][0]], [4])
    a = wm.step(st2, [arr["action"][:15]], steps=1)[0]
    torch.testing.assert_close(st2[0].history[0], a.latents[13])
    b = wm.step(st2, [arr["action"][15:20]], steps=1)[0]
    torch.testing.assert_close(torch.cat([a.latents, b.latents]), res.latents)
    with pytest.raises(ValueError, match="reads 2 context latent"):
        wm.sample_latents(st[0].latent[None], torch.zeros(1, 15, wm.dit.config.action_dim), [torch.Generator()])


def test_ee_maps_are_a_setting_of_the_run(tiny):
    """--ee-maps: the DiT reads the commanded tool-centre point drawn into the calibrated side view; the twin's
    calibration comes with its data, the wrist view (on the hand) gets none, and the closed loop makes the maps."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset
    from echoarena.wm.ee_maps import CHANNELS, EEMapper

    root = tiny["root"]
    train(_cfg(tiny, root / "maps", steps=2, ee_maps=True), progress=False)
    model = root / "maps" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert list(meta["ee_maps"]["calibration"]) == ["side"] and meta["ee_maps"]["channels"] == CHANNELS
    assert json.loads((model / "dit" / "config.json").read_text())["map_channels"] == CHANNELS
    assert "End-effector maps" in (model / "README.md").read_text()
    with pytest.raises(ValueError, match="different settings.*ee_maps"):
        train(_cfg(tiny, root / "maps", steps=4, ee_maps=False), progress=False)
    with pytest.raises(ValueError, match="reads end-effector maps; pass --ee-maps"):
        train(_cfg(tiny, root / "maps-ft", steps=2, init=str(root / "maps")), progress=False)

    wm = WorldModel.from_pretrained(model)
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    st = wm.start([{c: ds.video(0, c)[0] for c in wm.cameras}], [arr["observation.state"][0]], [2])
    assert wm.step(st, [arr["action"][:20]], steps=1)[0].frames.shape == (20, 2, 32, 32, 3)
    with pytest.raises(ValueError, match="reads end-effector maps: pass maps"):
        wm.sample_latents(st[0].latent[None], torch.zeros(1, 15, wm.dit.config.action_dim), [torch.Generator()])

    # The maps put the blob where the tool-centre point projects: over the episode the arm comes into the side view.
    mapper = EEMapper(wm.embodiment, meta["ee_maps"]["calibration"], wm.cameras, (32, 32), (16, 16))
    m = mapper.maps(arr["action"])
    assert m.shape == (len(arr["action"]), 2, CHANNELS, 16, 16)
    assert float(np.abs(m[:, 1]).max()) == 0.0  # the wrist view has no fixed calibration
    seen = m[:, 0, 0].reshape(len(m), -1).max(1) > 0.5
    assert seen.any()
    t = int(np.flatnonzero(seen)[-1])
    from echoarena.kinematics import Kinematics
    from echoarena.twin.calibration import project

    tcp = Kinematics(wm.embodiment).fk_all(arr["action"][t : t + 1], check=False)[0, 0, :3, 3]
    u, v = project(meta["ee_maps"]["calibration"]["side"], tcp[None])[0][0]
    peak = np.unravel_index(np.argmax(m[t, 0, 0]), (16, 16))
    assert abs(peak[0] + 0.5 - v / 2) <= 0.5 and abs(peak[1] + 0.5 - u / 2) <= 0.5
    grip = np.clip(arr["action"][t, -1], 0, 1)
    np.testing.assert_allclose(m[t, 0, 2], grip * m[t, 0, 0], atol=1e-6)


def test_shipped_codec_keeps_the_objects_of_the_reframed_twin():
    """The shipped codec (echoarena/models/twin-codec, card: held-out object IoU 0.854) round-trips fresh twin scenes
    with their objects: measured on 4 scenes of seeds it never saw, one per task."""
    from echoarena.twin.env import TwinConfig, TwinEnv
    from echoarena.wm.metrics_image import object_iou, pooled_psnr
    from echoarena.wm.vae import FrameCodec

    codec = FrameCodec.from_pretrained(Path(__import__("echoarena").__file__).parent / "models" / "twin-codec")
    frames = []
    for i, task in enumerate(("pick_place_red", "stack_green_yellow", "push_blue_target", "both_cubes_plate")):
        with TwinEnv(task, TwinConfig()) as env:
            obs = env.reset(950000 + i)
            frames += [obs.images["side"], obs.images["wrist"]]
    frames = np.stack(frames)
    rec = codec.decode(codec.encode(frames))
    assert pooled_psnr(rec, frames) > 26.0
    assert float(np.nanmean(object_iou(rec, frames))) > 0.75


def test_recipe_options_reach_the_run_from_the_command_line(tiny, tmp_path):
    """The recipe's options as `echoarena train` flags end up in the run's settings (what resuming compares)."""
    out = tmp_path / "cli-run"
    r = subprocess.run(
        [
            sys.executable, "-m", "echoarena", "train", "--preset", "tiny", "--stage", "pretrain",
            "--data", str(tiny["data"]), "--vae", str(tiny["vae"]), "--out", str(out), "--cache", str(tiny["cache"]),
            "--steps", "1", "--quiet", "--prediction-type", "sample", "--no-residual", "--context-frames", "2",
            "--ee-maps",
        ],
        capture_output=True,
        text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["objective"] == {"prediction_type": "sample", "residual": False}
    assert cfg["context_frames"] == 2 and cfg["ee_maps"] is True


def test_recorded_data_past_a_limit_is_reported_not_refused(tiny, tmp_path):
    """Recorded joints a hair outside the limits (an encoder's noise) are what happened: training and fidelity replay
    them as recorded and report how many and how far; a policy's chunk with the same values is still refused."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from echoarena import robots
    from echoarena.chunks import ActionChunk

    data = tmp_path / "strays"
    shutil.copytree(tiny["data"], data)
    for f in (data / "data").rglob("*.parquet"):
        t = pq.read_table(f)
        act = np.array(t.column("action").to_pylist(), np.float32)
        first = np.flatnonzero(t.column("episode_index").to_numpy() == 0)[:2]
        act[first, -1] = -0.0002  # the gripper channel, limits [0, 1]
        t = t.set_column(
            t.schema.get_field_index("action"), "action", pa.array(list(act), t.schema.field("action").type)
        )
        pq.write_table(t, f)
    wm, _, _ = _straight_model(tiny)
    rep = run_fidelity(
        FidelityConfig(data=str(data), out=str(tmp_path / "f.json"), model=wm.path, rounds=1, episodes=1),
        progress=False,
    )
    stray = rep["summary"]["recorded_outside_limits"]
    assert (
        stray["values"] == 2 and stray["episodes"] == 1 and stray["by_channel"] == {wm.embodiment.action_names[-1]: 2}
    )
    assert stray["max_excess"] == pytest.approx(0.0002, rel=1e-3)
    cfg = TrainConfig(
        data=[str(data)],
        out=str(tmp_path / "run"),
        vae=str(tiny["vae"]),
        preset="tiny",
        cache=str(tmp_path / "cache"),
        steps=2,
        ckpt_every=2,
        val_every=2,
        val_clips=4,
    )
    assert np.isfinite(train(cfg, progress=False)["loss"])
    meta = json.loads((tmp_path / "run" / "model" / "echoarena.json").read_text())
    assert meta["recorded_outside_limits"]["values"] == 2
    home = np.r_[0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785, -0.0002][None]  # the twin's home pose, gripper past 0
    with pytest.raises(robots.JointLimitError, match="outside its limits"):
        ActionChunk.check(home, wm.embodiment)


THREE_LINK_URDF = """<?xml version="1.0"?>
<robot name="threelink">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tool"/>
  <joint name="j0" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j1" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l2"/><child link="tool"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
</robot>
"""


def test_a_robot_the_registry_does_not_know_travels_with_its_model(tmp_path):
    """A lab's own robot (a URDF path, 3 action channels, not the twin's 8): `train --embodiment PATH` trains for its
    layout, and the model folder carries the robot (its description and a copy of the URDF), so loading the model
    and measuring fidelity work with the original file gone."""
    import shutil

    from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData

    urdf = tmp_path / "src" / "threelink.urdf"
    urdf.parent.mkdir()
    urdf.write_text(THREE_LINK_URDF)
    data = tmp_path / "lab"
    w = DatasetWriter(
        data,
        fps=10,
        robot_type="threelink",
        cameras=("front", "hand"),
        image_size=(32, 32),
        state_names=["j0", "j1", "j2"],
        action_names=["j0", "j1", "j2"],
    )
    rng = np.random.default_rng(0)
    y, x = np.mgrid[:32, :32]
    for e in range(3):
        T = 20
        q = np.cumsum(rng.normal(scale=0.05, size=(T, 3)), 0).astype(np.float32)
        imgs = {
            c: np.stack(
                [
                    np.stack([(x * 6 + 9 * t + o) % 256, (y * 5 + e * 20) % 256, np.full_like(x, 90)], -1)
                    for t in range(T)
                ]
            ).astype(np.uint8)
            for o, c in ((0, "front"), (70, "hand"))
        }
        w.add_episode(EpisodeData(images=imgs, state=q, action=q, task="wave", extra={"success": e % 2 == 0}))
    vae = tmp_path / "vae"
    train_vae([data], vae, TwinVAEConfig(steps=2, batch_size=4), progress=False)
    run = tmp_path / "run"
    cfg = TrainConfig(
        data=[str(data)],
        out=str(run),
        vae=str(vae),
        preset="tiny",
        embodiment=str(urdf),
        cache=str(tmp_path / "c"),
        steps=2,
        ckpt_every=2,
        val_every=2,
        val_clips=4,
    )
    assert np.isfinite(train(cfg, progress=False)["loss"])
    meta = json.loads((run / "model" / "echoarena.json").read_text())
    assert meta["embodiment"] == "threelink" and meta["robot"]["urdf"] == "robot/threelink.urdf"
    assert (run / "model" / "robot" / "threelink.urdf").read_text() == THREE_LINK_URDF
    shutil.rmtree(urdf.parent)  # the lab's file is gone: the model still knows its robot
    wm = WorldModel.from_pretrained(run / "model")
    assert wm.embodiment.name == "threelink" and wm.embodiment.action_dim == 3 and wm.dit.config.action_dim == 3
    rep = run_fidelity(
        FidelityConfig(data=str(data), out=str(tmp_path / "f.json"), model=str(run / "model"), rounds=1), progress=False
    )
    s = rep["summary"]
    assert np.isfinite(s["psnr_model_step15"]) and "objects_model_step15" not in s  # no twin objects to measure


def _lab_dataset(root: Path, names: list[str], robot_type: str, lo: np.ndarray, hi: np.ndarray) -> Path:
    """A small LeRobot v3 dataset of a lab's robot (not the twin): 3 episodes of 20 frames, views front/hand at 32²,
    joints wandering inside [lo, hi]."""
    from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData

    w = DatasetWriter(
        root,
        fps=10,
        robot_type=robot_type,
        cameras=("front", "hand"),
        image_size=(32, 32),
        state_names=names,
        action_names=names,
    )
    rng = np.random.default_rng(0)
    y, x = np.mgrid[:32, :32]
    for e in range(3):
        T = 20
        q = (lo + (hi - lo) * (0.5 + 0.4 * np.sin(np.cumsum(rng.normal(scale=0.3, size=(T, len(names))), 0)))).astype(
            np.float32
        )
        imgs = {
            c: np.stack(
                [
                    np.stack([(x * 6 + 9 * t + o) % 256, (y * 5 + e * 20) % 256, np.full_like(x, 90)], -1)
                    for t in range(T)
                ]
            ).astype(np.uint8)
            for o, c in ((0, "front"), (70, "hand"))
        }
        w.add_episode(EpisodeData(images=imgs, state=q, action=q, task="wave", extra={"success": e % 2 == 0}))
    return root


def _train_cli(data: Path, vae: Path, run: Path, *extra: str) -> int:
    from echoarena.cli import main

    return main(
        ["train", "--data", str(data), "--out", str(run), "--vae", str(vae), "--preset", "tiny", "--steps", "2"]
        + ["--ckpt-every", "2", "--cache", str(run.parent / "cache"), "--quiet", *extra]
    )


def test_an_mjcf_robot_travels_with_its_model(tmp_path, capsys):
    """`train --embodiment PATH.xml --gripper-joints finger --interface ee_pose`: the MJCF is a robot as a URDF is —
    reported on stderr with the end effector chosen, copied into the model folder, its description (with MuJoCo's
    limits) in echoarena.json — and the model loads and measures fidelity with the original file gone; its ee_pose
    features carry the finger."""
    import shutil

    from test_kinematics import TINY_MJCF  # pytest puts tests/ on sys.path

    xml = tmp_path / "src" / "tinyarm.xml"
    xml.parent.mkdir()
    xml.write_text(TINY_MJCF)
    emb = robots.from_file(xml, gripper_joints="finger")
    lo, hi = emb.action_bounds()
    data = _lab_dataset(tmp_path / "lab", emb.action_names, "tinyarm", lo, hi)
    vae = tmp_path / "vae"
    train_vae([data], vae, TwinVAEConfig(steps=2, batch_size=4), progress=False)
    run = tmp_path / "run"
    assert (
        _train_cli(data, vae, run, "--embodiment", str(xml), "--gripper-joints", "finger", "--interface", "ee_pose")
        == 0
    )
    err = capsys.readouterr().err
    assert "train: robot tinyarm, 4 action channels (j1, j2, j3, finger); user MJCF" in err
    assert "end effector hand (the link the gripper joint finger hangs from" in err
    meta = json.loads((run / "model" / "echoarena.json").read_text())
    assert meta["robot"]["urdf"] == "robot/tinyarm.xml" and meta["robot"]["joint_limits"]["finger"] == [0.0, 0.04]
    assert meta["interface"]["carried"] == [[3]] and meta["interface"]["dim"] == 10
    assert (run / "model" / "robot" / "tinyarm.xml").read_text() == TINY_MJCF
    shutil.rmtree(xml.parent)
    wm = WorldModel.from_pretrained(run / "model")
    assert wm.embodiment.action_names == emb.action_names and wm.embodiment.arms[0].gripper.channels == "joints"
    np.testing.assert_allclose(wm.embodiment.action_bounds()[1], hi)
    rep = run_fidelity(
        FidelityConfig(data=str(data), out=str(tmp_path / "f.json"), model=str(run / "model"), rounds=1), progress=False
    )
    assert np.isfinite(rep["summary"]["psnr_model_step15"])


def test_a_robot_described_by_its_data_alone(tmp_path, capsys):
    """`--embodiment from-data`: no URDF or MJCF, the joint names and (widened) limits from the dataset's metadata.
    The joint interface trains; ee_pose is refused before any encoding, naming what is missing; bad gripper or frame
    arguments are one line naming the flag. The model carries the description, so it loads with the data gone."""
    import shutil

    names = ["waist", "shoulder", "elbow", "wrist", "grip"]
    lo, hi = np.array([-1.0, -0.5, 0.0, -2.0, 0.0]), np.array([1.0, 0.5, 1.5, 2.0, 0.08])
    data = _lab_dataset(tmp_path / "lab", names, "lab_arm", lo, hi)
    vae = tmp_path / "vae"
    train_vae([data], vae, TwinVAEConfig(steps=2, batch_size=4), progress=False)
    run = tmp_path / "run"
    bad = [
        (
            ["--interface", "ee_pose"],
            "--interface ee_pose: needs end-effector poses, and the robot 'lab_arm' has no "
            "kinematic model (a URDF or MJCF); pass --embodiment PATH.urdf or PATH.xml, or use --interface joint",
        ),
        (["--gripper-joints", "claw"], "--gripper-joints: claw not among the dataset's action names"),
        (["--gripper-joints", "waist"], "--gripper-joints: waist must be the last action channel(s)"),
        (["--ee-frame", "tool"], "--ee-frame tool: a robot described from the data has no kinematic model"),
    ]
    for args, msg in bad:
        assert _train_cli(data, vae, run, "--embodiment", "from-data", *args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith(f"echoarena: error: {msg}"), err
    assert not (tmp_path / "cache").exists()  # refused before encoding anything
    assert _train_cli(data, vae, run, "--embodiment", "from-data", "--gripper-joints", "grip") == 0
    assert "train: robot lab_arm, 5 action channels (waist, shoulder, elbow, wrist, grip)" in capsys.readouterr().err
    meta = json.loads((run / "model" / "echoarena.json").read_text())
    assert meta["embodiment"] == "lab_arm" and meta["robot"]["urdf"] is None and not (run / "model" / "robot").exists()
    stats = json.loads((data / "meta" / "stats.json").read_text())["action"]
    rmin, rmax = np.array(stats["min"]), np.array(stats["max"])
    pad = np.maximum(robots.DATA_LIMIT_MARGIN * (rmax - rmin), 1e-3)
    moved = tmp_path / "elsewhere"
    shutil.move(data, moved)  # the model knows its robot without the dataset
    wm = WorldModel.from_pretrained(run / "model")
    emb = wm.embodiment
    assert emb.name == "lab_arm" and emb.action_names == names and not emb.has_kinematics
    np.testing.assert_allclose(emb.action_bounds()[0], rmin - pad, rtol=1e-6)
    np.testing.assert_allclose(emb.action_bounds()[1], rmax + pad, rtol=1e-6)
    assert meta["recorded_outside_limits"]["values"] == 0
    with pytest.raises(robots.JointLimitError, match="waist"):
        emb.check_actions(np.r_[rmax[0] + 2 * pad[0] + 0.01, rmin[1:]][None])
    with pytest.raises(ValueError, match="no kinematic model"):
        Kinematics.for_embodiment(emb)
    rep = run_fidelity(
        FidelityConfig(data=str(moved), out=str(tmp_path / "f.json"), model=str(run / "model"), rounds=1),
        progress=False,
    )
    assert np.isfinite(rep["summary"]["psnr_model_step15"])


TWO_FINGER_URDF = """<?xml version="1.0"?>
<robot name="pincher">
  <link name="base"/><link name="l1"/><link name="hand"/><link name="left"/><link name="right"/>
  <joint name="j0" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j1" type="revolute"><parent link="l1"/><child link="hand"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="l_close" type="prismatic"><parent link="hand"/><child link="left"/><origin xyz="0 0.02 0.05"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
  <joint name="r_close" type="prismatic"><parent link="hand"/><child link="right"/><origin xyz="0 -0.02 0.05"/>
    <axis xyz="0 -1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
</robot>
"""


@pytest.mark.parametrize("width", [4, 3])
def test_declared_fingers_follow_the_datas_action_layout(tmp_path, width):
    """`--gripper-joints l_close,r_close`: data that records both fingers keeps them as two channels in metres; data
    with one gripper channel gets one [0, 1] value mapped onto both. The hand they hang from is the end effector."""
    from echoarena.wm.train import _embodiment

    urdf = tmp_path / "pincher.urdf"
    urdf.write_text(TWO_FINGER_URDF)
    names = ["j0", "j1", "l_close", "r_close"] if width == 4 else ["j0", "j1", "right_gripper"]
    lo, hi = np.r_[-1.0, -1.0, np.zeros(width - 2)], np.r_[1.0, 1.0, np.full(width - 2, 0.04 if width == 4 else 1.0)]
    data = _lab_dataset(tmp_path / "lab", names, "pincher", lo, hi)
    rc = {"embodiment": str(urdf), "gripper_joints": "l_close,r_close", "ee_frame": None, "data": [str(data)]}
    emb = _embodiment(dict(rc, interface="ee_delta", ee_maps=False), None)
    assert emb.action_names == names and emb.arms[0].ee_frame == "hand"
    assert emb.arms[0].gripper.channels == ("joints" if width == 4 else "value")
    assert ActionInterface("ee_delta", emb).dim == 9 + width - 2  # the gripper's channel(s) ride with the pose
    with pytest.raises(ValueError, match=r"^--gripper-joints/--ee-frame: the registry's 'panda' has its own"):
        _embodiment(dict(rc, embodiment="panda", interface="joint", ee_maps=False), None)


def _assert_same_steps(run_a, run_b, rtol: float, atol: float = 0.0) -> None:
    """Two runs' logs: the same steps logged, their losses equal to ``rtol``/``atol``."""
    log_a, log_b = ([json.loads(x) for x in (r / "log.jsonl").read_text().splitlines()] for r in (run_a, run_b))
    assert [e["step"] for e in log_a] == [e["step"] for e in log_b]
    np.testing.assert_allclose([e["loss"] for e in log_b], [e["loss"] for e in log_a], rtol=rtol, atol=atol)


def test_compiled_training_computes_the_same_steps(tiny):
    """--compile changes how a step is computed, not what: the same losses as eager training to float rounding; it
    is not among the settings a resumed run must share, so a compiled leg resumes an eager run and vice versa."""
    root = tiny["root"]
    eager = train(_cfg(tiny, root / "eager", steps=2), progress=False)
    compiled = train(_cfg(tiny, root / "compiled", steps=2, compile=True), progress=False)
    _assert_same_steps(root / "eager", root / "compiled", rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(compiled["val_loss"], eager["val_loss"], rtol=2e-3)
    assert _cfg(tiny, root / "eager", compile=True).resolved() == _cfg(tiny, root / "eager").resolved()


def test_bf16_training_computes_nearly_the_same_steps(tiny):
    """--bf16 (the forward pass under CPU autocast): the losses within bfloat16's rounding of float32 training's, the
    weights and optimiser float32; how a step is computed, not a setting, so a bf16 leg resumes a float32 run."""
    root = tiny["root"]
    fp32 = train(_cfg(tiny, root / "fp32", steps=2), progress=False)
    mixed = train(_cfg(tiny, root / "bf16", steps=2, bf16=True), progress=False)
    _assert_same_steps(root / "fp32", root / "bf16", rtol=3e-2)
    np.testing.assert_allclose(mixed["val_loss"], fp32["val_loss"], rtol=3e-2)
    from echoarena.wm.dit import ActionDiT
    from echoarena.wm.precision import bf16_forward

    layer, x = torch.nn.Linear(64, 64), torch.randn(8, 64)
    out = bf16_forward(layer)(x)  # computed in bfloat16, handed back in float32
    assert out.dtype == torch.float32 and not torch.equal(out, layer(x))
    torch.testing.assert_close(out, layer(x), rtol=0, atol=5e-2)

    saved = ActionDiT.from_pretrained(root / "bf16" / "checkpoint" / "dit")
    assert {p.dtype for p in saved.parameters()} == {torch.float32}
    assert _cfg(tiny, root / "fp32", bf16=True).resolved() == _cfg(tiny, root / "fp32").resolved()
    assert train(_cfg(tiny, root / "fp32", steps=3, bf16=True), progress=False)["step"] == 3
    # ... and with --compile (the long run's pair): the compiled forward under autocast
    both = train(_cfg(tiny, root / "bf16-compiled", steps=2, bf16=True, compile=True), progress=False)
    np.testing.assert_allclose(both["val_loss"], fp32["val_loss"], rtol=3e-2)


def test_state_conditioning_and_still_clips(tiny):
    """--state-conditioning: every frame's features carry the chunk start's, grown with zero weights onto a plain
    --init model (which then predicts what it did), recorded in the interface so the closed loop feeds it; and
    --still-clips: a fraction of each batch holds a resting arm still (its latent repeated, its joints commanded)."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset
    from echoarena.wm.dit import ActionDiT
    from echoarena.wm.train import Objective, _build_banks, _ClipBank

    root = tiny["root"]
    if not (root / "straight" / "model").is_dir():
        train(_cfg(tiny, root / "straight", steps=2), progress=False)
    plain = ActionDiT.from_pretrained(root / "straight" / "model" / "dit", low_cpu_mem_usage=False)
    grown = plain.grown(action_dim=2 * plain.config.action_dim)
    x = torch.randn(2, 16, 2, plain.config.in_channels, plain.config.latent_height, plain.config.latent_width)
    a = torch.randn(2, 15, plain.config.action_dim)
    s = torch.randn(2, 15, plain.config.action_dim)
    t = torch.tensor([10, 900])
    torch.testing.assert_close(grown(x, t, torch.cat([a, s], -1)), plain(x, t, a))
    with pytest.raises(ValueError, match="action_dim can only grow"):
        grown.grown(action_dim=plain.config.action_dim)

    cfg = _cfg(tiny, root / "state", steps=4, init=str(root / "straight"), state_conditioning=True, still_clips=0.5)
    train(cfg, progress=False)
    model = root / "state" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    dim = meta["interface"]["dim"]
    assert meta["interface"]["with_start"] and dim == 2 * len(meta["interface"]["mean"])
    assert json.loads((model / "dit" / "config.json").read_text())["action_dim"] == dim
    card = (model / "README.md").read_text()
    assert "- State: every frame's action features" in card and "- Held-still clips: 50% of each batch" in card
    with pytest.raises(ValueError, match="reads the chunk's start joints; pass --state-conditioning"):
        train(_cfg(tiny, root / "state-ft", steps=2, init=str(model)), progress=False)
    for bad, match in ((0.7, "--still-clips 0.7"), (float("nan"), "--still-clips nan")):
        with pytest.raises(ValueError, match=match):
            _cfg(tiny, root / "bad", still_clips=bad).resolved()

    # An export made before these settings existed still resumes (they count as off), and refuses them turned on.
    from echoarena.wm.train import _check_resumable

    straight = root / "straight" / "model"
    meta_old = json.loads((straight / "echoarena.json").read_text())
    for k in ("state_conditioning", "still_clips"):
        meta_old["train"]["config"].pop(k, None)
    rc_old = _cfg(tiny, root / "straight-again", steps=9).resolved()
    _check_resumable(straight, meta_old, rc_old)
    with pytest.raises(ValueError, match="other settings \\(state_conditioning\\)"):
        _check_resumable(straight, meta_old, _cfg(tiny, root / "x", steps=9, state_conditioning=True).resolved())

    # A new machine (`make twin-world-model-long`): the committed export replaced the plain --init model under the
    # same folder name, so that folder is both the --init (its name is what the run recorded) and the --resume-from;
    # the grown DiT is not grown again and the run goes on from the export's step.
    import shutil

    machine2 = root / "machine2" / "straight"
    shutil.copytree(model, machine2)
    again = _cfg(tiny, root / "machine2" / "run", steps=6, init=str(machine2), state_conditioning=True, still_clips=0.5)
    again.resume_from = str(machine2)
    last = train(again, progress=False)
    assert last["step"] == 6
    log = [json.loads(x) for x in (root / "machine2" / "run" / "log.jsonl").read_text().splitlines()]
    assert log[0]["step"] == 4 and log[0]["resumed_from"] == str(machine2)
    resumed_cfg = json.loads((root / "machine2" / "run" / "model" / "dit" / "config.json").read_text())
    assert resumed_cfg["action_dim"] == dim
    assert "_name_or_path" not in resumed_cfg  # the folder it was loaded from, a path on this machine, does not ship
    # Shipped under another name (the default model's folder): that folder as --init and --resume-from goes on, from
    # the export on a new machine and from the run folder's checkpoint here; another --init is still refused.
    shipped = root / "machine2" / "twin-default"
    shutil.copytree(root / "machine2" / "run" / "model", shipped)
    for out in (root / "machine3" / "run", root / "machine2" / "run"):
        moved = _cfg(tiny, out, steps=8, init=str(shipped), state_conditioning=True, still_clips=0.5)
        moved.resume_from = str(shipped)
        assert train(moved, progress=False)["step"] == 8
    elsewhere = _cfg(
        tiny, root / "machine2" / "run", steps=9, init=str(machine2), state_conditioning=True, still_clips=0.5
    )
    with pytest.raises(ValueError, match="different settings \\(init\\)"):
        train(elsewhere, progress=False)

    # The closed loop hands the model the start: holding the first joints, the features say "no motion".
    wm = WorldModel.from_pretrained(model)
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    j0 = arr["observation.state"][0]
    f = wm.interface.features(np.repeat(j0[None], 15, 0), j0)
    half = f.shape[1] // 2
    np.testing.assert_allclose(f[:, :half], f[:, half:], atol=1e-6)
    moving = wm.interface.features(arr["action"][:15], j0)
    np.testing.assert_allclose(moving[:, half:], f[:, half:], atol=1e-6)  # the start is the same on every row
    assert not np.allclose(moving[:, :half], moving[:, half:])
    st = wm.start([{c: ds.video(0, c)[0] for c in wm.cameras}], [j0], [3])
    assert wm.step(st, [arr["action"][:20]], steps=1)[0].frames.shape == (20, 2, 32, 32, 3)

    # Held-still clips: the rest frame's latent throughout, features equal to the start's, drawn at the rate asked.
    rc = cfg.resolved()
    from echoarena.wm.latents import FrameCodec
    from echoarena.wm.presets import get_preset
    from echoarena.wm.train import _data_layout, _embodiment, _load_datasets

    codec = FrameCodec.from_pretrained(tiny["vae"])
    layout = _data_layout(rc, codec, meta)
    emb = _embodiment(rc, get_preset("tiny"))
    sets, _ = _load_datasets(rc, codec, layout, cfg.cache, emb, False)
    banks = _build_banks(sets, [], rc, get_preset("tiny"), emb, meta, sets[0].episodes[0].latents.shape[-2:], (32, 32))
    bank: _ClipBank = banks.train
    rest = bank.rest_frames()
    assert len(rest) >= len(bank.eps) and set(rest[:, 0]) == set(range(len(bank.eps)))
    idx = bank.draw(np.random.default_rng(0), 400, still=0.25)
    assert 0.15 < float(np.mean(idx >= len(bank))) < 0.35
    assert np.array_equal(bank.draw(np.random.default_rng(0), 8), np.random.default_rng(0).integers(len(bank), size=8))
    held = int(idx[idx >= len(bank)][0])
    lat, feats, obj = bank.batch(np.array([held]))
    assert torch.equal(lat[0, 0], lat[0, -1]) and torch.equal(obj[0, 0], obj[0, -1])
    np.testing.assert_allclose(feats[0, :, :half], feats[0, :, half:], atol=1e-6)
    assert (
        Objective.of_run(rc)
        .batch_loss(wm.dit.float().train(), bank, idx[:4], np.random.default_rng(1), torch.Generator().manual_seed(1))
        .isfinite()
    )


def test_another_interfaces_model_gives_its_video_layers(tiny):
    """--init with a model of another interface (the baselines from the joint pre-training): every weight carries
    over but the action input layer, which starts at zero (so the copy is the old model shown its mean action) and
    reads the new interface's features in a freshly fitted normalisation; the card says so."""
    from echoarena.wm.dit import ActionDiT

    root = tiny["root"]
    if not (root / "straight" / "model").is_dir():
        train(_cfg(tiny, root / "straight", steps=2), progress=False)
    plain = ActionDiT.from_pretrained(root / "straight" / "model" / "dit", low_cpu_mem_usage=False)
    re = plain.reembedded(9)
    x = torch.randn(2, 16, 2, plain.config.in_channels, plain.config.latent_height, plain.config.latent_width)
    t = torch.tensor([10, 900])
    torch.testing.assert_close(
        re(x, t, torch.randn(2, 15, 9)), plain(x, t, torch.zeros(2, 15, plain.config.action_dim))
    )

    train(_cfg(tiny, root / "from-joint", steps=2, interface="ee_pose", init=str(root / "straight")), progress=False)
    model = root / "from-joint" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    joint = json.loads((root / "straight" / "model" / "echoarena.json").read_text())
    assert meta["interface"]["name"] == "ee_pose" and meta["interface"]["dim"] != joint["interface"]["dim"]
    assert meta["interface"]["mean"] != joint["interface"]["mean"]  # fitted on this run's ee_pose features
    card = (model / "README.md").read_text()
    assert "a `joint` model, whose action input layer this stage learned anew (zero weights) for `ee_pose`" in card
    wm = WorldModel.from_pretrained(model)
    assert wm.interface.name == "ee_pose" and wm.dit.config.action_dim == meta["interface"]["dim"]

    # the recipe the baselines use: from the state-conditioned joint model, with the start pose carried over too
    state = root / "state-src"
    if not (state / "model").is_dir():
        train(_cfg(tiny, state, steps=2, state_conditioning=True), progress=False)
    cfg = _cfg(tiny, root / "from-state", steps=2, interface="ee_delta", init=str(state), state_conditioning=True)
    train(cfg, progress=False)
    wm = WorldModel.from_pretrained(root / "from-state" / "model")
    assert wm.interface.name == "ee_delta" and wm.interface.with_start
    assert wm.dit.config.action_dim == wm.interface.dim == 2 * wm.interface.frame_dim


def test_reprojection_puts_the_wrist_views_objects_where_they_go(tmp_path):
    """The wrist camera's mount is rigid in the FK end-effector frame (MuJoCo's camera vs Pinocchio's FK at random
    poses), and warping an episode's first wrist frame through the table plane into each later frame's commanded
    pose lands its objects far closer to where the twin renders them than repeating the frame does."""
    import mujoco

    from echoarena.twin.calibration import twin_mounts
    from echoarena.twin.scene import SceneConfig, build_scene
    from echoarena.wm.metrics_image import object_iou
    from echoarena.wm.reprojection import OUTSIDE, Reprojector, warp_latent

    mounts = twin_mounts((96, 96))
    assert set(mounts) == {"wrist"}
    m = build_scene(SceneConfig(objects=()))
    d = mujoco.MjData(m)
    emb = robots.get("panda")
    kin = Kinematics.for_embodiment(emb)
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "wrist")
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = np.asarray(START_JOINTS, np.float64).copy()
        q[:7] += rng.normal(0, 0.3, 7)
        for j, v in zip(emb.arms[0].joints, q, strict=False):
            d.qpos[m.jnt_qposadr[m.joint(j).id]] = v
        mujoco.mj_forward(m, d)
        T = np.eye(4)
        T[:3, :3] = d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = d.cam_xpos[cam]
        pred = kin.fk_all(q[None], check=False)[0, 0] @ np.asarray(mounts["wrist"]["T_ee_cam"])
        np.testing.assert_allclose(pred, T, atol=1e-6)

    data = tmp_path / "data"
    generate(
        GenerateConfig(tasks=("pick_place_red",), episodes=2, out=data, image_size=(96, 96), workers=1, seed=3),
        progress=False,
    )
    ds = LeRobotV3Dataset(data)
    rp = Reprojector(emb, mounts, ds.cameras, (96, 96), (96, 96), kin)
    wi = ds.cameras.index("wrist")
    warped_iou, repeat_iou = [], []
    for e in range(len(ds)):
        arr = ds.arrays(e)
        views = [ds.video(e, c)[:16] for c in ds.cameras]
        g = rp.grids(arr["observation.state"][0], arr["action"][:15])
        assert g.shape == (15, 2, 96, 96, 2) and (g[:, 1 - wi] == OUTSIDE).all()  # the side camera does not move
        first = torch.from_numpy(np.stack([v[0] for v in views])).permute(0, 3, 1, 2).float()[None]
        w = warp_latent(first, torch.from_numpy(g)[None])[0]  # [15, V, 4, H, W]
        assert float(w[:, 1 - wi].abs().max()) == 0.0 and 0.5 < float(w[:, wi, 3].mean()) <= 1.0
        img = w[:, wi, :3].permute(0, 2, 3, 1).numpy().clip(0, 255).astype(np.uint8)
        truth = views[wi][1:16]
        warped_iou.append(np.nanmean(object_iou(img[5:], truth[5:])))
        repeat_iou.append(np.nanmean(object_iou(np.repeat(views[wi][:1], 10, 0), truth[5:])))
    assert np.mean(warped_iou) > 0.3 and np.mean(warped_iou) > np.mean(repeat_iou) + 0.2, (warped_iou, repeat_iou)


def test_reproject_trains_grows_and_runs_closed_loop(tiny):
    """--reproject: a plain --init model grown with zero weights (it predicts what it did), the mounts recorded in
    the export and named on its card, the closed loop feeding every round its warps; an --init model that reads
    them refuses a run without --reproject."""
    from echoarena.wm.dit import ActionDiT

    root = tiny["root"]
    if not (root / "straight" / "model").is_dir():
        train(_cfg(tiny, root / "straight", steps=2), progress=False)
    plain = ActionDiT.from_pretrained(root / "straight" / "model" / "dit", low_cpu_mem_usage=False)
    grown = plain.grown(reproject_condition=True)
    c = plain.config
    x = torch.randn(2, 16, 2, c.in_channels, c.latent_height, c.latent_width)
    a, t = torch.randn(2, 15, c.action_dim), torch.tensor([10, 900])
    grids = torch.rand(2, 16, 2, c.latent_height, c.latent_width, 2) * 2 - 1
    torch.testing.assert_close(grown(x, t, a, reproject=grids), plain(x, t, a))
    with pytest.raises(ValueError, match="reproject: this DiT reads the conditioning latent reprojected"):
        grown(x, t, a)

    train(_cfg(tiny, root / "warp", steps=2, init=str(root / "straight"), reproject=True), progress=False)
    model = root / "warp" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert set(meta["reprojection"]["mounts"]) == {"wrist"}
    assert "- Reprojected context: for the camera(s) on the arm (wrist)" in (model / "README.md").read_text()
    wm = WorldModel.from_pretrained(model)
    assert wm.reprojector is not None and wm.dit.reprojects
    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    st = wm.start([np.stack([ds.video(0, cam)[0] for cam in wm.cameras])], [arr["observation.state"][0]], [0])
    (res,) = wm.step(st, [arr["action"][:20]])  # two rounds, the second from its own last frame and pose
    assert res.frames.shape == (20, 2, 32, 32, 3)
    # the warp from the first observation: the first round is the same (its conditioning latent is that
    # observation), the second warps the real first frame instead of the model's own last one
    first = WorldModel.from_pretrained(model).with_reproject_from("first")
    st = first.start([np.stack([ds.video(0, cam)[0] for cam in wm.cameras])], [arr["observation.state"][0]], [0])
    (res_first,) = first.step(st, [arr["action"][:20]])
    torch.testing.assert_close(res_first.latents[:15], res.latents[:15], rtol=0, atol=0)
    assert not torch.equal(res_first.latents[15:], res.latents[15:])
    k = wm.dit.context_frames
    x = torch.randn(1, 16, 2, c.in_channels, c.latent_height, c.latent_width)
    g = torch.rand(1, 16, 2, c.latent_height, c.latent_width, 2) * 2 - 1
    torch.testing.assert_close(
        wm.dit(x, t[:1], a[:1], reproject=g, reproject_source=x[:, k - 1]), wm.dit(x, t[:1], a[:1], reproject=g)
    )
    with pytest.raises(ValueError, match="reproject_from 'last'"):
        wm.with_reproject_from("last")
    with pytest.raises(ValueError, match="reads no reprojected context"):
        WorldModel.from_pretrained(root / "straight" / "model").with_reproject_from("first")
    with pytest.raises(ValueError, match="reads reprojected context; pass --reproject"):
        train(_cfg(tiny, root / "warp-off", steps=2, init=str(model)), progress=False)


def test_a_datasets_mounted_cameras_are_read_and_checked(tmp_path):
    """meta/camera_calibration.json: entries with T_ee_cam are cameras on the arm (the reprojection's mounts; arm 0
    unless said), the others fixed cameras; a mount without a 3×3 K is refused by name; none at all is refused by
    --reproject with the fix."""
    from echoarena.twin.calibration import CALIBRATION_FILE, dataset_calibration, dataset_mounts
    from echoarena.wm.reprojection import Reprojector

    (tmp_path / "meta").mkdir()
    K = [[100.0, 0.0, 48.0], [0.0, 100.0, 48.0], [0.0, 0.0, 1.0]]
    calib = {"front": {"K": K, "T_cam_base": np.eye(4).tolist()}, "hand": {"K": K, "T_ee_cam": np.eye(4).tolist()}}
    (tmp_path / CALIBRATION_FILE).write_text(json.dumps(calib))
    assert set(dataset_calibration(tmp_path, (96, 96))) == {"front"}
    mounts = dataset_mounts(tmp_path, (96, 96))
    assert set(mounts) == {"hand"} and mounts["hand"]["arm"] == 0
    calib["hand"]["K"] = [1.0, 2.0]
    (tmp_path / CALIBRATION_FILE).write_text(json.dumps(calib))
    with pytest.raises(ValueError, match="camera 'hand' needs 'K'.*'T_ee_cam'"):
        dataset_mounts(tmp_path, (96, 96))
    with pytest.raises(ValueError, match="--reproject: none of the views .* is a camera on the arm.*T_ee_cam"):
        Reprojector(robots.get("panda"), {}, ["front"], (96, 96), (24, 24))


def test_robot_maps_train_grow_and_feed_the_closed_loop_what_training_saw(tiny):
    """--robot-maps (with --ee-maps and --reproject) grown onto a plain --init model: the export records the rig and
    the card says so; the DiT's map input is the EE maps then the robot maps; the closed loop draws, for a round's
    commands, exactly the maps the training cache holds for those frames; the cache is drawn once; a model that
    reads them refuses a run without --robot-maps, and a robot without a URDF is refused by name."""
    from echoarena.wm.ee_maps import CHANNELS
    from echoarena.wm.latents import encode_dataset
    from echoarena.wm.robot_maps import RobotMapper, channels, frame_commands, frame_maps

    root = tiny["root"]
    if not (root / "straight" / "model").is_dir():
        train(_cfg(tiny, root / "straight", steps=2), progress=False)
    flags = dict(ee_maps=True, reproject=True, robot_maps=True)
    train(_cfg(tiny, root / "robot", steps=2, init=str(root / "straight"), **flags), progress=False)
    model = root / "robot" / "model"
    meta = json.loads((model / "echoarena.json").read_text())
    assert set(meta["robot_maps"]["calibration"]) == {"side"} and set(meta["robot_maps"]["mounts"]) == {"wrist"}
    assert "- Robot maps: the robot drawn by MuJoCo" in (model / "README.md").read_text()
    wm = WorldModel.from_pretrained(model)
    c = wm.dit.config
    fold = 32 // c.latent_height
    assert c.map_channels == CHANNELS + channels(fold) and wm.dit.reprojects
    robot = wm.mapper.parts[1]
    assert isinstance(robot, RobotMapper)

    ds = LeRobotV3Dataset(tiny["data"])
    arr = ds.arrays(0)
    # Training's cache and the closed loop agree on the maps of the same commands (frames 1–15: actions 0–14).
    from echoarena.wm.vae import FrameCodec

    lat = encode_dataset(tiny["data"], FrameCodec.from_pretrained(tiny["vae"]), wm.cameras, tiny["cache"], False)
    before = set(tiny["cache"].glob("*-robot-*.pt"))
    assert len(before) == 2  # the training episodes' and the held-out validation episode's
    ep0 = frame_maps(lat, robot, tiny["cache"], progress=False)[0]
    (drawn,) = set(tiny["cache"].glob("*-robot-*.pt")) - before  # all three episodes: a selection of its own
    stamp = drawn.stat().st_mtime_ns
    np.testing.assert_array_equal(frame_maps(lat, robot, tiny["cache"], progress=False)[0], ep0)
    assert drawn.stat().st_mtime_ns == stamp  # read, not drawn again
    live = wm.mapper.maps(arr["action"][:15])[:, :, CHANNELS:]
    np.testing.assert_allclose(live, ep0[1:16].astype(np.float32) / 255, atol=1e-6)
    np.testing.assert_array_equal(frame_commands(arr["observation.state"], arr["action"], 3)[1], arr["action"][0])
    assert live[:, 0, : fold * fold].any()  # the arm is in the side view

    st = wm.start([np.stack([ds.video(0, cam)[0] for cam in wm.cameras])], [arr["observation.state"][0]], [0])
    (res,) = wm.step(st, [arr["action"][:20]])  # two rounds
    assert res.frames.shape == (20, 2, 32, 32, 3)
    with pytest.raises(ValueError, match="reads robot maps; pass --robot-maps"):
        train(_cfg(tiny, root / "robot-off", steps=3, init=str(model), ee_maps=True, reproject=True), progress=False)
    with pytest.raises(ValueError, match="--robot-maps: draws the robot from its URDF"):
        train(_cfg(tiny, root / "robot-x", steps=2, embodiment="from-data", robot_maps=True), progress=False)
