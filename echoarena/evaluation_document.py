"""``echoarena evaluation``: EVALUATION.md from the headline leaderboard run — the number that decides whether anyone
should trust EchoArena, with the evidence where it falls short.

Everything is read from files the project's commands wrote: the leaderboard's ``results.json`` and
``episodes.jsonl`` (``make headline``), each world model's ``fidelity.json`` (``echoarena fidelity``) and the
judge's ``judge_eval.json`` (``echoarena judge-eval``), and how much each policy's commands depend on its frames
(``benchmarks/results/frame-dependence.json``, ``python -m benchmarks.frame_dependence``), and what the learned
checkpoints do when the twin's own frames reach them through the arena's codec (``benchmarks/results/
codec-twin-learned.json``, ``python -m benchmarks.codec_twin``), and what the arena makes of the twin's own actions
replayed through it (``benchmarks/results/replay-split.json``, ``python -m benchmarks.replay_split``). Nothing is
typed in by hand; rerun to refresh. What only the run's MCAP files show (fine detail, the frames strip) is kept beside
the document in ``EVALUATION-mcap.json``, so the document can be rewritten from the run's rows on a machine without
the files (``_mcap_evidence``).
"""

from __future__ import annotations

import json
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np

from echoarena.leaderboard import LeaderboardConfig, load_rows, rerecorded_rows
from echoarena.leaderboard_report import (
    BOUNDS_HEADER,
    EXPECTED_HEADER,
    EXPECTED_NOTE,
    INTERVALS_NOTE,
    RANK_HEADER,
    _is_learned,
    bounds_rows,
    expected_rows,
    floor_cell,
    fmt,
    rank_rows,
)

__all__ = ["write_evaluation", "judge_policy_table"]

TARGETS = {"pearson": 0.9, "mmrv": 0.05, "undecided": 0.10}  # issue "The headline, again": judge-undecided ≤ 10%
FRAME_DEPENDENCE = Path(__file__).resolve().parent.parent / "benchmarks" / "results" / "frame-dependence.json"
# the learned checkpoints only: the scripted servos find the objects by colour masks that survive a blur
CODEC_TWIN = FRAME_DEPENDENCE.with_name("codec-twin-learned.json")
REPLAY_SPLIT = FRAME_DEPENDENCE.with_name("replay-split.json")
VIEW_SWAP = FRAME_DEPENDENCE.with_name("view-swap.json")
VIEW_SWAP_JUDGED = FRAME_DEPENDENCE.with_name("view-swap-judged.json")
JUDGE_CLOSED_LOOP = FRAME_DEPENDENCE.with_name("judge-closed-loop.json")
JUDGE_ON_TWIN = FRAME_DEPENDENCE.with_name("judge-on-twin.json")
JUDGE_ON_ARENA = FRAME_DEPENDENCE.with_name("judge-on-arena-joint.json")
VIEW_CONDITIONS = {"both": "both generated", "side": "side generated only", "wrist": "wrist generated only"}


def _shown(path: str) -> str:
    """A path as the report prints it: relative to where it is written from when inside it, so the committed report
    names the repository's files rather than one checkout's absolute paths."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return path


def _local_models(cfg: LeaderboardConfig) -> dict[str, Path]:
    """Arena id → the folder of each world model run in process (served ones have no folder here)."""
    from echoarena.wm.world_model import default_model_path

    return {w.id: Path(w.path) if w.path else default_model_path() for w in cfg.world_models if not w.url}


def _fidelity(cfg: LeaderboardConfig) -> dict[str, dict]:
    out = {}
    for wid, root in _local_models(cfg).items():
        for f in (root / "fidelity.json", root / "model" / "fidelity.json", root.parent / "fidelity.json"):
            if f.is_file():
                out[wid] = {"file": str(f), **json.loads(f.read_text())["summary"]}
                break
    return out


def _generated_agreement(jq: dict, cfg: LeaderboardConfig) -> dict[str, dict]:
    """Arena id → the judge's overall agreement with the twin on that world model's open-loop replays of held-out
    twin episodes (``echoarena judge-eval --world-model``): how right it is on generated frames where truth exists."""
    gen = {str(Path(k).resolve()): v for k, v in (jq.get("generated") or {}).items()}
    out = {}
    for wid, root in _local_models(cfg).items():
        ev = gen.get(str(root.resolve())) or gen.get(str((root / "model").resolve()))
        if ev:
            out[wid] = ev["overall"]
    return out


def _judge_quality_of_run(res: dict) -> dict:
    """The agreement of the judge that gave the run's verdicts. Its folder's report when that folder still holds the
    same weights (a later ``judge-eval`` of them, say on world models the run added, as ``make headline`` does after
    its leaderboard); otherwise what the run recorded when it wrote its report."""
    from echoarena.leaderboard import model_digest
    from echoarena.leaderboard_report import judge_quality

    jid = (res.get("model_ids") or {}).get("judge", "")
    folder, _, sha = jid.rpartition(" sha256:")
    if sha and Path(folder).is_dir() and model_digest(Path(folder)) == sha:
        return judge_quality(folder) or res.get("judge_quality") or {}
    return res.get("judge_quality") or {}


def _judge_on_generated(agreement: dict[str, dict]) -> list[str]:
    lines = [
        f"| {e} | {o['episodes']} | {fmt(o['coverage'])} | {fmt(o['accuracy_confident'])} | "
        f"{fmt(o['accuracy_all_forced'])} | {o['false_positive']} | {o['false_negative']} |"
        for e, o in agreement.items()
    ]
    if not lines:
        return [
            "The judge has not been scored on world-model frames yet: `echoarena judge-eval --judge JUDGE --data "
            "HELD_OUT --world-model MODEL … --card` replays the held-out episodes through each model.",
            "",
        ]
    return [
        "On the same held-out episodes replayed open loop through each world model (the twin's outcome as truth; "
        "`echoarena judge-eval --world-model`):",
        "",
        "| world model | episodes | confident share | accuracy when confident | accuracy if forced | false successes "
        "| missed successes |",
        "|---|---|---|---|---|---|---|",
        *lines,
        "",
    ]


def _what_bounds_it(
    comparisons: dict,
    wms: list[str],
    ratios: dict,
    agreement: dict[str, dict],
    fid: dict[str, dict],
    detail: dict[str, dict[str, list[float]]] | None = None,
) -> list[str]:
    """Each arena's shortfall read off the evidence sections below, in numbers: whether its objects survive closed
    loop, how right the judge is on its frames, and how much it left undecided."""

    def gone(env: str, cam: str = "side") -> dict[str, np.ndarray]:
        """task → whether each of that task's episodes lost its objects from ``cam``'s last frame."""
        return {t: np.array(x) < 0.25 for (e, c, t), x in ratios.items() if (e, c) == (env, cam)}

    def lost(env: str, cam: str = "side") -> float | None:
        v = np.concatenate(list(gone(env, cam).values()) or [np.zeros(0, bool)])
        return float(v.mean()) if len(v) else None

    def most(env: str) -> str:
        """Where most of an arena's lost episodes are, when one task holds more than half of them."""
        per = gone(env)
        total = sum(int(v.sum()) for v in per.values())
        if len(per) < 2 or not total:
            return ""
        t, v = max(per.items(), key=lambda kv: int(kv[1].sum()))
        return f", {int(v.sum())} of those {total} among the {len(v)} of `{t}`" if 2 * int(v.sum()) > total else ""

    L = ["", "## What bounds it", ""]
    twin_lost = lost("twin")
    for e in wms:
        c = comparisons.get(e, {})
        if c.get("pearson") is None:
            continue
        parts = []
        if lost(e) is not None:
            parts.append(
                f"the task's objects are gone (under a quarter of their first-frame pixels) from the last side-view "
                f"frame of {fmt(100 * lost(e), 0)}% of its closed-loop episodes (the twin, same scenes: "
                f"{fmt(100 * twin_lost, 0) if twin_lost is not None else '—'}%){most(e)}"
            )
        if e in fid and fid[e].get("objects_model_rollout") is not None:
            m, r = fid[e]["objects_model_rollout"], fid[e].get("objects_repeat_rollout")
            how = "less well than" if r is not None and m < r else "at least as well as"
            parts.append(
                f"open loop it keeps them {how} repeating the first frame does (object IoU over a 3-round rollout "
                f"{fmt(m)} vs {fmt(r)})"
            )
        d = (detail or {}).get(e, {})
        if d.get("last") and d.get("codec"):
            last, step1, codec = (float(np.median(d[k])) for k in ("last", "step1", "codec"))
            where = "to its codec, not over the rounds" if last >= 0.75 * codec else "over the rounds, beyond its codec"
            parts.append(
                f"its pictures lose their fine detail {where} (last frame {fmt(last, 2)}, first step {fmt(step1, 2)}, "
                f"the codec's round trip {fmt(codec, 2)} of the first observation's)"
            )
        if e in agreement:
            a = agreement[e]
            parts.append(
                f"on its open-loop replays of held-out twin episodes the judge is confident on "
                f"{fmt(a['coverage'])} and right on {fmt(a['accuracy_confident'])} of those"
            )
        decided = c.get("arena_trials", 0)
        parts.append(
            f"it left {c.get('undecided', 0)} of {decided + c.get('undecided', 0)} episodes undecided, and on the "
            f"rest its verdict equals the twin's on {fmt(c.get('paired_episode_agreement'))} of the same scenes"
        )
        L.append(f"- `{e}` (Pearson {fmt(c['pearson'])}, MMRV {fmt(c.get('mmrv'), 3)}): " + "; ".join(parts) + ".")
    faded = [e for e in wms if (lost(e) or 0) >= 0.5]
    if faded:
        L += [
            "",
            f"In {', '.join(f'`{e}`' for e in faded)} the policies, which find the objects by colour, act on frames "
            "where the objects have faded, and the judge reads an outcome that the video no longer shows; the "
            "arena's rates then follow how the arm moves rather than what happened to the objects. What would move "
            "it is a world model that keeps the objects in closed loop (its object IoU near the VAE's ceiling); "
            "until then a better judge has nothing to read.",
        ]
    return L


