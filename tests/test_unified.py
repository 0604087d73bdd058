import numpy as np
import pytest

from echoarena import robots
from echoarena.kinematics import Kinematics
from echoarena.unified_vector import UNIFIED_DIM, from_unified, pad_views, to_unified


def test_single_arm_goes_to_right_channel_with_mask():
    emb = robots.get("panda")
    a = np.arange(8, dtype=float) / 10 - 1.0
    u, mask = to_unified(emb, a)
    assert u.shape == (UNIFIED_DIM,)
    np.testing.assert_allclose(u[:7], a[:7])
    assert u[10] == a[7]
    assert mask[:7].all() and mask[10] and not mask[7:10].any() and not mask[50:].any()
    np.testing.assert_allclose(from_unified(emb, u), a)


def test_dual_arm_fills_both_channels_and_poses():
    emb = robots.get("baxter")
    kin = Kinematics(emb)
    lo, hi = emb.action_bounds()
    a = np.random.default_rng(0).uniform(lo, hi, (4, emb.action_dim))
    u, mask = to_unified(emb, a, kin.fk_all(a))
    assert mask[50:57].all() and mask[60] and mask[80:89].all()
    np.testing.assert_allclose(u[:, 50:57], a[:, 8:15])
    np.testing.assert_allclose(from_unified(emb, u), a)
    with pytest.raises(ValueError, match="last dimension must be 16"):
        to_unified(emb, a[:, :8])


def test_missing_views_are_zero_padded_and_masked():
    img = np.full((8, 8, 3), 7, np.uint8)
    stack, mask = pad_views({"side": img}, ["side", "left_wrist", "right_wrist"], (8, 8, 3))
    assert mask.tolist() == [True, False, False]
    assert stack[0].min() == 7 and stack[1:].max() == 0
    with pytest.raises(ValueError, match=r"images\['side'\]"):
        pad_views({"side": img[:4]}, ["side"], (8, 8, 3))
