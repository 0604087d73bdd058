"""The leaderboard report on hand-made episode rows: tasks weighted equally whatever the judge left undecided, the
undecided bounded both ways, labels only on world-model episodes, and Pearson/MMRV recomputed from episodes.jsonl
without the project's metrics code."""

from __future__ import annotations

import json
import math
import sqlite3
import statistics
from pathlib import Path

import pytest

from echoarena.leaderboard import LeaderboardConfig, load_rows
from echoarena.leaderboard_report import LabelError, compute, effective_outcome, pooled, write_report
from storage import EpisodeIndex

POLICIES = ["servo-expert", "servo-steady", "servo-biased", "servo-lost"]
TASKS = ["pick_place_red", "push_blue_target"]


def _mmrv(real: list[float], proxy: list[float]) -> float:
    """SimplerEnv's mean maximum rank violation, written afresh: a mis-ordered pair costs its gap in real rates."""
    n = len(real)
    worst = [
        max(
            [abs(real[i] - real[j]) for j in range(n) if j != i and (proxy[i] > proxy[j]) != (real[i] > real[j])] or [0]
        )
        for i in range(n)
    ]
    return sum(worst) / n


def _pearson(a: list[float], b: list[float]) -> float:
    try:
        return statistics.correlation(a, b)
    except statistics.StatisticsError:  # a constant side
        return math.nan


def recompute_rank_metrics(out: Path, labels: dict[str, bool] | None = None) -> dict[str, dict]:
    """Per world model, Pearson and MMRV of the equal-task-weight rates straight from ``OUT/episodes.jsonl`` and
    ``OUT/config.json`` (the last line of an episode wins), undecided episodes left out / all fail / all succeed;
    None where fewer than three policies have a rate."""
    cfg = json.loads((out / "config.json").read_text())
    rows: dict[tuple, dict] = {}
    for line in (out / "episodes.jsonl").read_text().splitlines():
        r = json.loads(line)
        rows[(r["env"], r["policy"], r["task"], r["seed"])] = r
    labels = labels or {}

    def verdict(r: dict) -> bool | None:
        if r["env"] == "twin":
            return bool(r["success"])
        if r.get("episode_id") in labels:
            return labels[r["episode_id"]]
        return None if r.get("unsure") or r["success"] is None else bool(r["success"])

    def expected(r: dict) -> float | None:  # every episode: a label, 0 if a policy error cut it short, the judge's p
        if r["env"] == "twin":
            return float(r["success"])
        if r.get("episode_id") in labels:
            return float(labels[r["episode_id"]])
        if r.get("failure"):
            return 0.0
        if (r.get("judge") or {}).get("p_success") is not None:
            return r["judge"]["p_success"]
        return None if r["success"] is None else float(r["success"])

    def expected_rate(env: str, policy: str, forced: bool = False) -> float | None:
        per_task = []
        for t in cfg["tasks"]:
            v = [expected(r) for (e, p, tt, _), r in rows.items() if (e, p, tt) == (env, policy, t)]
            if not v or None in v:
                return None
            v = [float(x >= 0.5) for x in v] if forced else v
            per_task.append(sum(v) / len(v))
        return sum(per_task) / len(per_task)

    def rate(env: str, policy: str, fill: bool | None) -> float | None:
        per_task = []
        for t in cfg["tasks"]:
            v = [verdict(r) for (e, p, tt, _), r in rows.items() if (e, p, tt) == (env, policy, t)]
            v = [fill if x is None else x for x in v]
            v = [x for x in v if x is not None]
            if not v:
                return None
            per_task.append(sum(v) / len(v))
        return sum(per_task) / len(per_task)

    out_metrics: dict[str, dict] = {}
    for wm in [w["id"] for w in cfg["world_models"]]:
        res = {}
        for rule, fill in (("decided", None), ("undecided_fail", False), ("undecided_success", True)):
            pairs = [(rate("twin", p, None), rate(wm, p, fill)) for p in cfg["policies"]]
            pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
            if len(pairs) < 3:
                res[rule] = None
                continue
            real, proxy = [a for a, _ in pairs], [b for _, b in pairs]
            res[rule] = {"pearson": _pearson(real, proxy), "mmrv": _mmrv(real, proxy), "policies": len(pairs)}
        for key, forced in (("p_mean", False), ("p_forced", True)):
            pairs = [(rate("twin", p, None), expected_rate(wm, p, forced)) for p in cfg["policies"]]
            pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
            res[key] = None
            if len(pairs) >= 3:
                real, proxy = [a for a, _ in pairs], [b for _, b in pairs]
                res[key] = {"pearson": _pearson(real, proxy), "mmrv": _mmrv(real, proxy), "policies": len(pairs)}
        out_metrics[wm] = res
    return out_metrics