def _episode_confusion(rows: list[dict], env: str) -> dict:
    """Arena verdict vs twin outcome on the same (policy, task, seed), per task: where the arena is wrong, and how."""
    twin = {(r["policy"], r["task"], r["seed"]): bool(r["success"]) for r in rows if r["env"] == "twin"}
    per = defaultdict(lambda: {"both": 0, "neither": 0, "arena_only": 0, "twin_only": 0, "unsure": 0, "failed": 0})
    for r in rows:
        if r["env"] != env:
            continue
        k = (r["policy"], r["task"], r["seed"])
        if k not in twin:
            continue
        c = per[r["task"]]
        if r.get("failure"):
            c["failed"] += 1
        if r.get("unsure") or r["success"] is None:
            c["unsure"] += 1
            continue
        a, t = bool(r["success"]), twin[k]
        c["both" if a and t else "neither" if not a and not t else "arena_only" if a else "twin_only"] += 1
    return dict(per)


def _object_pixels(row: dict, run: Path) -> tuple[dict[str, list[int]], bool]:
    """A row's task-object pixels in each view's first and last frame; for rows written before the leaderboard
    stored them, counted on its MCAP file's (JPEG) frames. Returns (counts, from_mcap)."""
    if "object_pixels" in row:
        return row["object_pixels"], False
    path = run / row["mcap"] if row.get("mcap") else None
    if path is None or not path.is_file():
        return {}, False
    from echoarena.twin.tasks import get_task
    from echoarena.wm.metrics_image import first_last_object_pixels
    from storage.recover import decode_image, read_episode

    content = read_episode(path)
    views = {}
    for cam in content.cameras:
        first = content.initial_frames.get(cam)
        last = next((f for f in reversed(content.frames.get(cam, [])) if f is not None), None)
        if first is not None and last is not None:
            views[cam] = (decode_image(first), decode_image(last))
    return first_last_object_pixels(views, get_task(row["task"]).objects), True


MIN_OBJECT_PIXELS = 8


def _object_ratios(rows: list[dict], run: Path) -> tuple[dict[tuple[str, str, str], list[float]], int]:
    """(env, camera, task) → each episode's task-object pixels in its last frame over its first, and how many
    episodes were counted on MCAP frames. The twin's episodes are those of the arenas' scenes (same policy, task,
    seed)."""
    per: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    from_mcap = 0
    arena = {(r["policy"], r["task"], r["seed"]) for r in rows if r["env"] != "twin"}
    for r in rows:
        if r["env"] == "twin" and arena and (r["policy"], r["task"], r["seed"]) not in arena:
            continue
        counts, read = _object_pixels(r, run)
        from_mcap += read
        for cam, (first, last) in counts.items():
            if first >= MIN_OBJECT_PIXELS:
                per[r["env"], cam, r["task"]].append(last / first)
    return per, from_mcap


def _object_visibility(per: dict[tuple[str, str, str], list[float]], from_mcap: int, envs: list[str]) -> list[str]:
    """Closed-loop evidence of the commonest world-model failure: do the task's objects survive to the last frame?
    Over all tasks, then how many episodes lost them in each task: where an arena loses them is one task's scenes
    more often than all of them evenly (the twin's push scenes, README "The lever, measured on the headline")."""
    if not per:
        return []
    cams = sorted({c for _, c, _ in per})
    tasks = sorted({t for _, _, t in per})

    def pooled(e: str, c: str) -> np.ndarray:
        return np.array([x for t in tasks for x in per.get((e, c, t), [])])

    L = [
        "",
        "### Do the task's objects stay in the picture? (closed-loop episodes)",
        "",
        "Pixels of the task's coloured objects (the reference policies' colour masks; the white plate is left out, "
        f"its mask takes in the arm) in each episode's last frame over its first (episodes with ≥ {MIN_OBJECT_PIXELS} "
        "such pixels at the start). In the twin (the same scenes as the arenas' episodes) objects move, stack or "
        "hide in the gripper, so its ratio is the reference; an arena far below it has lost them, and neither a "
        "policy nor the judge can see them."
        + (f" ({from_mcap} episodes counted on their MCAP files' JPEG frames.)" if from_mcap else ""),
        "",
        "| env | " + " | ".join(f"{c}: median last/first | {c}: share < 0.25 | {c}: n" for c in cams) + " |",
        "|---|" + "---|---|---|" * len(cams),
    ]
    for e in envs:
        cells = []
        for c in cams:
            v = pooled(e, c)
            cells += (
                [fmt(float(np.median(v)), 2), fmt(float((v < 0.25).mean()), 2), str(len(v))] if len(v) else ["—"] * 3
            )
        L.append(f"| {e} | " + " | ".join(cells) + " |")
    if len(tasks) > 1:
        L += [
            "",
            "#### By task: episodes whose objects are gone (share < 0.25) of those counted",
            "",
            "| env | view | " + " | ".join(tasks) + " |",
            "|---|---|" + "---|" * len(tasks),
        ]
        for e in envs:
            for c in cams:
                cells = []
                for t in tasks:
                    v = np.array(per.get((e, c, t), []))
                    cells.append(f"{int((v < 0.25).sum())} of {len(v)}" if len(v) else "—")
                L.append(f"| {e} | {c} | " + " | ".join(cells) + " |")
    return L


def _detail(img: np.ndarray) -> float:
    """Mean squared Laplacian of the grey image: the fine detail (edges, the table's texture, the cubes' outlines)
    that a blurred frame has lost."""
    g = img.astype(np.float32).mean(axis=2)
    lap = 4 * g[1:-1, 1:-1] - g[:-2, 1:-1] - g[2:, 1:-1] - g[1:-1, :-2] - g[1:-1, 2:]
    return float((lap**2).mean())


def _detail_ratios(
    rows: list[dict], run: Path, codecs: dict[str, object], cam: str = "side", codec_sample: int = 64
) -> dict[str, dict[str, list[float]]]:
    """Per env: fine detail over the episode's first observation's, read from its MCAP file — in its first logged
    step, in its last frame and (for an arena with a codec here, on up to ``codec_sample`` episodes) in the codec's
    round trip of that observation. The twin's ratios are the reference (its frames stay sharp whatever the arm does);
    the codec's is the most an arena can keep; last against first step is what the rounds lose on top."""
    from storage.recover import decode_image, read_episode

    out: dict[str, dict[str, list[float]]] = defaultdict(lambda: {"codec": [], "step1": [], "last": []})
    for r in rows:
        path = run / r["mcap"] if r.get("mcap") else None
        if path is None or not path.is_file():
            continue
        c = read_episode(path)
        first = c.initial_frames.get(cam)
        logged = [f for f in c.frames.get(cam, []) if f is not None]
        if first is None or not logged:
            continue
        img = decode_image(first)
        d0, d = _detail(img), out[r["env"]]
        if d0 <= 0:
            continue
        d["step1"].append(_detail(decode_image(logged[0])) / d0)
        d["last"].append(_detail(decode_image(logged[-1])) / d0)
        codec = codecs.get(r["env"])
        if codec is not None and len(d["codec"]) < codec_sample:
            d["codec"].append(_detail(codec.decode(codec.encode(np.array(img)[None]))[0]) / d0)
    return out


def _codecs(cfg: LeaderboardConfig) -> dict[str, object]:
    """Each local arena's frame codec (the VAE its world model draws through)."""
    from echoarena.wm.vae import FrameCodec
    from echoarena.wm.world_model import model_folder

    out = {}
    for e, folder in _local_models(cfg).items():
        vae = model_folder(folder) / "vae"
        if (vae / "config.json").is_file():
            out[e] = FrameCodec.from_pretrained(vae)
    return out


def _rows_digest(rows: list[dict]) -> str:
    """Which episodes a document's MCAP evidence was read from: their ids and files, order-free."""
    import hashlib

    keys = sorted(f"{r.get('episode_id', '')}:{r.get('mcap') or ''}" for r in rows if r.get("mcap"))
    return hashlib.sha256("\n".join(keys).encode()).hexdigest()[:16]


def _mcap_evidence(
    cfg: LeaderboardConfig, rows: list[dict], run: Path, out: Path, envs: list[str]
) -> tuple[dict[str, dict[str, list[float]]], list[str], str]:
    """The sections that need the run's MCAP files — fine detail per env and the frames strip — read from them where
    they are here, and then kept beside the document (``EVALUATION-mcap.json``: the per-episode ratios, the strip's
    section and its image's digest, and which rows they came from). Where the files are not here (a run carried to
    another machine as its rows alone) and the rows are the same, the kept evidence stands in, and the document says
    so; where they differ, the sections are left out rather than shown for other episodes. Returns (detail, strip
    section, the note that says where the evidence came from, or '')."""
    import hashlib

    mine = [r for r in rows if r["policy"] in cfg.policies]
    kept = out.with_name(out.stem + "-mcap.json")
    image = out.with_name(out.stem + "-frames.jpg")
    digest = _rows_digest(mine)
    detail = _detail_ratios(mine, run, _codecs(cfg))
    read = sum(len(d["last"]) for d in detail.values())
    old = json.loads(kept.read_text()) if kept.is_file() else None
    if old is not None and (old.get("rows_digest") != digest or old.get("episodes_read", 0) <= read):
        old = None  # other episodes, or no more of them than the files here give
    if old is None:
        strips = _episode_strips(rows, run, envs, image)
        if read:
            kept.write_text(
                json.dumps(
                    {
                        "rows_digest": digest,
                        "episodes_read": read,
                        "detail": {e: dict(d) for e, d in detail.items()},
                        "strips": strips,
                        "image_sha256": hashlib.sha256(image.read_bytes()).hexdigest() if strips else None,
                    }
                )
            )
        return detail, strips, ""
    strips = old.get("strips") or []
    if strips and not (image.is_file() and hashlib.sha256(image.read_bytes()).hexdigest() == old["image_sha256"]):
        strips = []  # the strip's image is not the one its section names
    note = (
        f"The run's MCAP files are not on this machine ({read} of its episodes' files read here): the fine-detail "
        f"table and the frames strip are those read from {old['episodes_read']} of them when this document was last "
        f"written with the files, kept in `{kept.name}` for the same {len(mine)} episode rows (digest {digest})."
    )
    return old["detail"], strips, note


