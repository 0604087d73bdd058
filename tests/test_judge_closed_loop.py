"""``benchmarks.judge_closed_loop``: judges scored on stored closed-loop episodes, per policy and as a ranking.

The aggregation on hand-made rows whose figures are known; then, on episodes written by ``echoarena judge-episodes``
with the shipped world model, every stored episode gets one row with MuJoCo's outcome and each judge's verdict.
"""

from __future__ import annotations

import pytest

from benchmarks.judge_closed_loop import agreement, agreement_with_twin, auc, judge_rows, judge_totals, summarise
from echoarena.data.lerobot_v3 import LeRobotV3Dataset
from echoarena.judge import FrameJudge, default_judge_path
from echoarena.judge.closed_loop_episodes import write_closed_loop_episodes


def _rows(policy: str, real: list[bool], judged: list[bool | None]) -> list[dict]:
    return [
        {"policy": policy, "task": "t", "seed": k, "success": s, "j": v}
        for k, (s, v) in enumerate(zip(real, judged, strict=True))
    ]


def test_rates_totals_and_ranking_of_a_judge_from_known_rows():
    rows = (
        _rows("a", [True, True, False, False], [True, True, None, False])  # real 0.5, judged 2/3 of 3 decided
        + _rows("b", [False, False, False, False], [True, None, None, None])  # real 0, judged 1/1 — a false success
        + _rows("c", [True, True, True, False], [True, True, False, False])  # real 0.75, judged 0.5 — one missed
    )
    s = {x["policy"]: x for x in summarise(rows, ["j"])}
    assert s["a"]["real"] == 0.5 and s["a"]["j"] == pytest.approx(2 / 3) and s["a"]["j:decided"] == 3
    assert s["b"]["real"] == 0 and s["b"]["j"] == 1 and s["b"]["j:decided"] == 1
    assert s["c"]["real"] == 0.75 and s["c"]["j"] == 0.5
    t = judge_totals(rows, ["j"])["j"]
    assert t["undecided"] == pytest.approx(4 / 12) and t["false_successes"] == 1 and t["missed_successes"] == 1
    assert t["accuracy_decided"] == pytest.approx(6 / 8) and t["auc"] is None  # no p column: no AUC
    # the AUC of p(success): successes above failures, ties half, over every episode and the learned alone
    for r, p in zip(rows, [0.9, 0.8, 0.1, 0.2, 0.3, 0.3, 0.5, 0.4, 0.7, 0.7, 0.6, 0.3], strict=True):
        r["j:p"] = p
    t = judge_totals(rows, ["j"], learned={"a", "b"})["j"]
    pos, neg = [0.9, 0.8, 0.7, 0.7, 0.6], [0.1, 0.2, 0.3, 0.3, 0.5, 0.4, 0.3]
    want = sum((a > b) + 0.5 * (a == b) for a in pos for b in neg) / (len(pos) * len(neg))
    assert t["auc"] == pytest.approx(want) and t["auc_learned"] == 1.0  # a's successes 0.9, 0.8 top all six others'
    assert auc([0.5, 0.5], [True, False]) == 0.5 and auc([0.1], [True]) is None
    a = agreement(list(s.values()), ["j"], learned={"a", "b"})
    assert a["all:j"]["policies"] == 3 and a["all:j"]["pearson"] < 0  # b, worst in truth, judged best
    assert a["all:j"]["mmrv"] > 0
    assert a["learned:j"] == {"pearson": None, "mmrv": None, "policies": 2}  # too few to rank


def test_twin_rates_come_from_the_runs_twin_rows_and_rank_each_column():
    """The headline's carried rows (in git): a policy's twin rate is its twin successes over its twin episodes of
    the tasks asked; each column's rates are then ranked against those."""
    import json
    from pathlib import Path

    from benchmarks.judge_closed_loop import agreement_with_twin, twin_rates

    run = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "headline-carry"
    rows = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines() if x.strip()]
    mine = [
        r["success"] for r in rows if r["env"] == "twin" and r["policy"] == "act-6000" and r["task"] == "pick_place_red"
    ]
    assert len(mine) == 50
    got = twin_rates(run, ["act-6000", "servo-expert"], {"pick_place_red"})
    assert got["act-6000"] == pytest.approx(sum(mine) / 50) and set(got) == {"act-6000", "servo-expert"}
    summary = [{"policy": p, "real": r, "j": r / 2} for p, r in (("a", 0.1), ("b", 0.5), ("c", 0.9))]
    vs = agreement_with_twin(summary, ["j"], {"a": 0.2, "b": 0.4, "c": 0.8})
    assert vs["real"]["pearson"] > 0.9 and vs["j"]["pearson"] == pytest.approx(vs["real"]["pearson"])
    assert vs["j"]["mmrv"] == 0 and agreement_with_twin(summary, ["j"], {"a": 0.2})["j"]["pearson"] is None
    assert "learned:real" not in vs  # no learned subset named: one group
    # a mixed pool: the learned checkpoints ranked alone too, where the judge gets them backwards
    summary += [{"policy": "d", "real": 0.3, "j": 0.9}]
    twin = {"a": 0.2, "b": 0.4, "c": 0.8, "d": 0.3}
    mixed = agreement_with_twin(summary, ["j"], twin, learned={"b", "c", "d"})
    assert mixed["learned:real"]["policies"] == 3 and mixed["j"]["policies"] == 4
    assert mixed["learned:j"]["pearson"] < 0 < mixed["j"]["pearson"]


