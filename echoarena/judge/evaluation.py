"""How far the judge agrees with ground truth — the twin's simulator state, or a dataset's recorded success — on
rendered frames and on world-model replays of held-out episodes, overall and per task."""

from __future__ import annotations

import numpy as np

from echoarena.judge.episodes import judge_world_model, load_episodes, replay_cache_dir, replay_through, with_commands
from echoarena.judge.inference import predict_stages

__all__ = ["agreement", "evaluate_judge"]


def agreement(verdicts: list[dict], truth: list[bool]) -> dict:
    """How the judge's verdicts compare with ground truth: accuracy of confident ones, coverage, confusions."""
    conf = [(v["success"], t) for v, t in zip(verdicts, truth, strict=True) if not v["unsure"]]
    n = len(truth)
    tp = sum(p and t for p, t in conf)
    tn = sum((not p) and (not t) for p, t in conf)
    fp = sum(p and not t for p, t in conf)
    fn = sum((not p) and t for p, t in conf)
    return {
        "episodes": n,
        "confident": len(conf),
        "coverage": len(conf) / n if n else None,
        "accuracy_confident": (tp + tn) / len(conf) if conf else None,
        "accuracy_all_forced": sum((v["p_success"] >= 0.5) == t for v, t in zip(verdicts, truth, strict=True)) / n
        if n
        else None,
        "true_positive": tp,
        "true_negative": tn,
        "false_positive": fp,
        "false_negative": fn,
    }


def _labelled(judge, datasets: list[str], cameras: tuple[str, ...]) -> tuple[list[dict], list[bool]]:
    """The held-out episodes (their ``cameras``) and each one's true success, refused by flag where the data has
    other views or tasks than the judge knows."""
    try:
        eps = load_episodes(datasets, cameras, tuple(judge.stages))
    except ValueError as err:
        raise ValueError(f"--data: {err}") from None
    unknown = sorted({e["task"] for e in eps} - set(judge.tasks))
    if unknown:
        raise ValueError(f"--data {datasets}: tasks {unknown} are not this judge's ({judge.tasks})")
    return eps, [bool(e["y"][-1]) for e in eps]


def _by_task(verdicts: list[dict], truth: list[bool], eps: list[dict]) -> dict:
    """``agreement`` over all episodes and for each task's."""
    per_task = {}
    for task in sorted({e["task"] for e in eps}):
        idx = [i for i, e in enumerate(eps) if e["task"] == task]
        per_task[task] = agreement([verdicts[i] for i in idx], [truth[i] for i in idx])
    return {"overall": agreement(verdicts, truth), "per_task": per_task}


def _weighted_nets(judge) -> list[tuple]:
    """The networks a judge's p(stage) is the weighted mean of: a trained judge's own, or an ensemble's members'
    (``JudgeEnsemble.weighted_members``: those of weight 0 are not read)."""
    members = getattr(judge, "members", None)
    if members is None:
        return [(judge.net, 1.0)]
    cams = {tuple(m.cameras) for m in members}
    if len(cams) > 1:
        raise ValueError(
            f"--judge {judge.path}: its members read different views ({sorted(cams)}); judge-eval scores members "
            "that read the same ones (score each member with its own judge-eval)"
        )
    return [(m.net, w) for w, m in judge.weighted_members]


def evaluate_judge(judge, datasets: list[str], world_models: list[str] | None = None) -> dict:
    """Agreement with ground truth on episodes the judge never saw, overall and per task — on the rendered frames,
    and (``world_models``) on each model's open-loop replay of the same episodes, the frames an arena shows the
    judge. ``judge``: a ``FrameJudge`` or a ``JudgeEnsemble`` (its members' probabilities mixed by its weights, its
    own threshold) or a ``GeometricJudge`` (no networks: it reads each whole episode, ``_evaluate_geometric``)."""
    from echoarena.judge.geometric import GeometricJudge

    if isinstance(judge, GeometricJudge):
        return _evaluate_geometric(judge, datasets, world_models)
    nets = _weighted_nets(judge)
    eps, truth = _labelled(judge, datasets, tuple(judge.cameras))

    def probabilities(source: str) -> np.ndarray:
        total = 0.0
        for net, w in nets:
            if net.reads_commands:
                with_commands(eps, net.config.command_steps)
            k = net.config.num_frames
            total = total + w * predict_stages(net, eps, k, source if source == "frames" else f"generated-{k}")
        return total

    def scored(source: str) -> dict:
        return _by_task([judge.verdict(p) for p in probabilities(source)], truth, eps)

    out = {"judge": judge.path, "data": datasets, **scored("frames")}
    models = {
        w: judge_world_model(w, tuple(judge.cameras)) for w in world_models or []
    }  # all refused before any replay runs
    for wm, model in models.items():
        for k in sorted({net.config.num_frames for net, _ in nets}):  # each clip length the judge's nets read
            replay_through(eps, model, k, cache=replay_cache_dir())
            for e in eps:
                e[f"generated-{k}"] = e.pop("generated")
        out.setdefault("generated", {})[wm] = scored("generated")
    return out


def _evaluate_geometric(judge, datasets: list[str], world_models: list[str] | None) -> dict:
    """A geometric judge's agreement, as the leaderboard hands it episodes: each one's frames of its view (the first
    observation and those it reads, ``geometric.read_positions``) and its commanded joints — as rendered, and
    (``world_models``) as each model replays the episode open loop from its recorded first frame."""
    from echoarena.judge.model import frame_positions

    cam = judge.cameras[0]
    models = {}
    for w in world_models or []:  # all refused before any replay runs
        models[w] = judge_world_model(w, cameras=None)
        if cam not in models[w].cameras:
            raise ValueError(f"--world-model {w}: renders {list(models[w].cameras)}; the judge reads {cam!r}")
    cams = tuple(next(iter(models.values())).cameras) if models else (cam,)
    if any(tuple(m.cameras) != cams for m in models.values()):
        raise ValueError(f"--world-model {world_models}: they render different views; score them one at a time")
    eps, truth = _labelled(judge, datasets, cams)
    v = cams.index(cam)

    def scored(views: list[list]) -> dict:
        commands = [e["action"][: max(1, len(e["frames"]) - 1)] for e in eps]
        verdicts = judge.judge([({cam: f}, e["task"], c) for f, e, c in zip(views, eps, commands, strict=True)])
        return _by_task(verdicts, truth, eps)

    out = {"judge": judge.path, "data": datasets, **scored([e["frames"][:, v] for e in eps])}
    k = judge.config.num_frames
    for w, model in models.items():
        replay_through(eps, model, k, cache=replay_cache_dir())
        views = []
        for e in eps:
            n = len(e["frames"])
            f: list = [None] * n
            f[0] = e["frames"][0, v]  # the recorded first frame the replay starts from
            for i, g in zip(np.unique(frame_positions(n, k)), e.pop("generated"), strict=True):
                f[int(i)] = g[v]
            views.append(f)
        out.setdefault("generated", {})[w] = scored(views)
    return out
