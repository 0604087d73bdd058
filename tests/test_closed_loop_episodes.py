"""``echoarena judge-episodes``: closed-loop arena episodes, labelled by the twin in lockstep, as judge training data.

On the shipped world model: an episode of a servo acting on generated frames is written with every generated frame,
its commands and the twin's latched stages; the judge's loader reads it as a labelled twin-task episode; the frames
are the world model's (not the twin's); and a second run over the same policies and seeds adds nothing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from echoarena.data.lerobot_v3 import LeRobotV3Dataset
from echoarena.judge.closed_loop_episodes import closed_loop_origin, write_closed_loop_episodes
from echoarena.judge.episodes import load_episodes
from echoarena.twin.env import TwinConfig, first_frames

pytestmark = pytest.mark.slow


def test_closed_loop_episodes_are_written_labelled_by_the_twin_and_resume(tmp_path):
    out = tmp_path / "cl"
    r = write_closed_loop_episodes(out, ["servo-expert"], ["push_blue_target"], 2, 910000, progress=False)
    assert r["written"] == 2
    ds = LeRobotV3Dataset(out)
    e = ds.episode(0)
    assert e.extra["twin_task"] == "push_blue_target" and e.extra["policy"] == "servo-expert"
    stages = json.loads(e.extra["stages"])
    assert set(stages) == {"reach_source", "grasp", "reach_destination", "complete"}
    assert bool(e.extra["success"]) == bool(stages["complete"])
    side = ds.video(0, "side")
    assert len(side) == e.length and len(ds.arrays(0)["action"]) == e.length
    # the first frame is the twin's render of the scene (the arena starts there); later ones are generated
    first = first_frames("push_blue_target", 910000, TwinConfig(image_size=side.shape[1:3]))["side"]
    assert np.abs(side[0].astype(int) - first).mean() < 3  # the dataset's video codec, no more
    eps = load_episodes([str(out)], ("side", "wrist"))
    assert len(eps) == 2 and eps[0]["task"] == "push_blue_target" and eps[0]["y"].shape == (4,)
    again = write_closed_loop_episodes(out, ["servo-expert"], ["push_blue_target"], 2, 910000, progress=False)
    assert again["written"] == 0 and len(LeRobotV3Dataset(out)) == 2
    # how it was made, once per distinct call, in the words a judge's card uses for its training data
    said = closed_loop_origin(out)
    assert said.count("echoarena judge-episodes --policies servo-expert --episodes 2 --seed 910000") == 1, said
    assert "labelled by MuJoCo in lockstep" in said and closed_loop_origin(tmp_path) is None
    with pytest.raises(ValueError, match="--task: unknown"):
        write_closed_loop_episodes(out, ["servo-expert"], ["fold_towel"], 1, 910000, progress=False)
