"""``echoarena rollout`` end to end: closed-loop episodes in the twin and in the shipped world model, written as
MCAP files that verify, a summary line each, and a rerun that resumes instead of repeating."""

from __future__ import annotations

import json

import pytest

from echoarena.cli import main
from storage import read_episode
from storage.episode_inspect import verify

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("env", ["twin", "wm"])
def test_rollout_writes_mcap_and_resumes(tmp_path, env, capsys):
    out = tmp_path / env
    args = [
        "rollout",
        "--policy",
        "servo-expert",
        "--task",
        "push_blue_target",
        "--env",
        env,
        "--episodes",
        "2",
        "--seed",
        "40",
        "--out",
        str(out),
    ] + (["--lerobot"] if env == "twin" else [])
    assert main(args) == 0
    lines = [json.loads(x) for x in (out / "summary.jsonl").read_text().splitlines()]
    assert [x["seed"] for x in lines] == [40, 41]
    for x in lines:
        assert x["failure"] is None and x["steps"] == 60
        path = out / x["mcap"]
        assert verify(path) == []
        ep = read_episode(path)
        assert ep.steps == 60 and ep.meta["policy"] == "servo-expert" and ep.meta["seed"] == str(x["seed"])
        if env == "twin":  # ground truth travels with the episode
            assert ep.result["success"] == json.dumps(x["success"]) and x["success"] in (True, False)
        else:
            assert x["success"] is None and ep.meta["env"].startswith("wm:joint")
    if env == "twin":
        from echoarena.data.lerobot_v3 import LeRobotV3Dataset

        assert len(LeRobotV3Dataset(out / "episodes")) == 2
    capsys.readouterr()
    assert main(args) == 0  # the same command again: nothing to run
    assert capsys.readouterr().out == ""
    assert len((out / "summary.jsonl").read_text().splitlines()) == 2
    if env == "wm":  # a second joint model into the same folder would take these episodes' file names: refused
        import shutil

        from echoarena.wm.world_model import default_model_path

        other = shutil.copytree(default_model_path(), tmp_path / "other-joint")
        assert main([*args, "--model", str(other)]) != 0
        err = capsys.readouterr().err
        assert "--out" in err and "another world model" in err and "fresh --out" in err and "Traceback" not in err
        assert len((out / "summary.jsonl").read_text().splitlines()) == 2 and len(list((out / "mcap").glob("*"))) == 2
