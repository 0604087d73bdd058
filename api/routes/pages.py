"""Pages the service serves for people: the leaderboards, and the annotation page where a person judges episodes.

``echoarena serve --leaderboard DIR`` (repeatable) publishes leaderboard output folders:

    GET  /leaderboards                                   the list (HTML)
    GET  /leaderboards/{name}                            its report.html
    GET  /leaderboards/{name}/annotate                   the annotation page (HTML)
    GET  /v1/leaderboards/{name}/episodes                world-model episodes to label, blind (JSON: task, frames)
    GET  /v1/leaderboards/{name}/episodes/{id}/frames/{camera}/{k}   frame k (0 = initial) as stored (JPEG/PNG)
    POST /v1/leaderboards/{name}/episodes/{id}/labels    a person's verdict → overrides the judge in the report

Annotators rate blind, as RoboArena's evaluators do: the page shows an episode's frames and its task, never the
policy, the world model, the seed or the judge's verdict, in a shuffled order that does not group a policy's
episodes. Only world-model episodes are listed and take labels: a twin episode is ground truth (its label route
answers 422, its frames 404).

The HTML pages carry no data; their scripts fetch the JSON routes with the API key the person types in (kept in
the browser's localStorage), so every data route is behind a key like the rest of the service. A label stores the
rubric stage (binary: 0/1; grasp-then-success: 0 / 0.5 / 1; four stages: 0.25 steps) and success, and the report
is rebuilt at once so the leaderboard reflects it.

These routes check the key in their bodies, after FastAPI has validated their path and body (a malformed request
is a 422 with or without a key), and read the published folders from ``app.state.leaderboards``.
"""

from __future__ import annotations

import hashlib
import html
import json
from functools import lru_cache
from pathlib import Path
from typing import Literal

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from api.auth import require_key
from api.errors import ApiError
from echoarena.leaderboard import LeaderboardConfig, load_rows
from echoarena.leaderboard_report import write_report
from echoarena.twin.tasks import TASKS
from storage import EpisodeIndex

__all__ = ["router", "LabelRequest", "blind_order"]

router = APIRouter(tags=["pages"])

RUBRICS = {
    "binary": [0.0, 1.0],
    "grasp_success": [0.0, 0.5, 1.0],
    "franka4": [0.0, 0.25, 0.5, 0.75, 1.0],
}


class LabelRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rubric: Literal["binary", "grasp_success", "franka4"] = Field(description="which rubric the stage is scored on")
    stage: float = Field(
        ge=0, le=1, description="the rubric score (binary 0/1, grasp-then-success 0/0.5/1, four stages 0/0.25/…/1)"
    )
    note: str = Field("", max_length=2000)


@lru_cache(maxsize=32)
def _episode(path: str, mtime: float):
    from storage import read_episode

    return read_episode(path)


def blind_order(board: str, episodes: list[dict]) -> list[dict]:
    """Episodes that need a person (the judge abstained, nobody labelled) first, then the rest; within each, a
    shuffle fixed by the board's name and the episode's id (SHA-256), so the list is the same on every load but does
    not follow the run's policy × task × seed order."""

    def key(e: dict) -> tuple[bool, str]:
        return (not e.get("_needs_label", False), hashlib.sha256(f"{board}:{e['id']}".encode()).hexdigest())

    return sorted(episodes, key=key)


def _board(request: Request, name: str) -> Path:
    """The output folder of a leaderboard the app publishes (``app.state.leaderboards``); 404 if it does not."""
    leaderboards: dict[str, Path] = request.app.state.leaderboards
    if name not in leaderboards:
        raise ApiError(
            404, f"unknown leaderboard {name!r}; GET /leaderboards lists {sorted(leaderboards)}", "path.name"
        )
    return leaderboards[name]


def _rows_of(folder: Path) -> dict[str, dict]:
    return {r["episode_id"]: r for r in load_rows(folder) if r.get("episode_id")}


@router.get("/leaderboards", response_class=HTMLResponse)
async def list_page(request: Request):
    items = "".join(
        f"<li><a href='/leaderboards/{html.escape(n)}'>{html.escape(n)}</a> — "
        f"<a href='/leaderboards/{html.escape(n)}/annotate'>annotate</a></li>"
        for n in sorted(request.app.state.leaderboards)
    )
    return HTMLResponse(
        f"<!doctype html><meta charset='utf-8'><title>EchoArena leaderboards</title>"
        f"<h1>Leaderboards</h1><ul>{items or '<li>none published</li>'}</ul>"
    )


@router.get("/leaderboards/{name}", response_class=HTMLResponse)
async def report_page(name: str, request: Request):
    f = _board(request, name) / "report.html"
    if not f.is_file():
        raise ApiError(404, f"leaderboard {name!r} has no report yet (run `echoarena leaderboard`)", "path.name")
    return HTMLResponse(f.read_text())


@router.get("/leaderboards/{name}/annotate", response_class=HTMLResponse)
async def annotate_page(name: str, request: Request):
    _board(request, name)
    return HTMLResponse(ANNOTATE_HTML.replace("__BOARD__", html.escape(name)))