def _sharpness(per: dict[str, dict[str, list[float]]], envs: list[str]) -> list[str]:
    if not per:
        return []
    L = [
        "",
        "### Does the picture stay sharp? (closed-loop episodes)",
        "",
        "Fine detail (mean squared Laplacian of the grey side view) over the episode's first observation's: in the "
        "arena's codec round trip of that observation (the most its frames can keep), in the episode's first logged "
        "step and in its last frame, as logged in its MCAP file. The twin's frames keep their detail whatever the arm "
        "does; an arena's last frame far below its first step has blurred over the rounds.",
        "",
        "| env | side: codec round trip (median) | side: first step (median) | side: last frame (median) | "
        "side: last < 0.5 | episodes |",
        "|---|---|---|---|---|---|",
    ]
    for e in envs:
        d = per.get(e)
        if not d or not d["last"]:
            L.append(f"| {e} | — | — | — | — | — |")
            continue
        med = [fmt(float(np.median(d[k])), 2) if d[k] else "—" for k in ("codec", "step1", "last")]
        share = fmt(float((np.array(d["last"]) < 0.5).mean()), 2)
        L.append(f"| {e} | " + " | ".join(med) + f" | {share} | {len(d['last'])} |")
    return L


STRIP_FRAMES = 8  # evenly spaced frames after the first, per episode row


def _episode_strips(rows: list[dict], run: Path, envs: list[str], image: Path) -> list[str]:
    """The same scene in the twin and in every arena, side view, frame by frame: for each task, the episode of the
    policy with the highest twin success rate on the first scene seed whose episode every env has an MCAP file of.
    Written from the MCAP files (what Foxglove shows) to ``image`` (a JPEG); returns the section that names its rows."""
    from PIL import Image

    from echoarena.arena import resize_frame
    from storage.recover import decode_image, read_episode

    # only episodes whose MCAP file is here: rows carried over from another machine (its episodes.jsonl) have none
    by = {
        (r["env"], r["policy"], r["task"], r["seed"]): r for r in rows if r.get("mcap") and (run / r["mcap"]).is_file()
    }
    rate: dict[tuple[str, str], list[bool]] = defaultdict(list)
    for r in rows:
        if r["env"] == "twin":
            rate[(r["task"], r["policy"])].append(bool(r["success"]))
    blocks, names = [], []
    for task in sorted({t for t, _ in rate}):
        pols = sorted((p for t, p in rate if t == task), key=lambda p: (-np.mean(rate[(task, p)]), p))
        pick = next(
            (
                (p, sd)
                for p in pols
                for sd in sorted({k[3] for k in by if k[1] == p and k[2] == task})
                if all((e, p, task, sd) in by for e in envs)
            ),
            None,
        )
        if pick is None:
            continue
        strips = []
        for e in envs:
            path = run / by[(e, pick[0], task, pick[1])]["mcap"]
            if not path.is_file():
                break
            c = read_episode(path)
            frames = [f for f in c.frames.get("side", []) if f is not None]
            if not frames or "side" not in c.initial_frames:
                break
            take = np.linspace(0, len(frames) - 1, STRIP_FRAMES).round().astype(int)
            shots = [decode_image(c.initial_frames["side"])] + [decode_image(frames[i]) for i in take]
            size = strips[0].shape[0] if strips else shots[0].shape[0]  # one row height per block (the twin's)
            strips.append(np.concatenate([resize_frame(im, (size, size)) for im in shots], 1))
        else:
            blocks.append(np.concatenate(strips, 0))
            names.append(f"{task} (`{pick[0]}`, seed {pick[1]})")
    if not blocks:
        return []
    w = max(b.shape[1] for b in blocks)
    gap = np.full((4, w, 3), 255, np.uint8)
    img = np.concatenate([x for b in blocks for x in (np.pad(b, ((0, 0), (0, w - b.shape[1]), (0, 0))), gap)][:-1], 0)
    Image.fromarray(img).save(image, quality=90)
    return [
        "",
        "### What the episodes look like (closed loop, side view)",
        "",
        f"![the same scenes in the twin and in each arena]({image.name})",
        "",
        f"`{image.name}`, from the MCAP files: one block per task — "
        + "; ".join(names)
        + f" — with one row per env ({', '.join(envs)}), the first frame and then {STRIP_FRAMES} evenly spaced "
        "frames of the episode. Each block shows the policy with the highest twin success rate on that task, on "
        "the first scene seed every env ran.",
    ]


def _frame_dependence(policies: list[str], path: Path = FRAME_DEPENDENCE) -> list[str]:
    """How far each ranked policy's commands move when it is shown only its first frame (the benchmark's rows):
    where they do not move, the arena's frames reach that policy only through the judge."""
    L = ["", "### How much each policy's commands depend on the frames it is shown", ""]
    if not path.is_file():
        return L + [f"Not measured yet (`python -m benchmarks.frame_dependence --json {_shown(str(path))}`)."]
    d = json.loads(path.read_text())
    rows = {r["policy"]: r for r in d["rows"]}
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): twin episodes ({d['episodes']} per task) run as they are "
        "and with every observation after the first replaced by the first. Gap: how far apart the two runs' "
        "commanded end effectors are (mean over the steps, median over episodes). A policy with no gap plans from "
        "its first look, a real render in every arena, so what a world model shows afterwards reaches it only "
        "through the judge.",
        "",
        "| policy | twin success | first look only | gap (cm) | steps > 1 cm apart |",
        "|---|---|---|---|---|",
    ]
    for p in policies:
        r = rows.get(p)
        if r is None:
            L.append(f"| {p} | — | — | — | not measured |")
            continue
        L.append(
            f"| {p} | {fmt(r['success'])} | {fmt(r['success_first_look'])} | {fmt(r['gap_cm'], 1)} | "
            f"{r['steps_apart']:.0%} |"
        )
    return L


NO_WEIGHTS = "its record names no weights (it was measured before benchmarks recorded them)"


def _other_weights(path: Path, res: dict, read: tuple[str, ...] | None = None) -> str | None:
    """Why a benchmark's record does not describe this run's models, in words (None where it does): the weights it
    records (its ``weights``: the world model it ran — as the arena it names, else ``joint`` — and the judge, where it
    judged) against the run's ``model_ids``; a record without them predates the recording, so it cannot be matched.
    ``read``: the weights whose figures the section reads (default: all it records) — MuJoCo's outcomes of a
    lockstep episode do not depend on the judge that also read it."""
    from echoarena.leaderboard import _sha

    if not path.is_file():
        return None
    d = json.loads(path.read_text())
    weights, ids = d.get("weights"), res.get("model_ids") or {}
    if not weights:
        return NO_WEIGHTS
    arena = d.get("arena", "joint")
    differ = []
    for k, v in weights.items():
        if read is not None and k not in read:
            continue
        ours = ids.get(arena if k == "world_model" else k)
        if ours is None or _sha(ours) != _sha(v):
            differ.append(f"{k} `{v}`" + (f", this run's `{ours}`" if ours else ", which this run does not have"))
    return "it was measured on other weights: " + "; ".join(differ) if differ else None


def _pearson(a: list[float], b: list[float]) -> float | None:
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def _codec_alone(path: Path = CODEC_TWIN) -> tuple[list[str], dict | None]:
    """The benchmark's rows (the twin's episodes, every later frame the arena codec's round trip: an arena with
    perfect dynamics) as an evidence section, and their totals for "what bounds it" (None when not measured)."""
    L = ["", "### The codec alone: the twin's own episodes seen through it (learned checkpoints)", ""]
    if not path.is_file():
        return L + [f"Not measured yet (`python -m benchmarks.codec_twin --json {_shown(str(path))} …`)."], None
    d = json.loads(path.read_text())
    rows = [r for r in d["summary"] if r.get("arena") is not None]
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): twin episodes on the headline's scenes, MuJoCo stepping the "
        "scene and deciding the outcome, but every frame after the first that the policy sees is the codec's round "
        "trip of the twin's render (with the arena's detail carry): what an arena whose dynamics were perfect would "
        "show. Beside it the headline's twin and arena rates on the same scenes (the arena's: the episodes its judge "
        "decided). Lost / gained: episodes the codec alone turned from success to failure / failure to success.",
        "",
        f"| policy | twin | through the codec | {d.get('arena', 'joint')} arena (decided) | lost | gained | episodes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in d["summary"]:
        arena = "—" if r.get("arena") is None else f"{fmt(r['arena'])} ({r['arena_decided']})"
        L.append(
            f"| {r['policy']} | {fmt(r['twin'])} | {fmt(r['codec'])} | {arena} | {r['lost']} | {r['gained']} | "
            f"{r['episodes']} |"
        )
    twin, codec, arena = ([r[k] for r in rows] for k in ("twin", "codec", "arena"))
    totals = {
        "policies": len(rows),
        "episodes": sum(r["episodes"] for r in rows),
        "lost": sum(r["lost"] for r in rows),
        "gained": sum(r["gained"] for r in rows),
        "pearson_codec": _pearson(twin, codec),
        "pearson_arena": _pearson(twin, arena),
        "twin": float(np.mean(twin)) if rows else None,
        "codec": float(np.mean(codec)) if rows else None,
        "arena": float(np.mean(arena)) if rows else None,
        "file": _shown(str(path)),
        "arena_env": d.get("arena", "joint"),
    }
    return L, totals