def assert_report_matches_episodes(out: Path, labels: dict[str, bool] | None = None) -> dict:
    """results.json's Pearson/MMRV (the headline, both bounds and the expected rate) equal those recomputed from
    episodes.jsonl."""
    res = json.loads((out / "results.json").read_text())
    for wm, ref in recompute_rank_metrics(out, labels).items():
        c = res["comparisons"][wm]
        for key in ("p_mean", "p_forced"):
            want = ref.pop(key)
            if want is None:
                assert c.get(key) is None, (wm, c.get(key))
                continue
            assert c[key]["policies"] == want["policies"], wm
            for k in ("pearson", "mmrv"):
                if math.isnan(want[k]):
                    assert c[key][k] is None or math.isnan(c[key][k]), (wm, key, k)
                else:
                    assert c[key][k] == pytest.approx(want[k], abs=1e-12), (wm, key, k)
        if ref["decided"] is None:
            assert c.get("pearson") is None, (wm, c)
            continue
        got = {"decided": c} | c["undecided_bounds"]
        for rule, r in ref.items():
            if r is None:
                assert rule not in c["undecided_bounds"], (wm, rule)
                continue
            for k in ("pearson", "mmrv"):
                if math.isnan(r[k]):
                    assert got[rule][k] is None or math.isnan(got[rule][k]), (wm, rule, k)
                else:
                    assert got[rule][k] == pytest.approx(r[k], abs=1e-12), (wm, rule, k)
    return res


def _rows() -> list[dict]:
    """Twin: each policy's skill differs by task. Arena: the judge abstains mostly on the harder task, unevenly."""
    twin_rate = {
        "servo-expert": (1.0, 5 / 6),
        "servo-steady": (5 / 6, 0.5),
        "servo-biased": (0.5, 1 / 6),
        "servo-lost": (1 / 6, 0.0),
    }
    rows, k = [], 0
    for p in POLICIES:
        for ti, t in enumerate(TASKS):
            for seed in range(6):
                k += 1
                ok = seed < round(6 * twin_rate[p][ti])
                rows.append({"env": "twin", "policy": p, "task": t, "seed": seed, "success": ok, "episode_id": f"t{k}"})
                # the arena gets the order right but abstains on 5 of 6 push_blue_target episodes of servo-expert
                unsure = p == "servo-expert" and ti == 1 and seed < 5
                arena_ok = None if unsure else ok
                # the judge's p(success): sure either way, 0.6 on the episodes it abstained on
                p_success = 0.6 if unsure else (0.9 if ok else 0.1)
                rows.append(
                    {
                        "env": "joint",
                        "policy": p,
                        "task": t,
                        "seed": seed,
                        "success": arena_ok,
                        "unsure": unsure,
                        "judge": {"success": arena_ok, "unsure": unsure, "p_success": p_success},
                        "episode_id": f"a{k}",
                    }
                )
    return rows


def _cfg(**kw) -> LeaderboardConfig:
    return LeaderboardConfig(
        **({"policies": POLICIES, "tasks": TASKS, "episodes": 6, "twin_episodes": 6, "bootstrap": 200} | kw)
    )


