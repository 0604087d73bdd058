"""``benchmarks.view_swap``'s lockstep environment: the twin and the world model step the same actions, each view
comes from the one it is asked from, and the outcome is always the twin's.

The same recorded commands (a servo's twin episode, replayed) run three ways on the shipped world model: in the twin
alone, in the world model alone, and in lockstep with only the wrist view generated. The lockstep run's side view
must be the twin's frames, its wrist view the world model's (to the codec's ±LSB across batch shapes), and its
outcome the twin's; with no view generated it is the twin episode itself.
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.replay_split import ReplayPolicy
from echoarena.arena import EpisodeSpec, LockstepEnvironment, TwinEnvironment, WorldModelEnvironment, run_episodes
from echoarena.twin.env import TwinConfig
from echoarena.wm.world_model import WorldModel
from policies import registry

pytestmark = pytest.mark.slow


def test_lockstep_views_come_from_where_they_are_asked_and_the_outcome_is_the_twins():
    wm = WorldModel.from_pretrained()
    cfg = TwinConfig(image_size=tuple(wm.image_size), cameras=tuple(wm.cameras))
    spec = EpisodeSpec("push_blue_target", 5, "servo-expert")
    (twin,) = run_episodes(TwinEnvironment(cfg), [spec], lambda s: registry.make(s.policy, s.seed))
    commands, chunks = np.stack(twin.commands), twin.chunks

    def replay(env):
        (rec,) = run_episodes(
            env, [spec], lambda s: ReplayPolicy(commands, chunks, "panda", ("side", "wrist"), (96, 96))
        )
        assert rec.failure is None
        return rec

    alone = replay(WorldModelEnvironment(wm))
    mixed = replay(LockstepEnvironment(TwinEnvironment(cfg), WorldModelEnvironment(wm), ("wrist",)))
    plain = replay(LockstepEnvironment(TwinEnvironment(cfg), WorldModelEnvironment(wm), ()))
    assert mixed.outcome == twin.outcome and plain.outcome == twin.outcome
    for k in (0, 15, len(commands)):
        np.testing.assert_array_equal(mixed.frames["side"][k], twin.frames["side"][k])
        np.testing.assert_array_equal(plain.frames["wrist"][k], twin.frames["wrist"][k])
        d = np.abs(mixed.frames["wrist"][k].astype(int) - alone.frames["wrist"][k])
        assert d.max() <= 3 and (d > 0).mean() < 0.001
    assert np.abs(alone.frames["wrist"][-1].astype(int) - twin.frames["wrist"][-1]).mean() > 1  # they do differ


def test_lockstep_refuses_a_view_the_world_model_lacks():
    wm = WorldModelEnvironment(WorldModel.from_pretrained())
    with pytest.raises(ValueError, match="views"):
        LockstepEnvironment(TwinEnvironment(TwinConfig(image_size=wm.image_size)), wm, ("top",))


def test_summary_gives_each_conditions_real_rate_and_the_judges_rate_on_the_arena_episodes():
    from benchmarks.view_swap import summarise

    rows = [
        {"policy": "p", "task": "t", "seed": s, "condition": c, "success": s < k}
        | ({"judged": None if s == 3 else True} if c == "both" else {})
        for c, k in (("none", 3), ("wrist", 1), ("both", 2))
        for s in range(4)
    ]
    (s,) = summarise(rows)
    assert (s["none"], s["wrist"], s["both"], s["side"]) == (0.75, 0.25, 0.5, None)
    assert s["both_judged"] == 1.0 and s["both_decided"] == 3 and s["episodes"] == 4