def test_evaluation_tables_the_judges_from_the_benchmarks_json(tmp_path):
    """EVALUATION.md's section and "What bounds it" line read the benchmark's JSON: every judge's column, and the
    judges ranked by how well their rates follow the real ones."""
    import json

    from echoarena.evaluation_document import _judges_on_closed_loop, _judges_on_closed_loop_line

    real = {"a": [True, False, False, False], "b": [True, True, False, False], "c": [True, True, True, False]}
    rows = [
        {"policy": p, "task": "t", "seed": k, "success": ok, "good": ok, "blind": True, "good:p": 0.8 * ok + 0.1}
        | {"blind:p": 0.9}
        for p, outcomes in real.items()
        for k, ok in enumerate(outcomes)
    ]
    names = ["blind", "good"]
    summary = summarise(rows, names)
    twin = {"a": 0.3, "b": 0.5, "c": 0.6}
    record = {
        "command": "python -m benchmarks.judge_closed_loop --data d",
        "summary": summary,
        "totals": judge_totals(rows, names),
        "agreement": agreement(summary, names, learned={"a", "b", "c"}),
        "twin": twin,
        "vs_twin": agreement_with_twin(summary, names, twin),
    }
    f = tmp_path / "jcl.json"
    f.write_text(json.dumps(record))
    lines, totals = _judges_on_closed_loop(f)
    text = "\n".join(lines)
    assert "| c | 4 | 0.60 | 0.75 | 1.00 (4) · p̄ 0.90 | 0.75 (4) · p̄ 0.70 |" in text
    # a constant rate has no correlation; the good judge's p̄ keeps the twin's order
    assert "| `blind` | 0.00 | 6 | 0 | 0.50 | — / " in text
    assert "| `good` | 0.00 | 0 | 0 | 1.00 | 1.00 / 0.000 | 1.00 / 0.000 | 0.98 / 0.000 | 0.98 / 0.000 | — |" in text
    assert "What the actions did in MuJoCo on these closed-loop episodes, against the twin's rates" in text
    line = "\n".join(_judges_on_closed_loop_line(totals))
    assert line.index("`good` Pearson 1.00 / MMRV 0.000, 0 false successes") < line.index("`blind`")
    assert "closed-loop episodes of 3 policies" in line and "its p̄ against the twin 0.98 / 0.000" in line
    assert "What those actions did (MuJoCo) ranks against the twin at Pearson 0.98 / MMRV 0.000" in line
    assert _judges_on_closed_loop(tmp_path / "none.json")[1] is None


@pytest.mark.slow
def test_stored_closed_loop_episodes_get_one_row_each_with_the_real_outcome(tmp_path):
    out = tmp_path / "cl"
    write_closed_loop_episodes(out, ["servo:bias=0.03,servo=off"], ["pick_place_red"], 2, 930000, progress=False)
    judge = FrameJudge.from_pretrained(default_judge_path())
    rows = judge_rows([out], {"shipped": judge})
    ds = LeRobotV3Dataset(out)
    assert [(r["policy"], r["seed"], r["success"]) for r in rows] == [
        ("servo:bias=0.03,servo=off", 930000 + i, bool(ds.episode(i).extra["success"])) for i in range(2)
    ]
    for i, r in enumerate(rows):
        v = judge.judge([(ds.episode(i).images, "pick_place_red")])[0]
        assert r["shipped"] == (None if v["unsure"] else v["success"])
    with pytest.raises(ValueError, match="not a judge-episodes one"):
        judge_rows([_twin_dataset(tmp_path)], {"shipped": judge})
    # the dataset names the weights whose closed loop it holds, which the benchmark's record carries to EVALUATION.md
    from benchmarks.judge_closed_loop import episodes_weights
    from echoarena.provenance import weights_id
    from echoarena.wm.world_model import default_model_path

    assert episodes_weights([str(out)]) == {"world_model": weights_id(default_model_path())}
    assert episodes_weights([str(out), str(_twin_dataset(tmp_path / "b"))]) == {}  # one without a record: unknown


def _twin_dataset(tmp_path):
    """A twin dataset (no policy column): not what the benchmark reads."""
    from echoarena.twin.generate import GenerateConfig, generate

    d = tmp_path / "twin"
    generate(GenerateConfig(("pick_place_red",), 1, d, success_ratio=None, seed=5, workers=1))
    return d
