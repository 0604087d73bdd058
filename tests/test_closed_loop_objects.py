"""``benchmarks.closed_loop_objects``'s per-episode traces: where along an episode the task objects go, and whether a
"lost" object is still there with another colour (a cube the model repainted).

A real twin episode is read as it is (the objects stay, no foreign colour), then with its last side-view frame's blue
cube repainted green, as the world model was seen to do in closed loop: the ratio falls below EVALUATION.md's "gone"
and the green pixels show up as foreign.
"""

from __future__ import annotations

import dataclasses

import pytest

from benchmarks.closed_loop_objects import LOST_BELOW, TRACE_POINTS, side_traces
from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes
from echoarena.twin.colours import colour_mask
from policies import registry

pytestmark = pytest.mark.slow


def test_traces_follow_the_objects_and_count_a_repainted_cube_as_foreign():
    spec = EpisodeSpec("push_blue_target", 100000, "servo-expert")
    (rec,) = run_episodes(TwinEnvironment(), [spec], lambda s: registry.make(s.policy, s.seed))
    (d,) = side_traces([rec])
    assert (d["policy"], d["task"], d["seed"]) == ("servo-expert", "push_blue_target", 100000)
    assert len(d["trace"]) == TRACE_POINTS and d["trace"][0] == 1.0
    assert d["ratio"] == pytest.approx(d["trace"][-1], abs=1e-3) and d["ratio"] > LOST_BELOW
    assert d["foreign"] < 0.05  # the twin shows only the scene's own colours (a mask's stray pixel or two)

    frames = list(rec.frames["side"])
    last = frames[-1].copy()
    blue = colour_mask(last, "blue_cube")
    assert blue.sum() > 20
    last[blue] = (40, 200, 40)  # the blue cube, green
    repainted = dataclasses.replace(rec, frames={**rec.frames, "side": frames[:-1] + [last]})
    (g,) = side_traces([repainted])
    assert g["trace"][:-1] == d["trace"][:-1]
    assert g["ratio"] < LOST_BELOW < d["ratio"]
    assert g["foreign"] == pytest.approx(blue.sum() / g["first_pixels"], rel=0.2)
    assert g["foreign_colour"] == "green_cube"
