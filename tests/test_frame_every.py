"""``frame_every``: render (twin) / decode (world model) only the frames someone reads — and change nothing else.

The same episodes run with every frame and with every third: commands and outcomes must be identical, and every frame
that both runs have too (world-model frames up to ±1 in a few pixels: the VAE decodes a different batch of latents,
and the CPU kernels' summation order follows the batch shape), the policy's and the judge's frames must always be
there, and the sparse MCAP log must verify, read back with ``None`` at the skipped steps, export a video at the
episode's clock, and open in the annotation page.
"""

from __future__ import annotations

import numpy as np
import pytest

from echoarena.arena import EpisodeSpec, TwinEnvironment, WorldModelEnvironment, _render_mask, run_episodes
from echoarena.episode_recorder import EpisodeRecorder
from echoarena.wm.world_model import WorldModel
from policies import registry
from storage import read_episode
from storage.episode_inspect import export, verify

pytestmark = pytest.mark.slow


def test_render_mask_keeps_the_policy_history_the_last_frame_and_the_judge_steps():
    m = _render_mask(15, 30, 60, history=2, frame_every=4, keep={33, 99})
    steps = np.arange(31, 46)
    assert set(steps[m]) == {32, 33, 36, 40, 44, 45}  # every 4th, the judge's 33, the chunk's last two
    assert _render_mask(15, 45, 60, history=1, frame_every=100, keep=set()).tolist() == [False] * 14 + [True]
    assert _render_mask(5, 0, 5, history=1, frame_every=1, keep=set()).all()


def _run(env, specs, every, keep=None, recorder=None):
    return run_episodes(
        env,
        specs,
        lambda s: registry.make(s.policy, s.seed),
        frame_every=every,
        keep_steps=keep,
        observers=[recorder] if recorder else [],
    )


def _same_except_skipped(dense, sparse, keep_steps, lsb: int = 0):
    for a, b in zip(dense, sparse, strict=True):
        assert b.failure is None and a.steps == b.steps
        np.testing.assert_array_equal(np.stack(a.commands), np.stack(b.commands))
        assert a.outcome == b.outcome
        for cam in a.cameras:
            got = [k for k, f in enumerate(b.frames[cam]) if f is not None]
            assert len(b.frames[cam]) == len(a.frames[cam]) and 0 < len(got) < len(a.frames[cam])
            assert set(keep_steps) <= set(got) and a.steps in got
            for k in got:
                d = np.abs(a.frames[cam][k].astype(int) - b.frames[cam][k])
                assert d.max() <= lsb and (d > 0).mean() < 0.001, (cam, k, d.max(), (d > 0).mean())


def test_twin_sparse_rendering_changes_nothing_and_logs_a_sparse_mcap(tmp_path):
    specs = [EpisodeSpec("push_blue_target", 7 + k, p) for k, p in enumerate(["servo-expert", "servo-shaky"])]
    dense = _run(TwinEnvironment(), specs, 1)
    rec = EpisodeRecorder(tmp_path / "mcap", TwinEnvironment().embodiment)
    sparse = _run(TwinEnvironment(), specs, 4, keep=lambda s, n: [5, 17], recorder=rec)
    paths = rec.finish(sparse)
    _same_except_skipped(dense, sparse, [5, 17])
    for path, r in zip(paths, sparse, strict=True):
        assert verify(path) == []
        ep = read_episode(path, decode=True)
        assert ep.steps == r.steps == 60
        for cam in r.cameras:
            assert [f is None for f in ep.frames[cam]] == [f is None for f in r.frames[cam][1:]]
            k = next(i for i, f in enumerate(ep.frames[cam]) if f is not None)
            assert np.abs(ep.frames[cam][k].astype(int) - r.frames[cam][k + 1]).mean() < 4  # JPEG
    written = export(paths[0], tmp_path / "export", fmt="gif", frames=True)
    pngs = sorted(p.name for p in written if p.suffix == ".png" and p.parent.name == "side")
    n_images = sum(f is not None for f in sparse[0].frames["side"])
    assert len(pngs) == n_images and pngs[0] == "00000.png"


def test_world_model_sparse_decoding_changes_nothing():
    wm = WorldModel.from_pretrained()
    specs = [EpisodeSpec("push_blue_target", 3, "servo-expert"), EpisodeSpec("push_blue_target", 4, "servo-slow")]
    dense = _run(WorldModelEnvironment(wm), specs, 1)
    sparse = _run(WorldModelEnvironment(wm), specs, 3, keep=lambda s, n: [1, 29, 50])
    # the codec decodes other batch sizes to within 1 LSB; the detail carry (echoarena.wm.detail_carry) can turn that
    # into 2-3 where its fade weight moves with it, still on under a thousandth of the pixels
    _same_except_skipped(dense, sparse, [1, 29, 50], lsb=3)