def _codec_bound_line(t: dict | None) -> list[str]:
    """Whether the learned checkpoints' shortfall is the codec's or the dynamics', from ``_codec_alone``'s totals."""
    if not t or not t["policies"]:
        return []
    flips = t["lost"] + t["gained"]
    pc, pa = t["pearson_codec"], t["pearson_arena"]
    whose = (
        "the codec's pictures alone keep their order and most of their outcomes, so what the arena loses is its "
        "dynamics' (and its judge's reading of them), not its codec's"
        if pc is not None and pc >= 0.8 and flips <= 0.2 * t["episodes"]
        else "the codec's pictures alone already change what they do: a sharper codec is part of the fix"
    )
    return [
        "",
        f"Seen through the codec alone (`{t['file']}`: the twin's own episodes, every later frame the codec's round "
        f"trip, as an arena with perfect dynamics would show them) the {t['policies']} learned checkpoints succeed on "
        f"{fmt(t['codec'])} of their scenes on average (twin {fmt(t['twin'])}, `{t['arena_env']}` {fmt(t['arena'])}); "
        f"{flips} "
        f"of {t['episodes']} episodes change outcome ({t['lost']} lost, {t['gained']} gained), and the rates follow "
        f"the twin's with Pearson {fmt(pc)} (`{t['arena_env']}`'s: {fmt(pa)}): {whose}.",
    ]


def _replay_split(path: Path = REPLAY_SPLIT) -> tuple[list[str], dict | None]:
    """The benchmark's rows (each twin episode's own commands replayed through the arena and judged; the judge on
    the twin's frames) as an evidence section, and its agreement figures for "what bounds it" (None: not measured)."""
    L = ["", "### The twin's actions replayed through the arena: the policies' reactions taken out", ""]
    if not path.is_file():
        return L + [
            f"Not measured yet (`python -m benchmarks.replay_split --run runs/headline --json {_shown(str(path))}`)."
        ], None
    d = json.loads(path.read_text())
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): each of the headline's twin episodes on the arena's scenes, "
        f"its recorded joint commands sent to the `{d['arena']}` world model chunk by chunk as the twin executed them "
        "and the judge's verdict on the frames it generates — the same actions, so the twin's outcome is the right "
        "answer, and the policy's reactions to generated frames are taken out. Beside it the judge on the twin's own "
        "logged frames (the judge alone) and the closed-loop arena episodes on the same scenes. Rates over each "
        "column's decided episodes (decided in brackets); agrees: the replay's decided verdicts that are the twin's "
        "outcome; objects kept: side-view episodes whose task objects keep ≥ a quarter of their first-frame pixels.",
        "",
        "| policy | twin | judge, twin frames | replay (decided) | closed loop (decided) | replay agrees | "
        "objects kept: twin / replay / closed loop |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in d["summary"]:
        L.append(
            f"| {s['policy']} | {fmt(s['twin'])} | {fmt(s['judge_on_twin'])} | {fmt(s['replay'])} "
            f"({s['replay_decided']}) | {fmt(s['closed_loop'])} ({s['closed_loop_decided']}) | "
            f"{fmt(s['replay_agrees'])} | {fmt(s['twin_kept'])} / {fmt(s['replay_kept'])} / "
            f"{fmt(s['closed_loop_kept'])} |"
        )
    a = d["agreement"]
    L += ["", "| against the twin | judge, twin frames | replay | closed loop |", "|---|---|---|---|"]
    for group, label in (("all", "every policy"), ("learned", "learned checkpoints")):
        n = a[f"{group}:replay"]["policies"]
        for metric, name in (("pearson", "Pearson"), ("mmrv", "MMRV")):
            cells = [fmt(a[f"{group}:{c}"][metric]) for c in ("judge_on_twin", "replay", "closed_loop")]
            L.append(f"| {name}, {label} ({n}) | " + " | ".join(cells) + " |")
    rows = d.get("rows", [])
    fails = [r for r in rows if not r["twin"] and r["replay"] is not None]
    learned = {s["policy"] for s in d["summary"] if _is_learned(s["policy"])}

    def gap(pols: list[dict]) -> float | None:  # replay vs closed loop, per policy: what the reactions change
        v = [
            abs(s["replay"] - s["closed_loop"])
            for s in pols
            if s["replay"] is not None and s["closed_loop"] is not None
        ]
        return float(np.mean(v)) if v else None

    totals = {
        "file": _shown(str(path)),
        "arena": d["arena"],
        "agreement": a,
        "false_success": sum(bool(r["replay"]) for r in fails),
        "failures_decided": len(fails),
        "gap_learned": gap([s for s in d["summary"] if s["policy"] in learned]),
        "gap_other": gap([s for s in d["summary"] if s["policy"] not in learned]),
    }
    return L, totals


def _replay_bound_line(t: dict | None) -> list[str]:
    """Whose the learned checkpoints' shortfall is, from ``_replay_split``'s figures: the closed loop's (the policies
    reacting to generated frames) where the replay keeps their order, the world model's or the judge's where not."""
    if not t:
        return []
    a = t["agreement"]
    lj, lr, ll = (a[f"learned:{c}"] for c in ("judge_on_twin", "replay", "closed_loop"))
    if lr["pearson"] is None:
        return []
    if lr["pearson"] >= 0.8 and ll["pearson"] is not None and ll["pearson"] >= lr["pearson"] - 0.2:
        whose = (
            "the arena keeps their order both ways: it renders what their actions did well enough for the judge, "
            "and their reactions to generated frames, closed loop, do not lose it"
        )
    elif lr["pearson"] >= 0.8:
        whose = (
            "the arena renders what their actions did well enough for the judge to keep their order; it is their "
            "reactions to generated frames, closed loop, that lose it"
        )
    else:
        whose = (
            "even their own twin actions, replayed, come back out of order: the world model does not render what "
            "the actions did (or the judge misreads it), whatever the policy does"
        )
    aj, ar, al = (a.get(f"all:{c}") or {} for c in ("judge_on_twin", "replay", "closed_loop"))
    pool = []
    if aj.get("mmrv") is not None and ar.get("mmrv") is not None:
        pool = [
            f" Over all {aj['policies']} policies: the judge on the twin's own frames {fmt(aj['pearson'])} / "
            f"{fmt(aj['mmrv'])}, replayed {fmt(ar['pearson'])} / {fmt(ar['mmrv'])}, closed loop "
            f"{fmt(al.get('pearson'))} / {fmt(al.get('mmrv'))}"
            + (
                f": the judge alone, before any generated frame, already misses MMRV ≤ {TARGETS['mmrv']}."
                if aj["mmrv"] > TARGETS["mmrv"]
                else "."
            )
        ]
    fs = t["false_success"] / t["failures_decided"] if t["failures_decided"] else None
    return [
        "",
        f"Replayed through `{t['arena']}` (`{t['file']}`: each twin episode's own commands, the generated frames "
        f"judged) the {lr['policies']} learned checkpoints' rates follow the twin's with Pearson {fmt(lr['pearson'])} "
        f"and MMRV {fmt(lr['mmrv'])} (the judge on the twin's own frames: {fmt(lj['pearson'])} / {fmt(lj['mmrv'])}; "
        f"closed loop: {fmt(ll['pearson'])} / {fmt(ll['mmrv'])}): {whose}. Closing the loop moves a learned "
        f"checkpoint's rate by {fmt(t['gap_learned'])} on average from its replay's, the other policies' by "
        f"{fmt(t['gap_other'])}. On generated frames the judge calls "
        f"{fmt(fs)} of the twin's decided failures successes, which lifts every failing policy's rate toward that "
        "floor." + "".join(pool),
    ]


def _view_swap(rows: list[dict], path: Path = VIEW_SWAP) -> tuple[list[str], dict | None]:
    """The benchmark's rates (the twin and the arena in lockstep, the policy shown a mix of their views, MuJoCo's
    outcome) beside the headline's twin rates on the same scenes; totals for "what bounds it" (None: not measured)."""
    L = ["", "### Which generated view misleads the learned checkpoints (the twin and the arena in lockstep)", ""]
    if not path.is_file():
        return L + [
            f"Not measured yet (`python -m benchmarks.view_swap --policies … --json {_shown(str(path))}`)."
        ], None
    d = json.loads(path.read_text())
    runs = defaultdict(list)
    for r in d["rows"]:
        runs[r["policy"], r["condition"]].append(r)
    twin = {(r["policy"], r["task"], r["seed"]): bool(r["success"]) for r in rows if r["env"] == "twin"}
    conds = [c for c in VIEW_CONDITIONS if any(k[1] == c for k in runs)]
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): each episode runs in the twin and in the arena's world model "
        "at once, on the same scene and the same actions; the policy sees the views named from the world model and "
        "the other from the twin, and MuJoCo decides the outcome — no judge. Each rate is what the policy really "
        "achieves when it acts on those frames; the twin column is the headline's twin episodes on the same scenes.",
        "",
        "| policy | twin | " + " | ".join(VIEW_CONDITIONS[c] for c in conds) + " |",
        "|---|---|" + "---|" * len(conds),
    ]
    drops: dict[str, list[float]] = defaultdict(list)
    for policy in dict.fromkeys(r["policy"] for r in d["rows"]):
        keys = [(r["policy"], r["task"], r["seed"]) for r in runs[policy, conds[0]]]
        if any(k not in twin for k in keys):
            L.append(f"| {policy} | — (no twin episode on these scenes in the run) |" + " |" * len(conds))
            continue
        base = float(np.mean([twin[k] for k in keys]))
        cells = []
        for c in conds:
            v = float(np.mean([r["success"] for r in runs[policy, c]])) if runs[policy, c] else None
            cells.append(fmt(v))
            if v is not None and _is_learned(policy):
                drops[c].append(base - v)
        L.append(f"| {policy} | {fmt(base)} | " + " | ".join(cells) + " |")
    totals = {
        "file": _shown(str(path)),
        "drop": {c: float(np.mean(v)) for c, v in drops.items()},
        "n": max(map(len, drops.values()), default=0),
    }
    return L, totals


