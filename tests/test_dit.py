"""The world model's DiT: shapes, diffusers save/load, adaLN-Zero start, and frame-level conditioning."""

import pytest
import torch

from echoarena.wm.dit import ActionDiT

SMALL = dict(
    latent_height=4, latent_width=6, num_views=2, num_frames=5, hidden_size=32, depth=2, num_heads=2, action_dim=8
)


def _perturbed(model):
    torch.manual_seed(0)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def test_shapes_and_zero_init():
    m = ActionDiT(**SMALL)
    x = torch.randn(3, 5, 2, 4, 4, 6)
    out = m(x, torch.tensor([10, 500, 999]), torch.randn(3, 4, 8))
    assert out.shape == x.shape
    assert torch.count_nonzero(out) == 0  # adaLN-Zero + zero final layer: the untrained model predicts zeros
    with pytest.raises(ValueError, match=r"actions: expected \[3, 4, 8\]"):
        m(x, torch.tensor([1]), torch.randn(3, 4, 7))
    with pytest.raises(ValueError, match="latents: expected"):
        m(torch.randn(3, 5, 1, 4, 4, 6), torch.tensor([1]), torch.randn(3, 4, 8))


def test_save_and_load_pretrained(tmp_path):
    m = _perturbed(ActionDiT(**SMALL)).eval()
    m.save_pretrained(tmp_path / "dit")
    back = ActionDiT.from_pretrained(tmp_path / "dit").eval()
    assert back.config.hidden_size == 32
    x, a = torch.randn(1, 5, 2, 4, 4, 6), torch.randn(1, 4, 8)
    torch.testing.assert_close(m(x, torch.tensor([3]), a), back(x, torch.tensor([3]), a))


def test_action_conditioning_is_per_frame():
    """With spatial blocks only (depth 1), changing the action of frame k changes frame k's output and no other."""
    m = _perturbed(ActionDiT(**dict(SMALL, depth=1))).eval()
    x, a = torch.randn(1, 5, 2, 4, 4, 6), torch.randn(1, 4, 8)
    base = m(x, torch.tensor([100]), a)
    a2 = a.clone()
    a2[0, 2] += 1.0  # action 2 conditions frame 3
    diff = (m(x, torch.tensor([100]), a2) - base).abs().amax(dim=(0, 2, 3, 4, 5))
    assert diff[3] > 1e-4 and torch.all(diff[[0, 1, 2, 4]] == 0)
    # With a temporal block, the change reaches other frames too (the clip is modelled jointly).
    m2 = _perturbed(ActionDiT(**SMALL)).eval()
    d2 = (m2(x, torch.tensor([100]), a2) - m2(x, torch.tensor([100]), a)).abs().amax(dim=(0, 2, 3, 4, 5))
    assert (d2 > 1e-6).sum() > 1


def test_flop_count_is_positive_and_grows_with_frames():
    m = ActionDiT(**SMALL)
    assert m.flops_per_sample(5) > m.flops_per_sample(3) > 0


@pytest.mark.parametrize("views,action_dim", [(1, 7), (3, 16)])
def test_one_to_three_views_share_spatial_attention(views, action_dim):
    cfg = dict(SMALL, num_views=views, action_dim=action_dim)
    m = _perturbed(ActionDiT(**cfg)).eval()
    x = torch.randn(2, 5, views, 4, 4, 6)
    a = torch.randn(2, 4, action_dim)
    t = torch.tensor([300, 300])
    with torch.no_grad():
        out = m(x, t, a)
        assert out.shape == x.shape
        if views > 1:  # a change in view 0 reaches the last view (spatial attention spans all views of a frame)
            x2 = x.clone()
            x2[:, 2, 0] += 1.0
            out2 = m(x2, t, a)
            assert (out2[:, 2, -1] - out[:, 2, -1]).abs().max() > 1e-4


@pytest.mark.parametrize("name", ["simpler", "robotwin", "franka_real"])
def test_paper_presets_are_irasim_xl2(name):
    from echoarena.wm.presets import get_preset

    p = get_preset(name)
    h, w = p.latent_size
    with torch.device("meta"):  # the real size, without allocating 2.7 GB
        m = ActionDiT(latent_height=h, latent_width=w, num_views=p.num_views, action_dim=p.action_dim, **p.model)
    n = sum(x.numel() for x in m.parameters())
    assert 660e6 < n < 700e6, n  # IRASim-XL/2 ≈ 679M
    assert (m.config.hidden_size, m.config.depth, m.config.num_heads, m.config.patch_size) == (1152, 28, 16, 2)
    assert p.lr_finetune == 2.5e-5 and p.grad_clip == 0.1 and p.seed == 3407 and p.batch_size == 2