def test_pooled_rate_weighs_tasks_equally_and_bounds_the_undecided():
    cells = {"a": [True] * 6, "b": [False] + [None] * 5}
    p = pooled(cells, ["a", "b"])
    # decided only: (6/6 + 0/1) / 2, not the 6/7 the pooled count would give
    assert p["rate"] == pytest.approx(0.5) and p["n"] == 7 and p["undecided"] == 5 and p["successes"] == 6
    assert p["rate_undecided_fail"] == pytest.approx(0.5)
    assert p["rate_undecided_success"] == pytest.approx((1 + 5 / 6) / 2)
    assert p["lo"] < 0.5 < p["hi"]
    # a task with nothing decided leaves the rate undefined instead of letting the other task stand in for it
    q = pooled({"a": [True] * 6, "b": [None] * 3}, ["a", "b"])
    assert q["rate"] is None and q["rate_undecided_fail"] == pytest.approx(0.5) and q["rate_undecided_success"] == 1


def test_report_pools_tasks_equally_and_matches_an_independent_recomputation(tmp_path):
    rows = _rows()
    res = compute(_cfg(), rows, {})
    expert = res["rates"]["joint"]["servo-expert"]["all"]
    # decided: pick_place_red 6/6, push_blue_target 1/1 (its one decided episode is seed 5, a failure in the twin)
    assert expert["rate"] == pytest.approx((1 + 0) / 2) and expert["undecided"] == 5
    assert expert["rate_unweighted"] == pytest.approx(6 / 7)
    assert res["rates"]["twin"]["servo-expert"]["all"]["rate"] == pytest.approx((1 + 5 / 6) / 2)
    c = res["comparisons"]["joint"]
    assert (
        c["policies"] == 4
        and c["undecided"] == 5
        and set(c["undecided_bounds"]) == {"undecided_fail", "undecided_success"}
    )
    assert set(c["noise_floor"]) == {"pearson", "mmrv"} and c["noise_floor"]["pearson"]["median"] <= 1
    # all-success is the twin's order exactly here; all-fail is not
    assert c["undecided_bounds"]["undecided_success"]["mmrv"] == 0
    # the expected rate counts every episode: servo-expert's push task is (5 × 0.6 + 0.1) / 6, not its one decided
    # failure, so the expected rates keep the twin's order where the decided-only ones break it
    assert expert["p_mean"] == pytest.approx((0.9 + (5 * 0.6 + 0.1) / 6) / 2)
    assert c["mmrv"] > 0 and c["p_mean"]["mmrv"] == 0 and c["p_mean"]["policies"] == 4
    # forced verdicts count the five unsure push episodes (p 0.6) as successes: the twin's (1 + 5/6) / 2 exactly
    assert (
        c["p_forced"]["policies"] == 4 and c["p_forced"]["mmrv"] == 0 and "p(success) >= 0.5" in c["p_forced"]["rate"]
    )
    # the same numbers from the files alone
    out = tmp_path / "lb"
    out.mkdir()
    (out / "config.json").write_text(json.dumps(_cfg().to_dict()))
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    write_report(out, _cfg(), load_rows(out), {})
    assert_report_matches_episodes(out)
    md = (out / "report.md").read_text()
    assert "noise floor: Pearson / MMRV" in md and "The undecided episodes, bounded both ways" in md
    assert "The judge's expected rate: every episode, none left out" in md and "| joint | 4 | expected" in md
    assert "5 undecided: " in md and "Human labels used: 0" in md
    # report.html is report.md rendered as markdown: emphasis and code become tags, not literal asterisks/backticks,
    # every markdown table is an HTML table, and both plots sit inline.
    page = (out / "report.html").read_text()
    assert "**" in md and "`" in md  # the report uses both
    assert "**" not in page and "`" not in page and "<strong>" in page and "<code>" in page
    assert page.count("<table>") == sum(1 for ln in md.splitlines() if ln.startswith("|---"))
    assert page.count("data:image/png;base64,") == 2 and "<h2>" in page