def _view_bound_line(t: dict | None) -> list[str]:
    """Which generated view takes the learned checkpoints' real success away, from ``_view_swap``'s totals."""
    if not t or not t["n"]:
        return []
    drop = t["drop"]
    parts = [f"{VIEW_CONDITIONS[c]}: {fmt(v)}" for c, v in drop.items()]
    worst = max((c for c in drop if c != "both"), key=drop.get, default=None)
    return [
        "",
        f"In lockstep with the twin (`{t['file']}`: the policy acting on the arena's frames, MuJoCo deciding what its "
        f"actions did) the {t['n']} learned checkpoints lose, on average, this much of their twin success rate — "
        + "; ".join(parts)
        + (f": the generated {worst} view is the one that misleads them most" if worst else "")
        + ".",
    ]


def _closed_loop_truth(
    rows: list[dict], path: Path = VIEW_SWAP_JUDGED, record: dict | None = None
) -> tuple[list[str], dict | None]:
    """The arena's closed loop with MuJoCo deciding what its actions did (the lockstep benchmark, every view
    generated), beside the judge's verdicts on the same episodes' frames: the judge's share of the ranking's loss.
    ``record``: the benchmark's record itself, where it is not (yet) the file at ``path``."""
    from echoarena.metrics import mmrv, pearson

    L = ["", "### The arena's closed loop, judged by MuJoCo and by the judge (learned checkpoints)", ""]
    if record is None and not path.is_file():
        return L + [
            f"Not measured yet (`python -m benchmarks.view_swap --conditions both --json {_shown(str(path))} …`)."
        ], None
    d = record if record is not None else json.loads(path.read_text())
    twin = {(r["policy"], r["task"], r["seed"]): bool(r["success"]) for r in rows if r["env"] == "twin"}
    by = defaultdict(list)
    for r in d["rows"]:
        if r["condition"] == "both" and (r["policy"], r["task"], r["seed"]) in twin:
            by[r["policy"]].append(r)
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): arena episodes (both views generated) run in lockstep with "
        "the twin, so each has MuJoCo's outcome of the very actions the policy took on the arena's frames (\"what it "
        'did"), and the judge\'s verdict on those frames ("judged", decided episodes). False successes: judged a '
        "success where MuJoCo says the actions failed; missed: the other way.",
        "",
        "| policy | twin | what it did in the arena | judged (decided) | false successes | missed successes |",
        "|---|---|---|---|---|---|",
    ]
    stats = []
    for policy, rs in by.items():
        t = float(np.mean([twin[(r["policy"], r["task"], r["seed"])] for r in rs]))
        did = float(np.mean([r["success"] for r in rs]))
        decided = [r for r in rs if r.get("judged") is not None]
        judged = float(np.mean([r["judged"] for r in decided])) if decided else None
        fs = sum(r["judged"] and not r["success"] for r in decided)
        ms = sum(r["success"] and not r["judged"] for r in decided)
        stats.append((policy, t, did, judged, fs, ms, len(decided), len(rs)))
        L.append(f"| {policy} | {fmt(t)} | {fmt(did)} | {fmt(judged)} ({len(decided)}) | {fs} | {ms} |")
    if len(stats) < 3:
        return L, None
    tw, did = [x[1] for x in stats], [x[2] for x in stats]
    jd = [x[3] for x in stats]
    totals = {
        "file": _shown(str(path)),
        "policies": len(stats),
        "did": {"pearson": pearson(tw, did), "mmrv": mmrv(tw, did)},
        "judged": {"pearson": pearson(tw, jd), "mmrv": mmrv(tw, jd)} if None not in jd else None,
        "false_success": sum(x[4] for x in stats),
        "decided": sum(x[6] for x in stats),
        "episodes": sum(x[7] for x in stats),
    }
    return L, totals


def _defined(x: float | None, at_least: float = -1.0) -> bool:
    """A correlation that exists (not None, not NaN: a constant side has none) and is at least ``at_least``."""
    return x is not None and x == x and x >= at_least


def _closed_loop_truth_line(t: dict | None) -> list[str]:
    """Whose the learned checkpoints' ranking loss is, from ``_closed_loop_truth``: the arena's dynamics (what the
    policies really did on its frames) or its reading of its own frames."""
    if not t or t["judged"] is None:
        return []
    did, jd = t["did"], t["judged"]
    if not _defined(did["pearson"], 0.8):
        whose = "what the policies really do on the arena's frames is already out of the twin's order"
    elif not _defined(jd["pearson"], did["pearson"] - 0.2):
        whose = (
            "the arena's closed loop itself keeps their order — what loses it is reading the outcome from the "
            "generated frames: the frames show successes the actions did not achieve (or the judge sees them there)"
        )
    else:
        whose = "the closed loop keeps their order and the judge's reading of its frames keeps it too"
    return [
        "",
        f"With MuJoCo deciding what the policies' actions on the arena's frames did (`{t['file']}`, the twin in "
        f"lockstep) the {t['policies']} learned checkpoints' rates follow the twin's with Pearson "
        f"{fmt(did['pearson'])} and MMRV {fmt(did['mmrv'])}; the judge's verdicts on the same episodes give "
        f"{fmt(jd['pearson'])} / {fmt(jd['mmrv'])}, calling {t['false_success']} of the {t['decided']} decided "
        f"episodes successes that failed: {whose}.",
    ]


def closed_loop_truth_report(twin_rows: list[dict], record: dict, path: Path) -> list[str]:
    """``benchmarks.view_swap --twin-run``: its record's both-generated episodes against a run's twin episodes of the
    same scenes — the table and the sentence EVALUATION.md shows for the headline's model, for any model."""
    lines, totals = _closed_loop_truth(twin_rows, path, record)
    return lines + _closed_loop_truth_line(totals)


def judge_policy_table(summary: list[dict], judges: list[str], twin: dict[str, float] | None = None) -> list[str]:
    """Per policy of ``benchmarks.judge_closed_loop``'s summary: its episodes, twin rate (when given), real rate, and
    each judge's decided rate (decided count) and p̄ — the table the benchmark prints and EVALUATION.md shows."""
    L = [
        "| policy | episodes | "
        + ("twin | " if twin else "")
        + "real | "
        + " | ".join(f"`{j}`" for j in judges)
        + " |",
        "|---|---|---|" + ("---|" if twin else "") + "---|" * len(judges),
    ]
    for r in summary:
        cells = [f"{fmt(r[j])} ({r[f'{j}:decided']}) · p̄ {fmt(r.get(f'{j}:p'))}" for j in judges]
        t = f"{fmt(twin.get(r['policy']))} | " if twin else ""
        L.append(f"| {r['policy']} | {r['episodes']} | {t}{fmt(r['real'])} | " + " | ".join(cells) + " |")
    return L


def _judges_on_closed_loop(path: Path = JUDGE_CLOSED_LOOP) -> tuple[list[str], dict | None]:
    """Judges side by side on the same stored closed-loop episodes of the headline's policies on its scenes (MuJoCo's
    outcome in lockstep; ``benchmarks.judge_closed_loop``): which reading of the arena's frames keeps the order of
    what the policies did, and of the twin's rates — by decided verdicts and by p̄, the mean p(success) over every
    episode (the leaderboard's expected rate)."""
    L = ["", "### Judges on the arena's closed loop (headline scenes)", ""]
    if not path.is_file():
        return L + [
            f"Not measured yet (`make judge-closed-loop-headline`, then `python -m benchmarks.judge_closed_loop "
            f"--data data/judge_cl_headline --judges … --json {_shown(str(path))}`)."
        ], None
    d = json.loads(path.read_text())
    judges = list(d["totals"])
    twin, vs = d.get("twin") or {}, d.get("vs_twin") or {}
    learned = sum(1 for r in d["summary"] if _is_learned(r["policy"]))
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): {len(d['summary'])} policies ({learned} learned "
        "checkpoints), the same closed-loop episodes (the policy shown only the world model's frames, MuJoCo "
        "executing its actions in lockstep) read by each judge. Real: MuJoCo's success rate on those episodes; "
        "each judge's rate over its decided episodes (their number in brackets) and p̄, its mean p(success) over "
        "every episode." + (" Twin: the policy's twin rate in the headline run." if twin else ""),
        "",
        *judge_policy_table(d["summary"], judges, twin),
    ]

    def pm(a: dict | None) -> str:
        return "—" if not a else f"{fmt(a.get('pearson'))} / {fmt(a.get('mmrv'), 3)}"

    head = "| judge | undecided | false successes | missed successes | accuracy when decided | vs real | p̄ vs real |"
    if vs:
        head += " vs twin | p̄ vs twin | p̄ vs twin, learned |"
    L += ["", head, "|---|---|---|---|---|---|---|" + ("---|---|---|" if vs else "")]
    for j in judges:
        t, a = d["totals"][j], d["agreement"]
        row = (
            f"| `{j}` | {fmt(t['undecided'])} | {t['false_successes']} | {t['missed_successes']} | "
            f"{fmt(t['accuracy_decided'])} | {pm(a.get(f'all:{j}'))} | {pm(a.get(f'all:{j}:p'))} |"
        )
        if vs:
            row += f" {pm(vs.get(j))} | {pm(vs.get(f'{j}:p'))} | {pm(vs.get(f'learned:{j}:p'))} |"
        L.append(row)
    if vs.get("real"):
        L += [
            "",
            f"What the actions did in MuJoCo on these closed-loop episodes, against the twin's rates: Pearson / MMRV "
            f"{pm(vs['real'])}"
            + (f"; the learned checkpoints alone {pm(vs['learned:real'])}" if vs.get("learned:real") else "")
            + ".",
        ]
    return L, {
        "file": _shown(str(path)),
        "totals": d["totals"],
        "agreement": d["agreement"],
        "vs_twin": vs,
        "judges": judges,
        "policies": len(d["summary"]),
    }