def test_concat_condition_hands_every_frame_the_clean_frame(tmp_path):
    """With spatial blocks only, frame k's output depends on frame 0 only through the channel concatenation."""
    x, a, t = torch.randn(1, 5, 2, 4, 4, 6), torch.randn(1, 4, 8), torch.tensor([100])
    x2 = x.clone()
    x2[:, 0] += 1.0  # change the conditioning frame only
    plain = _perturbed(ActionDiT(**dict(SMALL, depth=1))).eval()
    concat = _perturbed(ActionDiT(**dict(SMALL, depth=1, concat_condition=True))).eval()
    with torch.no_grad():
        d_plain = (plain(x2, t, a) - plain(x, t, a))[:, 1:].abs().max()
        d_concat = (concat(x2, t, a) - concat(x, t, a))[:, 1:].abs().max()
    assert d_plain == 0 and d_concat > 1e-4
    assert concat.patch.in_features == 2 * plain.patch.in_features
    assert concat.flops_per_sample() > plain.flops_per_sample()
    # A folder saved before the option existed loads as the IRASim conditioning it was trained with.
    plain.save_pretrained(tmp_path / "dit")
    cfg = tmp_path / "dit" / "config.json"
    import json

    d = json.loads(cfg.read_text())
    d.pop("concat_condition")
    cfg.write_text(json.dumps(d))
    assert ActionDiT.from_pretrained(tmp_path / "dit").config.concat_condition is False


def test_cond_level_is_a_conditioning_input_only_when_trained_for():
    """A DiT built with cond_noise_conditioning reads the conditioning latent's noise level; one without refuses a
    level rather than silently ignoring it, and level 0 (or none) is the same call as before."""
    x, a, t = torch.randn(2, 5, 2, 4, 4, 6), torch.randn(2, 4, 8), torch.tensor([100])
    m = _perturbed(ActionDiT(**dict(SMALL, cond_noise_conditioning=True))).eval()
    with torch.no_grad():
        none, zero = m(x, t, a), m(x, t, a, cond_level=torch.zeros(2))
        noisy = m(x, t, a, cond_level=torch.tensor([0.5, 0.0]))
    torch.testing.assert_close(none, zero)
    assert (noisy[0] - zero[0]).abs().max() > 1e-4  # the level changes the prediction of the row it is given for
    torch.testing.assert_close(noisy[1], zero[1])
    plain = ActionDiT(**SMALL)
    assert not hasattr(plain, "cond_level_embed")
    plain(x, t, a, cond_level=torch.zeros(2))  # zero is no information: accepted
    with pytest.raises(ValueError, match="not trained on noised conditioning frames"):
        plain(x, t, a, cond_level=torch.tensor([0.3, 0.3]))


def test_a_dit_grown_a_level_input_predicts_what_it_did():
    """Fine-tuning a model with --cond-noise adds the level embedding, zero at its output: nothing changes until it
    is trained."""
    plain = _perturbed(ActionDiT(**SMALL)).eval()
    grown = ActionDiT(**dict(SMALL, cond_noise_conditioning=True)).eval()
    missing, unexpected = grown.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("cond_level_embed.") for k in missing)
    x, a, t = torch.randn(2, 5, 2, 4, 4, 6), torch.randn(2, 4, 8), torch.tensor([100])
    with torch.no_grad():
        torch.testing.assert_close(grown(x, t, a, cond_level=torch.tensor([0.0, 0.7])), plain(x, t, a))


def test_the_anchor_reaches_every_frame_and_is_required_where_built():
    """With spatial blocks only, the anchor latent changes every frame's output (it sits in each token's channels); a
    DiT built with it refuses a call without it, and one without refuses an anchor rather than ignoring it."""
    x, a, t = torch.randn(2, 5, 2, 4, 4, 6), torch.randn(2, 4, 8), torch.tensor([100])
    anchor = torch.randn(2, 2, 4, 4, 6)
    m = _perturbed(ActionDiT(**dict(SMALL, depth=1, anchor_condition=True))).eval()
    with torch.no_grad():
        base = m(x, t, a, anchor=anchor)
        moved = m(x, t, a, anchor=anchor + torch.tensor([1.0, 0.0]).view(2, 1, 1, 1, 1))
    assert all((moved[0, f] - base[0, f]).abs().max() > 1e-4 for f in range(5))
    torch.testing.assert_close(moved[1], base[1])  # row 1's anchor did not change: neither did its output
    assert m.patch.in_features == 2 * ActionDiT(**SMALL).patch.in_features
    with pytest.raises(ValueError, match="anchor_condition=True and needs"):
        m(x, t, a)
    with pytest.raises(ValueError, match=r"anchor: expected \[2, 2, 4, 4, 6\]"):
        m(x, t, a, anchor=anchor[:, :1])
    with pytest.raises(ValueError, match="has no anchor input"):
        ActionDiT(**SMALL)(x, t, a, anchor=anchor)