def test_labels_apply_to_world_model_episodes_only(tmp_path):
    twin = {"env": "twin", "success": False, "episode_id": "t1"}
    with pytest.raises(LabelError, match=r"labels: episode t1 is a twin \(ground-truth\) episode"):
        effective_outcome(twin, [{"success": True, "created": 1}])
    assert effective_outcome(twin) == (False, "simulator")
    arena = {"env": "joint", "success": None, "unsure": True}
    assert effective_outcome(arena) == (None, "unsure")
    assert effective_outcome(arena, [{"success": 0, "created": 1}, {"success": 1, "created": 2}]) == (True, "human")
    with pytest.raises(LabelError):
        compute(_cfg(), _rows(), {"t1": [{"success": True, "created": 1}]})

    # through the store: a label on an undecided arena episode is used and counted; one on a twin episode (written
    # before the service refused them) changes nothing and is reported as ignored
    rows = _rows()
    out = tmp_path / "lb"
    out.mkdir()
    index = EpisodeIndex(out / "index.sqlite")
    for r in rows:
        r["episode_id"] = index.add_episode(
            owner="leaderboard", policy=r["policy"], task=r["task"], seed=r["seed"], env=r["env"], status="finished"
        )
    (out / "config.json").write_text(json.dumps(_cfg().to_dict()))
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    before = write_report(out, _cfg(), load_rows(out), {}, index=index)
    undecided = next(r for r in rows if r.get("unsure"))
    index.add_label(undecided["episode_id"], "annotator", True)
    twin_row = next(r for r in rows if r["env"] == "twin" and not r["success"])
    with pytest.raises(ValueError, match="twin episode.*ground truth"):
        index.add_label(twin_row["episode_id"], "annotator", True)
    with sqlite3.connect(out / "index.sqlite") as conn:  # a label a store took before that was refused
        conn.execute(
            "INSERT INTO labels (episode_id, annotator, success, stage, note, created) VALUES (?, ?, ?, ?, ?, ?)",
            (twin_row["episode_id"], "annotator", 1, None, "", 0.0),
        )
    res = write_report(out, _cfg(), load_rows(out), {}, index=index)
    assert res["human_labels"] == 1 and res["twin_labels_ignored"] == 1
    assert res["comparisons"]["joint"]["decided_by"]["human"] == 1 and res["comparisons"]["joint"]["undecided"] == 4
    assert res["rates"]["twin"] == before["rates"]["twin"]  # ground truth untouched
    assert_report_matches_episodes(out, labels={undecided["episode_id"]: True})
    assert "Human labels used: 1" in (out / "report.md").read_text()