def _judges_on_closed_loop_line(t: dict | None) -> list[str]:
    """The judges' reading of the closed loop in one sentence each, best Pearson first."""
    if not t:
        return []

    def pearson_of(j: str) -> float:
        p = t["agreement"][f"all:{j}"]["pearson"]
        return p if _defined(p) else -2.0  # none (a constant side) ranks last

    ranked = sorted(t["judges"], key=lambda j: -pearson_of(j))
    vs = t.get("vs_twin") or {}
    parts = [
        f"`{j}` Pearson {fmt(t['agreement'][f'all:{j}']['pearson'])} / MMRV "
        f"{fmt(t['agreement'][f'all:{j}']['mmrv'], 3)}, {t['totals'][j]['false_successes']} false successes, "
        f"undecided {fmt(t['totals'][j]['undecided'])}"
        + (
            f", its p̄ against the twin {fmt(vs[f'{j}:p']['pearson'])} / {fmt(vs[f'{j}:p']['mmrv'], 3)}"
            if vs.get(f"{j}:p")
            else ""
        )
        for j in ranked
    ]
    real = vs.get("real")
    ceiling = (
        f" What those actions did (MuJoCo) ranks against the twin at Pearson {fmt(real['pearson'])} / MMRV "
        f"{fmt(real['mmrv'], 3)}: acting on generated frames changes what the policies do, and a judge that read "
        "every one of those episodes right would rank the policies that far from the twin."
        if real and real.get("pearson") is not None
        else ""
    )
    return [
        "",
        f"Judges read the same closed-loop episodes of {t.get('policies', 'the')} policies against what their actions "
        f"did (`{t['file']}`): " + "; ".join(parts) + "." + ceiling,
    ]


def _judge_summary_row(name: str, s: dict, forced: bool = False) -> str:
    """One judge of a ``benchmarks.judge_on_twin`` summary as a table row: undecided, false and missed successes,
    accuracy when decided (and if forced), and Pearson / MMRV over all policies and the learned checkpoints."""
    a, lo = s["agreement"]["all"], s["agreement"]["learned"]
    fs = sum(p["false_successes"] for p in s["policies"])
    ms = sum(p["missed_successes"] for p in s["policies"])
    return (
        f"| {name} | {s['undecided']} of {s['episodes']} | {fs} | {ms} | {fmt(s['accuracy_decided'])} | "
        + (f"{fmt(s['accuracy_forced'])} | " if forced else "")
        + f"{fmt(a['pearson'])} / {fmt(a['mmrv'], 3)} ({a['policies']}) | {fmt(lo['pearson'])} / "
        f"{fmt(lo['mmrv'], 3)} ({lo['policies']}) |"
    )


def _mmrv_or_last(summary: dict, j: str) -> float:
    """A judge's whole-pool MMRV in a ``judge_on_twin`` summary, for ranking judges; none (too few policies decided)
    ranks last."""
    m = summary[j]["agreement"]["all"]["mmrv"]
    return 2.0 if m is None else m


def _judge_on_twin(rows: list[dict], res: dict, path: Path = JUDGE_ON_TWIN) -> tuple[list[str], dict | None]:
    """Candidate judges reading the twin's own logged frames of this run's scenes (``benchmarks.judge_on_twin``), one
    row each, the run's own judge marked; its figures for "what bounds it" (None: not measured, or the run's judge is
    not among them, or the record's twin outcomes are not this run's)."""
    from echoarena.leaderboard import _sha

    L = ["", "### The judge alone: judges reading the twin's own frames of these scenes", ""]
    if not path.is_file():
        return L + [
            f"Not measured yet (`python -m benchmarks.judge_on_twin --run RUN --judges … --json {_shown(str(path))}`, "
            "RUN a run that logged this run's twin scenes to MCAP)."
        ], None
    d = json.loads(path.read_text())
    if d.get("env", "twin") != "twin":
        return L + [f"`{_shown(str(path))}` holds judges on the `{d['env']}` arena's frames, not the twin's."], None
    ours = (res.get("model_ids") or {}).get("judge")
    mine = next((j for j, v in d["judges"].items() if ours and _sha(v) == _sha(ours)), None)
    twin = {(r["policy"], r["task"], r["seed"]): bool(r["success"]) for r in rows if r["env"] == "twin"}
    keys = [(r["policy"], r["task"], r["seed"]) for r in d["rows"]]
    absent = sum(k not in twin for k in keys)
    differ = sum(k in twin and twin[k] != bool(r["success"]) for k, r in zip(keys, d["rows"], strict=True))
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): {len(d['rows'])} twin episodes of this run's scenes, each "
        "judge reading the frames their MCAP logs hold (no world model anywhere), against MuJoCo's outcome. "
        "Rates over decided episodes; Pearson / MMRV of the per-policy rates against the twin's on the same scenes."
        + (
            f" **This run's judge** (`{ours}`) is marked."
            if mine
            else f" This run's judge (`{ours}`) is not among them."
        ),
        "",
        "| judge | undecided | false successes | missed successes | accuracy when decided | all policies | "
        "learned checkpoints |",
        "|---|---|---|---|---|---|---|",
    ]
    for j, s in d["summary"].items():
        L.append(_judge_summary_row(f"**`{j}`** (this run's)" if j == mine else f"`{j}`", s))
    # The twin is deterministic per machine, not across CPUs: a few contact-heavy episodes recorded again elsewhere
    # end otherwise. The record scores each judge against the episode its frames show; a handful is no other scene.
    other = absent > 0 or differ > 0.02 * len(keys)
    if differ and not other:
        L += [
            "",
            f"{differ} of those {len(keys)} episodes end otherwise than this run's twin episodes on the same scenes "
            "(recorded again on another CPU: MuJoCo's contacts are not bit for bit the same); each is scored against "
            "the outcome its own frames show.",
        ]
    if other:
        L += [
            "",
            f"**Not this run's scenes.** {absent} of the record's episodes are not among this run's twin episodes and "
            f'{differ} have another outcome here, so "what bounds it" does not read it.',
        ]
    if not mine or other:
        return L, None
    return L, {"file": _shown(str(path)), "judge": mine, "summary": d["summary"]}


def _judge_on_twin_line(t: dict | None) -> list[str]:
    """The judge's own bound on the whole pool: how it ranks the policies on the twin's frames of these scenes, and
    the candidate that reads them best where that is not the run's judge."""
    if not t:
        return []
    s = t["summary"][t["judge"]]
    a = s["agreement"]["all"]
    if a.get("mmrv") is None:
        return []

    best = min(t["summary"], key=lambda j: _mmrv_or_last(t["summary"], j))
    b = t["summary"][best]
    beaten = (
        f" Of the candidate judges in that record, `{best}` reads them best (Pearson "
        f"{fmt(b['agreement']['all']['pearson'])} / MMRV {fmt(b['agreement']['all']['mmrv'], 3)}, {b['undecided']} "
        "undecided); it did not judge this run."
        if best != t["judge"] and _mmrv_or_last(t["summary"], best) < a["mmrv"]
        else ""
    )
    verdict = (
        f": the judge alone, before any generated frame, misses MMRV ≤ {TARGETS['mmrv']} on the whole pool"
        if a["mmrv"] > TARGETS["mmrv"]
        else ""
    )
    return [
        "",
        f"The run's judge on the twin's own frames of these scenes (`{t['file']}`, no world model) ranks all "
        f"{a['policies']} policies at Pearson {fmt(a['pearson'])} / MMRV {fmt(a['mmrv'], 3)} against MuJoCo, "
        f"leaving {s['undecided']} of {s['episodes']} undecided{verdict}." + beaten,
    ]