@router.get("/v1/leaderboards/{name}/episodes")
async def episodes(name: str, request: Request) -> list[dict]:
    """The world-model episodes to label, blind: an opaque id, the task and its rubric, how many frames and how
    many labels it has — not the policy, the world model or the seed, nor the judge's verdict — in an order that
    does not group a policy's episodes (``blind_order``). Twin episodes are ground truth and are not listed."""
    await require_key(request)
    folder = _board(request, name)
    index = EpisodeIndex(folder / "index.sqlite")

    def collect():
        out = []
        for ep_id, r in _rows_of(folder).items():
            if not r.get("mcap") or r["env"] == "twin":
                continue
            labels = index.labels(ep_id)
            out.append(
                {
                    "id": ep_id,
                    "task": r["task"],
                    "steps": r["steps"],
                    # a twin task's own rubric; a dataset scene's task is its text, scored success or not
                    "rubric": TASKS[r["task"]].rubric if r["task"] in TASKS else "binary",
                    "instruction": TASKS[r["task"]].instruction if r["task"] in TASKS else r["task"],
                    "labels": len(labels),
                    "_needs_label": bool(r.get("unsure") or r.get("success") is None) and not labels,
                }
            )
        return [{k: v for k, v in e.items() if k != "_needs_label"} for e in blind_order(name, out)]

    return await run_in_threadpool(collect)


@router.get("/v1/leaderboards/{name}/episodes/{episode}/frames/{camera}/{k}")
async def frame(name: str, episode: str, camera: str, k: int, request: Request):
    await require_key(request)
    folder = _board(request, name)
    r = _rows_of(folder).get(episode)
    if r is None or not r.get("mcap") or r["env"] == "twin":  # the page is blind to ground truth
        raise ApiError(404, f"unknown episode {episode!r} in leaderboard {name!r}", "path.episode")
    path = folder / r["mcap"]
    ep = await run_in_threadpool(_episode, str(path), path.stat().st_mtime)
    if camera not in ep.cameras:
        raise ApiError(404, f"camera {camera!r}: this episode has {ep.cameras}", "path.camera")
    if not 0 <= k <= len(ep.frames[camera]):
        raise ApiError(404, f"frame {k}: the episode has frames 0…{len(ep.frames[camera])}", "path.k")
    # A sparse log (frame_every > 1) has steps without an image: show the last image before it, as Foxglove does.
    seq = [ep.initial_frames.get(camera)] + list(ep.frames[camera])
    data = next((f for f in reversed(seq[: k + 1]) if f is not None), None)
    if data is None:
        raise ApiError(404, f"frame {k}: no image logged at or before it", "path.k")
    return Response(
        data,
        media_type="image/png" if ep.image_format == "png" else "image/jpeg",
        headers={"Cache-Control": "private, max-age=3600"},
    )


@router.post("/v1/leaderboards/{name}/episodes/{episode}/labels")
async def label(name: str, episode: str, body: LabelRequest, request: Request) -> dict:
    who = await require_key(request)
    folder = _board(request, name)
    row = _rows_of(folder).get(episode)
    if row is None:
        raise ApiError(404, f"unknown episode {episode!r} in leaderboard {name!r}", "path.episode")
    if row["env"] == "twin":
        raise ApiError(
            422,
            f"episode {episode!r} is a twin (ground-truth) episode: its outcome is what the simulator measured and "
            "takes no human label; label world-model episodes only",
            "path.episode",
        )
    if body.stage not in RUBRICS[body.rubric]:
        raise ApiError(
            422,
            f"stage {body.stage} is not a score of the {body.rubric} rubric; use one of {RUBRICS[body.rubric]}",
            "body.stage",
        )
    index = EpisodeIndex(folder / "index.sqlite")
    success = body.stage == 1.0
    label_id = await run_in_threadpool(
        index.add_label, episode, who, success, body.stage, json.dumps({"rubric": body.rubric, "note": body.note})
    )

    def rebuild():
        cfg = LeaderboardConfig.from_stored(json.loads((folder / "config.json").read_text()))
        old = json.loads((folder / "results.json").read_text()) if (folder / "results.json").is_file() else {}
        write_report(folder, cfg, load_rows(folder), old.get("model_ids", {}), index=index)

    await run_in_threadpool(rebuild)
    return {"label": label_id, "episode": episode, "success": success, "stage": body.stage, "annotator": who}