def test_measured_rates_replace_the_twin_as_ground_truth(tmp_path):
    """A lab's real-robot success counts (a CSV) are the ground truth: the report ranks the arena against them, with
    the real trial counts, and says where they came from; a file that misses a policy × task or holds impossible
    counts is refused by line, and the twin is not run beside it."""
    from echoarena.leaderboard import LeaderboardConfig

    rows = _rows()
    twin = [r for r in rows if r["env"] == "twin"]
    arena = [r for r in rows if r["env"] != "twin"]
    counts = {}
    for r in twin:  # the twin's outcomes, as if measured on a robot with twice the trials
        c = counts.setdefault((r["policy"], r["task"]), [0, 0])
        c[0] += 2 * int(r["success"])
        c[1] += 2
    csv_path = tmp_path / "real.csv"
    csv_path.write_text(
        "policy,task,successes,trials\n" + "".join(f"{p},{t},{k},{n}\n" for (p, t), (k, n) in counts.items())
    )
    cfg = _cfg(twin_episodes=0, ground_truth=str(csv_path))
    res = compute(cfg, arena, {})
    ref = compute(_cfg(), rows, {})
    assert res["ground_truth"] == {"env": "real", "source": str(csv_path)}
    for p in POLICIES:
        assert res["rates"]["real"][p]["all"]["rate"] == pytest.approx(ref["rates"]["twin"][p]["all"]["rate"])
        assert res["rates"]["real"][p]["all"]["n"] == 2 * ref["rates"]["twin"][p]["all"]["n"]
    c, c_ref = res["comparisons"]["joint"], ref["comparisons"]["joint"]
    assert c["pearson"] == pytest.approx(c_ref["pearson"]) and c["mmrv"] == pytest.approx(c_ref["mmrv"])
    assert c["twin_trials"] == 2 * c_ref["twin_trials"] and c["paired_episodes"] == 0
    out = tmp_path / "lb"
    out.mkdir()
    write_report(out, cfg, arena, {})
    md = (out / "report.md").read_text()
    assert f"ground truth: measured rates from `{csv_path}` (column `real`)" in md and "| policy | real | joint |" in md
    # refused: the twin beside it, a missing cell, impossible counts, a policy the leaderboard does not have
    with pytest.raises(ValueError, match="twin_episodes: the ground truth comes from"):
        _cfg(ground_truth=str(csv_path))
    lines = csv_path.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(ValueError, match=r"no measured rate for servo-lost/push_blue_target"):
        _cfg(twin_episodes=0, ground_truth=str(bad))
    bad.write_text(lines[0] + "\n" + lines[1].rsplit(",", 2)[0] + ",13,12\n" + "\n".join(lines[2:]) + "\n")
    with pytest.raises(ValueError, match=r"line 2: 13 successes of 12 trials"):
        _cfg(twin_episodes=0, ground_truth=str(bad))
    bad.write_text(lines[0] + "\nservo-nobody,pick_place_red,1,2\n")
    with pytest.raises(ValueError, match=r"line 2: policy 'servo-nobody' is not in the leaderboard's policies"):
        _cfg(twin_episodes=0, ground_truth=str(bad))
    # in a config file, the path is relative to the file
    toml = tmp_path / "lab.toml"
    toml.write_text(
        f"policies = {json.dumps(POLICIES)}\ntasks = {json.dumps(TASKS)}\n"
        'twin_episodes = 0\nground_truth = "real.csv"\n'
    )
    assert LeaderboardConfig.from_file(toml).ground_truth == str(tmp_path / "real.csv")


def test_learned_checkpoints_get_their_own_rank_line(tmp_path):
    """A pool of scripted servos and learned checkpoints: the comparison is also computed on the learned ones alone
    (the servos' wide spread can carry a Pearson that the checkpoints a lab ranks do not earn), and shown as its own
    row; the figures are those of a leaderboard of the learned policies only."""
    learned = ["act-6000", "act-8000", "act-cool-4000"]
    pols = ["servo-expert", "servo-lost", *learned]
    twin_rate = {"servo-expert": 1.0, "servo-lost": 0.0, "act-6000": 0.5, "act-8000": 2 / 3, "act-cool-4000": 5 / 6}
    arena_rate = {"servo-expert": 1.0, "servo-lost": 0.0, "act-6000": 5 / 6, "act-8000": 0.5, "act-cool-4000": 2 / 3}
    rows = []
    for p in pols:
        for seed in range(6):
            for env, r in (("twin", twin_rate), ("joint", arena_rate)):
                rows.append(
                    {
                        "env": env,
                        "policy": p,
                        "task": TASKS[0],
                        "seed": seed,
                        "success": seed < round(6 * r[p]),
                        "unsure": False,
                        "episode_id": f"{env}-{p}-{seed}",
                    }
                )
    res = compute(_cfg(policies=pols, tasks=TASKS[:1]), rows, {})
    c = res["comparisons"]["joint"]
    only = compute(_cfg(policies=learned, tasks=TASKS[:1]), [r for r in rows if r["policy"] in learned], {})
    ref = only["comparisons"]["joint"]
    lo = c["learned"]
    assert lo["names"] == learned and lo["policies"] == 3 and lo["arena_trials"] == 18
    assert lo["pearson"] == pytest.approx(ref["pearson"]) and lo["mmrv"] == pytest.approx(ref["mmrv"])
    assert lo["pearson"] < 0 < c["pearson"]  # the learned order is reversed; the servos' spread hides it
    assert "learned" not in ref  # a pool of learned checkpoints alone has no second line
    from echoarena.leaderboard_report import rank_rows

    lines = rank_rows(res["comparisons"], ["joint"])
    assert len(lines) == 2 and lines[1].startswith("| joint, learned only | 3 | 18 / 18 |")