def _judges_on_arena(rows: list[dict], res: dict, path: Path = JUDGE_ON_ARENA) -> tuple[list[str], dict | None]:
    """Candidate judges reading an arena's own logged closed-loop episodes of this run's scenes (``benchmarks.
    judge_on_twin --env``), the twin's outcome on each scene the truth: the arena's ranking as each judge would make
    it. Its figures for "what bounds it" (None: not measured, or its episodes are not this run's — checked by the
    run's live verdicts, which the record carries as ``live``)."""
    L = ["", "### Judges reading the arena's own frames of these episodes", ""]
    if not path.is_file():
        return L + [
            "Not measured yet (`make headline-joint`, then `python -m benchmarks.judge_on_twin --run "
            f"runs/headline-joint --env joint --judges … --json {_shown(str(path))}`)."
        ], None
    d = json.loads(path.read_text())
    env = d.get("env", "twin")
    mine = {(r["policy"], r["task"], r["seed"]): r for r in rows if r["env"] == env}
    twin = {(r["policy"], r["task"], r["seed"]): bool(r["success"]) for r in rows if r["env"] == "twin"}
    keys = [(r["policy"], r["task"], r["seed"]) for r in d["rows"]]

    def verdict(r: dict) -> bool | None:
        return None if r.get("unsure") else bool(r["success"])

    absent = sum(k not in mine or k not in twin for k in keys)
    other_truth = sum(k in twin and twin[k] != bool(r["success"]) for k, r in zip(keys, d["rows"], strict=True))
    other_live = sum(
        k in mine and "live" in r and verdict(mine[k]) != r["live"] for k, r in zip(keys, d["rows"], strict=True)
    )
    L += [
        f"From `{_shown(str(path))}` (`{d['command']}`): the `{env}` arena's {len(d['rows'])} closed-loop episodes of "
        "this run's scenes as their MCAP logs hold them (JPEG), each judge reading the generated frames the arena "
        "showed, against the twin's outcome on the same scene; `live` is the verdict the run's judge gave as each "
        "episode ran. Rates over decided episodes.",
        "",
        "| judge | undecided | false successes | missed successes | accuracy when decided | accuracy if forced | "
        "all policies | learned checkpoints |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for j, s in d["summary"].items():
        L.append(_judge_summary_row(f"`{j}`", s, forced=True))
    if absent or other_truth or other_live > 0.02 * len(keys):
        L += [
            "",
            f"**Not this run's episodes.** {absent} of the record's episodes are not among this run's, "
            f'{other_truth} have another twin outcome and {other_live} another live verdict here, so "what bounds '
            'it" does not read it.',
        ]
        return L, None
    return L, {"file": _shown(str(path)), "env": env, "summary": d["summary"]}


def _judges_on_arena_line(arena: dict | None, twin: dict | None) -> list[str]:
    """Whether a better reading of real frames makes a better arena: the judge that reads the twin's frames best,
    read on the arena's own frames, beside the live verdicts and the judge that reads the arena's frames best."""
    if not arena or not twin:
        return []

    best_twin = min(twin["summary"], key=lambda j: _mmrv_or_last(twin["summary"], j))
    if best_twin not in arena["summary"] or "live" not in arena["summary"]:
        return []
    cands = [j for j in arena["summary"] if j != "live"]
    best_arena = min(cands, key=lambda j: _mmrv_or_last(arena["summary"], j))

    def pm(summary: dict, j: str) -> str:
        a = summary[j]["agreement"]["all"]
        return f"Pearson {fmt(a['pearson'])} / MMRV {fmt(a['mmrv'], 3)}"

    bt, live, ba = (arena["summary"][j] for j in (best_twin, "live", best_arena))
    worse = _mmrv_or_last(arena["summary"], best_twin) > _mmrv_or_last(arena["summary"], "live")
    return [
        "",
        f"The judge that reads the twin's own frames best, `{best_twin}` ({pm(twin['summary'], best_twin)} there), "
        f"reads the `{arena['env']}` arena's own frames of the same scenes (`{arena['file']}`) at "
        f"{pm(arena['summary'], best_twin)} with {bt['undecided']} of {bt['episodes']} undecided — "
        + ("worse than" if worse else "against")
        + f" the run's live verdicts' {pm(arena['summary'], 'live')} ({live['undecided']} undecided)"
        + (
            f"; the best reading of the arena's frames, `{best_arena}`, reaches {pm(arena['summary'], best_arena)} "
            f"but leaves {ba['undecided']} of {ba['episodes']} undecided"
            if best_arena != best_twin
            else ""
        )
        + ". What the generated frames show — "
        f"{sum(p['false_successes'] for p in bt['policies'])} successes of `{best_twin}` that the twin's same scene "
        "did not have — bounds the ranking beyond any judge's reading of real frames.",
    ]


def _labels_line(res: dict) -> str:
    """How many human labels the run's report used (world-model episodes only; ground truth takes none)."""
    n, eps = res.get("human_labels", 0), res.get("labelled_episodes")
    line = f"Human labels used: {n}" + (f" on {eps} world-model episode(s)" if eps else "") + "."
    if res.get("twin_labels_ignored"):
        line += f" {res['twin_labels_ignored']} label(s) on twin episodes were ignored: ground truth takes none."
    return line


def write_evaluation(
    run: str | Path, out: str | Path = "EVALUATION.md", mcap_from: list[str | Path] | tuple = ()
) -> str:
    """``mcap_from``: runs that recorded some of ``run``'s episodes again (the twin's, for a run carried here as its
    rows alone), whose MCAP files stand in for the missing ones in the sections that read frames."""
    run = Path(run)
    if not (run / "results.json").is_file():
        raise FileNotFoundError(f"{run}: no results.json (run `make headline` first)")
    res = json.loads((run / "results.json").read_text())
    cfg = LeaderboardConfig.from_stored(res["config"])
    rows = load_rows(run)
    fid = _fidelity(cfg)
    wms = [w.id for w in cfg.world_models]
    twin_rows = [r for r in rows if r["env"] == "twin"]
    L = [
        "# Evaluation fidelity: how faithfully the arena ranks policies",
        "",
        f"Written by `echoarena evaluation --run {_shown(str(run))} --out {_shown(str(out))}` from the leaderboard "
        f"run in `{_shown(str(run))}` (its settings: `{_shown(str(run / 'config.json'))}`); every number below comes "
        "from files that run wrote.",
        "",
        f"- Policies: {len(cfg.policies)} reference policies ({', '.join(cfg.policies)}), all acting from pixels.",
        f"- Tasks: {', '.join(cfg.tasks)}.",
        f"- Ground truth: the MuJoCo twin, {cfg.twin_episodes} episodes per policy and task "
        f"({len(twin_rows)} episodes in the run so far).",
        f"- Arenas: {', '.join(wms)}; {cfg.episodes} episodes per policy and task each, from the same scene seeds "
        f"({cfg.seed}…), sampler {cfg.sampler} × {cfg.steps}"
        + (f", DiT and codec in {cfg.precision} (CPU autocast)" if cfg.precision != "fp32" else "")
        + (
            f", decoded frames keeping the first observation's detail where unchanged (detail carry "
            f"{cfg.detail_carry:g})"
            if cfg.detail_carry
            else ""
        )
        + "; judged from the generated frames by the frame judge.",
        "",
        "## Rank agreement with the twin",
        "",
        *RANK_HEADER,
    ]
    L += rank_rows(res["comparisons"], wms, missing="pending")
    L += [
        "",
        INTERVALS_NOTE + " Bias = mean over policies of (arena − twin) success rate. Episode agreement = share of "
        "episodes where the arena's verdict equals the twin's on the same scene seed. Undecided = judge unsure, no "
        "human label.",
        "",
        "With the undecided episodes counted all-fail and all-succeed instead of left out:",
        "",
        *BOUNDS_HEADER,
        *bounds_rows(res["comparisons"], wms, missing="pending"),
        "",
    ]
    if any(res["comparisons"].get(e, {}).get("p_mean") for e in wms):
        L += [
            "With no episode left out — the judge's mean p(success) per task (the expected rate) beside the "
            "decided-only rate:",
            "",
            *EXPECTED_HEADER,
            *expected_rows(res["comparisons"], wms, missing="pending"),
            "",
            EXPECTED_NOTE,
            "",
        ]
    L += [
        _labels_line(res),
        "",
        "## Against the targets",
        "",
    ]
    joint = res["comparisons"].get("joint", {})
    if joint.get("pearson") is None:
        L.append(
            "The `joint` arena has no rank-agreement numbers yet: its episodes are still to be run "
            "(`make headline` resumes)."
        )
    else:
        ok_p, ok_m = joint["pearson"] >= TARGETS["pearson"], joint["mmrv"] <= TARGETS["mmrv"]
        others = {e: res["comparisons"].get(e, {}) for e in wms if e != "joint"}
        beats = [
            e
            for e, c in others.items()
            if c.get("pearson") is not None and joint["pearson"] > c["pearson"] and joint["mmrv"] <= c["mmrv"]
        ]
        L.append(f"- Pearson ≥ {TARGETS['pearson']}: {'met' if ok_p else 'missed'} ({fmt(joint['pearson'])}).")
        L.append(f"- MMRV ≤ {TARGETS['mmrv']}: {'met' if ok_m else 'missed'} ({fmt(joint['mmrv'], 3)}).")
        nf = joint.get("noise_floor") or {}
        if nf.get("pearson"):
            L.append(
                f"- With these trial counts a perfect arena would score Pearson {fmt(nf['pearson']['median'])} and "
                f"MMRV {fmt(nf['mmrv']['median'], 3)} (the noise floor): of the gap to the targets, that much is "
                "sampling."
            )
        lj = joint.get("learned")
        if lj and lj.get("pearson") is not None:
            ok = lj["pearson"] >= TARGETS["pearson"] and lj["mmrv"] <= TARGETS["mmrv"]
            rates = res["rates"]
            moves = ", ".join(
                f"{p} {fmt(rates['twin'][p]['all']['rate'])} → {fmt(rates['joint'][p]['all']['rate'])}"
                for p in lj["names"]
            )
            conf = _episode_confusion([r for r in rows if r["policy"] in lj["names"]], "joint")
            wrong_yes = sum(c["arena_only"] for c in conf.values())
            wrong_no = sum(c["twin_only"] for c in conf.values())
            decided = sum(c["both"] + c["neither"] + c["arena_only"] + c["twin_only"] for c in conf.values())
            L.append(
                f"- The same targets on the {lj['policies']} learned checkpoints alone: {'met' if ok else 'missed'} "
                f"(Pearson {fmt(lj['pearson'])}, MMRV {fmt(lj['mmrv'], 3)}; the noise floor "
                f"{floor_cell(lj.get('noise_floor'))}). Success rate, twin → `joint`: {moves}; of their {decided} "
                f"decided `joint` episodes the arena calls {wrong_yes} a success that failed in the twin's same scene "
                f"and {wrong_no} a failure that succeeded there."
            )
        for key, what in (
            ("p_mean", "the judge's expected rate (mean p(success), no episode left out)"),
            ("p_forced", "the judge's forced verdicts (p(success) ≥ 0.5 on every episode, its unsure band ignored)"),
        ):
            pm = joint.get(key) or {}
            if pm.get("pearson") is None:
                continue
            lpm = pm.get("learned") or {}
            L.append(
                f"- The same targets on {what}: "
                f"{'met' if pm['pearson'] >= TARGETS['pearson'] and pm['mmrv'] <= TARGETS['mmrv'] else 'missed'} "
                f"(Pearson {fmt(pm['pearson'])}, MMRV {fmt(pm['mmrv'], 3)} on {pm['policies']} policies"
                + (
                    f"; learned alone {fmt(lpm['pearson'])} / {fmt(lpm['mmrv'], 3)}"
                    if lpm.get("pearson") is not None
                    else ""
                )
                + ")."
            )
        total = joint.get("arena_trials", 0) + joint.get("undecided", 0)
        if total:
            share = joint.get("undecided", 0) / total
            met = "met" if share <= TARGETS["undecided"] else "missed"
            L.append(
                f"- Judge-undecided episodes ≤ {TARGETS['undecided']:.0%}: {met} ({joint.get('undecided', 0)} of "
                f"{total}, {share:.0%})."
            )
        pending = [e for e, c in others.items() if c.get("pearson") is None]

        def overlap(k: str, c: dict) -> bool:
            a, b = joint.get("intervals", {}).get(k), c.get("intervals", {}).get(k)
            return bool(a and b and None not in (*a, *b) and a[0] <= b[1] and b[0] <= a[1])

        apart = [
            f"{e}: Pearson {fmt(c['pearson'])}, MMRV {fmt(c['mmrv'], 3)}"
            + (", intervals overlapping" if overlap("pearson", c) or overlap("mmrv", c) else ", intervals apart")
            for e, c in others.items()
            if c.get("pearson") is not None
        ]
        L.append(
            f"- Beats the baselines on both metrics: {', '.join(beats) or 'none'}"
            + (f" ({'; '.join(apart)})" if apart else "")
            + (f"; pending: {', '.join(pending)}" if pending else "")
            + "."
        )
    why_at = len(L)  # "what bounds it" goes here once the evidence below is counted
    L += [
        "",
        "## Evidence",
        "",
        "### Open-loop fidelity of each world model (held-out twin episodes)",
        "",
        "| arena | PSNR step 15 (model / repeat) | PSNR 3-round rollout (model / repeat) | SSIM rollout | object IoU "
        "rollout (model / repeat / VAE) | per task PSNR rollout | file |",
        "|---|---|---|---|---|---|---|",
    ]
    served = {w.id: w.url for w in cfg.world_models if w.url}
    for e in wms:
        s = fid.get(e)
        if not s:
            why = (
                f"served at {served[e]}: run `echoarena fidelity --model FOLDER` on the folder it serves"
                if e in served
                else "no fidelity.json yet"
            )
            L.append(f"| {e} | — | — | — | — | — | {why} |")
            continue
        pt = "; ".join(f"{t}: {fmt(v.get('psnr_model_rollout'), 1)}" for t, v in s.get("per_task", {}).items())
        L.append(
            f"| {e} | {fmt(s['psnr_model_step15'], 1)} / {fmt(s['psnr_repeat_step15'], 1)} | "
            f"{fmt(s['psnr_model_rollout'], 1)} / {fmt(s['psnr_repeat_rollout'], 1)} | {fmt(s['ssim_model_rollout'])}"
            f" | {fmt(s.get('objects_model_rollout'))} / {fmt(s.get('objects_repeat_rollout'))} / "
            f"{fmt(s.get('objects_vae_rollout'))} | {pt} | `{_shown(s['file'])}` ({s['episodes']} episodes) |"
        )
    ratios, from_mcap = _object_ratios([r for r in rows if r["policy"] in cfg.policies], run)
    L += _object_visibility(ratios, from_mcap, ["twin", *wms])
    framed, again = rerecorded_rows(rows, run, [Path(p) for p in mcap_from], _shown)
    detail, strips, carried_from = _mcap_evidence(cfg, framed, run, Path(out), ["twin", *wms])
    L += _sharpness(detail, ["twin", *wms])
    if detail and carried_from:
        L += ["", carried_from]
    if detail and again and not carried_from:
        L += ["", again[0].upper() + again[1:]]
    L += strips
    L += _frame_dependence(list(cfg.policies))
    # The benchmarks that explain a shortfall measured some world model and judge; where those are not this run's
    # (the models were made again since), their sections say so and "what bounds it" does not read them.
    stale: list[str] = []
    evidence = []
    for path, (lines, totals), read in (
        (CODEC_TWIN, _codec_alone(), None),
        (REPLAY_SPLIT, _replay_split(), None),
        (VIEW_SWAP, _view_swap(rows), ("world_model",)),  # MuJoCo's outcomes only, whatever judged the "both" rows
        (VIEW_SWAP_JUDGED, _closed_loop_truth(rows), None),
        (JUDGE_CLOSED_LOOP, _judges_on_closed_loop(), None),
    ):
        why = _other_weights(path, res, read)
        if why:
            lines[3:3] = [
                (
                    f"**Not matched to this run's models.** {why[0].upper() + why[1:]}, so the figures below may "
                    "describe other models than the arenas above; its command, below, measures this run's."
                    if why == NO_WEIGHTS
                    else f"**Not this run's models.** {why[0].upper() + why[1:]}. The figures below describe those "
                    "models, not the arenas above; its command, below, measures this run's."
                ),
                "",
            ]
            stale.append(f"`{_shown(str(path))}`")
            totals = None
        L += lines
        evidence.append(totals)
    codec_totals, replay_totals, view_totals, truth_totals, judges_totals = evidence
    alone_lines, alone_totals = _judge_on_twin(rows, res)
    arena_lines, arena_totals = _judges_on_arena(rows, res)
    L += alone_lines + arena_lines
    jq = _judge_quality_of_run(res)
    o = jq.get("overall") or {}
    L += [
        "",
        "### The judge",
        "",
        f"On held-out twin episodes (`{_shown(jq.get('file', '—'))}`): confident on {fmt(o.get('coverage'))} of "
        f"{o.get('episodes', '—')} episodes, accuracy {fmt(o.get('accuracy_confident'))} when confident "
        f"({o.get('false_positive', '—')} false successes, {o.get('false_negative', '—')} missed successes). "
        "On arena episodes its verdicts can only be as right as the generated video; the paired table below "
        "separates what the arena got wrong from what it left undecided.",
        "",
    ]
    gen_agreement = _generated_agreement(jq, cfg)
    L += _judge_on_generated(gen_agreement)
    for e in wms:
        conf = _episode_confusion(rows, e)
        if not conf:
            continue
        L += [
            f"### `{e}`: arena verdict vs twin outcome on the same scenes",
            "",
            "| task | both succeed | both fail | arena only | twin only | unsure | policy failures |",
            "|---|---|---|---|---|---|---|",
        ]
        for t, c in sorted(conf.items()):
            L.append(
                f"| {t} | {c['both']} | {c['neither']} | {c['arena_only']} | {c['twin_only']} | {c['unsure']} | "
                f"{c['failed']} |"
            )
        pt = res["comparisons"].get(e, {}).get("per_task", {})
        if pt:
            L += [
                "",
                "Per task: "
                + "; ".join(
                    f"{t} Pearson {fmt(v['pearson'])}, MMRV {fmt(v['mmrv'], 3)}, bias {fmt(v['bias'], 2)}"
                    for t, v in pt.items()
                )
                + ".",
            ]
        L.append("")
    L += [
        "Episode MCAP files for every row are under `" + str(run / "mcap") + "/` (open in Foxglove); the "
        "annotation page (`echoarena serve --leaderboard " + str(run) + "`) lets a person relabel the undecided "
        "and disputed ones, and the report is rebuilt with their labels.",
        "",
    ]
    L[why_at:why_at] = (
        _what_bounds_it(res["comparisons"], wms, ratios, gen_agreement, fid, detail)
        + _codec_bound_line(codec_totals)
        + _replay_bound_line(replay_totals)
        + _view_bound_line(view_totals)
        + _closed_loop_truth_line(truth_totals)
        + _judges_on_closed_loop_line(judges_totals)
        + _judge_on_twin_line(alone_totals)
        + _judges_on_arena_line(arena_totals, alone_totals)
        + (
            [
                "",
                f"Not read here: {', '.join(stale)}, not measured on this run's weights, or not known to be (their "
                "sections in \"Evidence\" say which); each one's command measures this run's models.",
            ]
            if stale
            else []
        )
    )
    # The run's results.json beside the document (rates, comparisons, settings and model ids; no episode files), so a
    # reader can recompute every figure without the run's folder.
    carried = Path(out).with_name(Path(out).stem + "-results.json")
    shutil.copyfile(run / "results.json", carried)
    L[2] += f" That run's `results.json` is committed beside this file as `{carried.name}`."
    text = "\n".join(L)
    Path(out).write_text(text)
    return text