def test_a_dit_grown_an_anchor_predicts_what_it_did_until_trained():
    """`grown(anchor_condition=True)` zero-pads the patch layer's new columns: the same prediction for any anchor,
    and the anchor starts to matter once those weights move."""
    plain = _perturbed(ActionDiT(**dict(SMALL, concat_condition=True))).eval()
    grown = plain.grown(anchor_condition=True, cond_noise_conditioning=True).eval()
    assert grown.config.anchor_condition and grown.config.concat_condition and grown.config.cond_noise_conditioning
    x, a, t = torch.randn(2, 5, 2, 4, 4, 6), torch.randn(2, 4, 8), torch.tensor([100])
    anchor = torch.randn(2, 2, 4, 4, 6)
    with torch.no_grad():
        torch.testing.assert_close(grown(x, t, a, anchor=anchor, cond_level=torch.zeros(2)), plain(x, t, a))
        grown.patch.weight[:, -1] += 0.5 * torch.randn(grown.patch.weight.shape[0])  # (a constant: LayerNorm)
        assert (grown(x, t, a, anchor=anchor) - plain(x, t, a)).abs().max() > 1e-4
    with pytest.raises(ValueError, match="only"):
        plain.grown(concat_condition=False)


def test_a_dit_grown_more_maps_keeps_every_input_in_its_place():
    """More map channels grown onto a DiT that reads end-effector maps and the reprojection (robot maps after the
    end-effector ones, both before the reprojection's columns): the grown model predicts what it did whatever the
    new maps hold, still follows the old maps and the warp as before, and the new maps matter once trained."""
    plain = _perturbed(ActionDiT(**dict(SMALL, map_channels=3, reproject_condition=True))).eval()
    grown = plain.grown(map_channels=3 + 5, anchor_condition=True).eval()
    assert grown.map_channels == 8 and grown.reprojects and grown.config.anchor_condition
    torch.manual_seed(1)
    x, a, t = torch.randn(2, 5, 2, 4, 4, 6), torch.randn(2, 4, 8), torch.tensor([100])
    old_maps, new_maps = torch.randn(2, 5, 2, 3, 4, 6), torch.randn(2, 5, 2, 5, 4, 6)
    grids = torch.rand(2, 5, 2, 4, 6, 2) * 2 - 1
    anchor = torch.randn(2, 2, 4, 4, 6)
    with torch.no_grad():
        ref = plain(x, t, a, maps=old_maps, reproject=grids)
        out = grown(x, t, a, anchor=anchor, maps=torch.cat([old_maps, new_maps], 3), reproject=grids)
        torch.testing.assert_close(out, ref)
        assert (plain(x, t, a, maps=old_maps, reproject=grids.flip(-1)) - ref).abs().max() > 1e-4  # the warp counts
        pp = grown.config.patch_size**2
        first_new = (4 * grown.input_groups + 3) * pp  # the first new map channel's columns
        grown.patch.weight[:, first_new : first_new + pp] += 0.5 * torch.randn(grown.patch.weight.shape[0], pp)
        out = grown(x, t, a, anchor=anchor, maps=torch.cat([old_maps, new_maps], 3), reproject=grids)
        assert (out - ref).abs().max() > 1e-4
    with pytest.raises(ValueError, match="map_channels can only grow"):
        plain.grown(map_channels=2)


@pytest.mark.parametrize("activation", ["gelu_tanh", "gelu"])
def test_inference_in_place_computes_what_training_does(activation):
    """With gradients off the blocks work in place (no new buffer per elementwise pass); the result must be the
    autograd path's, and the input latents must be left as they were."""
    m = _perturbed(ActionDiT(**dict(SMALL, depth=4), mlp_activation=activation))
    x = torch.randn(2, 5, 2, 4, 4, 6)
    t, a = torch.tensor([10, 700]), torch.randn(2, 4, 8)
    keep = x.clone()
    trained = m(x, t, a)
    assert trained.requires_grad
    with torch.no_grad():
        served = m(x, t, a)
    torch.testing.assert_close(served, trained.detach(), rtol=1e-5, atol=1e-6)
    assert torch.equal(x, keep)
    assert torch.count_nonzero(served) > 0  # a perturbed model predicts something: the comparison is not 0 == 0