ANNOTATE_HTML = """<!doctype html>
<html><head><meta charset="utf-8"><title>Annotate — __BOARD__</title>
<style>
body{font-family:system-ui,sans-serif;margin:0;display:flex;height:100vh}
#list{width:340px;overflow:auto;border-right:1px solid #ccc;font-size:13px}
#list div{padding:4px 8px;cursor:pointer;border-bottom:1px solid #eee}
#list div.sel{background:#def}#list .labelled{color:#070}
#main{flex:1;padding:12px;overflow:auto}
.views{display:flex;gap:12px}.views figure{margin:0}.views img{width:288px;height:288px;image-rendering:pixelated;
border:1px solid #999}
#scrub{width:600px}#status{color:#555;margin-left:1em}
</style></head><body>
<div id="list"><div style="cursor:default"><label>API key <input id="key" type="password" size="18"></label>
<button id="load">load</button></div></div>
<div id="main">
<h2 id="title">Leaderboard __BOARD__ — pick an episode</h2>
<p id="instruction"></p>
<div class="views" id="views"></div>
<p><input id="scrub" type="range" min="0" max="0" value="0"> <span id="frameno">0</span></p>
<form id="form" onsubmit="return false">
 <fieldset><legend>Rubric <select id="rubric">
  <option value="binary">binary (success or not)</option>
  <option value="grasp_success">grasp then success (0 / 0.5 / 1)</option>
  <option value="franka4">four stages (0.25 each)</option></select></legend>
  <div id="stages"></div>
  <label>note <input id="note" size="50"></label>
  <button id="save" type="button">save label</button><span id="status"></span>
 </fieldset>
</form>
</div>
<script>
const BOARD = "__BOARD__";
const STAGES = {binary: [["0", "failure"], ["1", "success"]],
  grasp_success: [["0", "nothing"], ["0.5", "grasped"], ["1", "success"]],
  franka4: [["0", "nothing"], ["0.25", "reached the source"], ["0.5", "grasped"], ["0.75", "reached the destination"],
            ["1", "complete"]]};
let episodes = [], current = null;
const $ = (id) => document.getElementById(id);
$("key").value = localStorage.getItem("echoarena-key") || "";
function headers() { return {"Authorization": "Bearer " + $("key").value, "Content-Type": "application/json"}; }
function renderStages() {
  const r = $("rubric").value;
  $("stages").innerHTML = STAGES[r].map(([v, t]) =>
    `<label><input type="radio" name="stage" value="${v}"> ${t}</label> `).join("");
}
$("rubric").onchange = renderStages;
async function load() {
  localStorage.setItem("echoarena-key", $("key").value);
  const res = await fetch(`/v1/leaderboards/${BOARD}/episodes`, {headers: headers()});
  if (!res.ok) { $("title").textContent = "error: " + (await res.json()).error.reason; return; }
  episodes = await res.json();
  const list = $("list");
  list.querySelectorAll(".ep").forEach((e) => e.remove());
  episodes.forEach((e, i) => {
    const d = document.createElement("div");
    d.className = "ep" + (e.labels ? " labelled" : "");
    d.dataset.index = i;
    d.textContent = `episode ${i + 1} · ${e.task}` + (e.labels ? " · labelled" : "");
    d.onclick = () => select(i);
    list.appendChild(d);
  });
}
$("load").onclick = load;
async function frameURL(cam, k) {
  const res = await fetch(`/v1/leaderboards/${BOARD}/episodes/${current.id}/frames/${cam}/${k}`, {headers: headers()});
  return URL.createObjectURL(await res.blob());
}
async function show(k) {
  $("frameno").textContent = `${k} / ${current.steps}`;
  for (const cam of ["side", "wrist"]) {
    const img = $("img-" + cam);
    if (!img) continue;
    const old = img.src;
    img.src = await frameURL(cam, k);
    if (old.startsWith("blob:")) URL.revokeObjectURL(old);
  }
}
function select(i) {
  current = episodes[i];
  document.querySelectorAll(".ep").forEach((d) => d.classList.toggle("sel", +d.dataset.index === i));
  $("title").textContent = `Episode ${i + 1}: ${current.task}`;
  $("instruction").textContent = "Instruction: " + current.instruction;
  $("views").innerHTML = ["side", "wrist"].map((c) =>
    `<figure><img id="img-${c}" alt="${c}"><figcaption>${c}</figcaption></figure>`).join("");
  $("scrub").max = current.steps; $("scrub").value = current.steps;
  $("rubric").value = current.rubric in STAGES ? current.rubric : "franka4"; renderStages();
  $("status").textContent = current.labels ? `${current.labels} label(s) so far` : "";
  show(current.steps);
}
$("scrub").oninput = (e) => show(+e.target.value);
$("save").onclick = async () => {
  const picked = document.querySelector("input[name=stage]:checked");
  if (!current || !picked) { $("status").textContent = "pick an episode and a stage first"; return; }
  const label = {rubric: $("rubric").value, stage: +picked.value, note: $("note").value};
  const res = await fetch(`/v1/leaderboards/${BOARD}/episodes/${current.id}/labels`,
    {method: "POST", headers: headers(), body: JSON.stringify(label)});
  const body = await res.json();
  $("status").textContent = res.ok ? `saved: ${body.success ? "success" : "not a success"} (stage ${body.stage})`
                                   : "error: " + body.error.reason;
  if (res.ok) { current.labels += 1; }
};
renderStages();
</script></body></html>
"""
