"""A judge with no weights: the rubric's geometric tests applied to where the objects are *seen*.

A learned judge is trained on the frames of one world model and reads another's poorly (a cooled model's episodes:
right on 0.59 of them, forced). This one reads every world model's frames the same way, as the scripted reference
policies look at them: it segments the task's objects by colour in the calibrated third-person view, back-projects
each blob onto the plane where that object rests, and applies the twin rubric's own tests (``twin/tasks.py``) to
those positions. From the robot it knows only what a lab knows: the commanded joints (Pinocchio FK gives the tool's
position and the gripper's opening), so that a cube still in the hand above the plate is not called placed. It never
reads simulator state, so it judges the twin's rendered frames and any world model's generated ones alike.

The first three stages latch as the twin's do, but a generated frame flickers: a stage counts once its test holds in
``hold_frames`` consecutive read frames; success is the final state, as the twin's is (the last ``hold_frames`` read
frames that show each source). It abstains (``unsure``) where what decides the verdict is not visible — a source seen
in fewer than ``hold_frames`` read frames — or where the deciding distance lies within ``margin`` metres of the
rubric's threshold.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from echoarena.twin.colours import COLOURS, colour_mask, rgb_to_hsv
from echoarena.twin.scene import CUBE_HALF, PLATE_RADIUS, TARGET_HALF
from echoarena.twin.tasks import STAGES, TASKS

__all__ = [
    "GEOMETRIC_FILE",
    "GeometricJudge",
    "GeometricJudgeConfig",
    "write_geometric_card",
    "write_geometric_judge",
]

GEOMETRIC_FILE = "geometric_judge.json"
PLATE_TOP = 0.012  # the plate's top above the table (twin/scene.py)
# The height each object's visible blob is back-projected to: a resting cube's centre; the target, a film on the
# table; the plate, half its height — its visible rim wall lies below its top, and the pixels of top and wall meet
# their plane there centred within 4 mm of the plate's centre (its top's plane: 5 mm toward the camera).
REST_Z = {"plate": PLATE_TOP / 2, "target": 0.0}


@dataclass
class GeometricJudgeConfig:
    """What a geometric judge reads and how strictly. Defaults measured on the twin's held-out episodes."""

    camera: str = "side"
    image_size: tuple[int, int] = (128, 128)
    num_frames: int = 24  # frames read, spread over the episode (the first and last always among them)
    hold_frames: int = 2  # consecutive read frames a stage's test must hold in
    min_pixels: int = 6  # a blob smaller than this is not seen
    margin: float = 0.01  # metres: a deciding distance this close to its threshold → unsure
    held_radius: float = 0.04  # metres: a source whose line of sight passes this close to a closed gripper's tool
    # point is in the hand, not resting where it is seen
    rest_tolerance: float = 0.015  # metres: a cube in the hand this close to its resting height there rests on it
    moved_distance: float = 0.03  # metres: a cube seen this far from where it started has moved
    # A source whose colour covers more than this many times its first frame's pixels in a frame that decides the
    # final state is smeared or drawn twice there (a generated frame's failure, not a scene): unsure. None: off.
    garble_ratio: float | None = None
    tasks: list[str] = field(default_factory=lambda: list(TASKS))

    def __post_init__(self) -> None:
        size = tuple(self.image_size)
        if len(size) != 2 or not all(isinstance(x, int) and x > 0 for x in size):
            raise ValueError(f"image_size {self.image_size}: need (height, width), two positive whole pixels")
        self.image_size = size
        if not isinstance(self.min_pixels, int) or self.min_pixels < 1:
            raise ValueError(f"min_pixels {self.min_pixels}: need a whole number of pixels ≥ 1")
        if not self.tasks:
            raise ValueError("tasks: name at least one of the twin's tasks")
        if self.num_frames < 2 or self.hold_frames < 1 or self.hold_frames > self.num_frames:
            raise ValueError(
                f"num_frames {self.num_frames}, hold_frames {self.hold_frames}: need num_frames ≥ 2 and "
                "1 ≤ hold_frames ≤ num_frames"
            )
        if self.garble_ratio is not None and not (np.isfinite(self.garble_ratio) and self.garble_ratio > 1):
            raise ValueError(f"garble_ratio {self.garble_ratio}: must be a finite ratio > 1 (or None: off)")
        for name in ("margin", "held_radius", "rest_tolerance", "moved_distance"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"{name} {getattr(self, name)}: must be a finite distance ≥ 0 (metres)")
        unknown = [t for t in self.tasks if t not in TASKS]
        if unknown:
            raise ValueError(f"tasks {unknown}: the geometric judge knows the twin's tasks {list(TASKS)}")


def write_geometric_judge(out: str | Path, config: GeometricJudgeConfig, command: str = "") -> Path:
    """A judge folder: ``geometric_judge.json`` (its config, the command and commit that wrote it); ``judge-eval
    --card`` then measures it and writes its card."""
    from echoarena.provenance import git_commit

    out = Path(out)
    for f in ("config.json", "ensemble.json"):
        if (out / f).is_file():
            raise ValueError(
                f"--out {out}: a trained judge or an ensemble is there ({f}); give this judge its own folder"
            )
    out.mkdir(parents=True, exist_ok=True)
    record = {"config": asdict(config), "command": command, "commit": git_commit()}
    (out / GEOMETRIC_FILE).write_text(json.dumps(record, indent=2) + "\n")
    return out / GEOMETRIC_FILE


def write_geometric_card(folder: str | Path, evaluation: dict) -> Path:
    """The geometric judge's card: what it reads, the command that wrote it and its measured agreement
    (``judge_eval.json``) with the twin's outcome on held-out episodes, as rendered and as world models replay them."""
    from echoarena.judge.card import dataset_origin, evaluation_section

    d = Path(folder)
    rec = json.loads((d / GEOMETRIC_FILE).read_text())
    c = rec["config"]
    old_card = (d / "README.md").read_text() if (d / "README.md").is_file() else ""
    text = "\n".join(
        [
            "# Geometric twin judge",
            "",
            f"No weights. Reads the episode's first frame and {c['num_frames']} more of the `{c['camera']}` view "
            f"({c['image_size'][0]}×{c['image_size'][1]}), spread over it, and its commanded joints: each task object "
            "is segmented by its colour (the twin's palette; the target by its lit hue), its largest blob "
            "back-projected through the twin's camera calibration onto the plane it rests on, and the twin rubric's "
            "own tests applied to those positions — the plate, the target and a stack's base where the first (real) "
            f"frame shows them. A stage holds once its test holds in {c['hold_frames']} consecutive read frames; "
            f"success is the final state, as in the twin: the last {c['hold_frames']} read frames that show each "
            f"source. A cube whose line of sight passes within {c['held_radius']} m of a closed gripper's tool point "
            "(Pinocchio FK of the commands) is in the hand, and rests only if the hand is within "
            f"{c['rest_tolerance']} m of its resting height; one still in the closed hand at the end is not released. "
            f"It says `unsure` where the deciding distance is within {c['margin']} m of the rubric's threshold or a "
            f"source is seen (at least {c['min_pixels']} px) in fewer than {c['hold_frames']} read frames"
            + (
                f", or its colour covers more than {c['garble_ratio']}× its first frame's pixels in a frame that "
                "decides (smeared or drawn twice: a generated frame's failure)"
                if c.get("garble_ratio")
                else ""
            )
            + ". It reads "
            "no simulator state, so it judges the twin's rendered frames and any world model's generated ones the "
            "same way; it "
            "knows only the twin's tasks and colours.",
            "",
            "## How it was made",
            "",
            f"- Command: `{rec.get('command') or 'echoarena judge-geometric'}`; commit {rec.get('commit') or '?'}",
            f"- Config: `{json.dumps(c)}`",
            "",
            *evaluation_section(d, evaluation, True, lambda root: dataset_origin(root, old_card)),
            "",
            "Measured by `echoarena judge-eval`; `judge_eval.json` holds the numbers.",
            "",
        ]
    )
    (d / "README.md").write_text(text)
    return d / "README.md"


def read_positions(n_frames: int, k: int) -> np.ndarray:
    """The frames a geometric judge reads of an episode of ``n_frames``: the first observation — a real frame in any
    arena, so where the objects start (and the plate and target stay) is read off a rendered one — and the ``k`` a
    frame judge reads (``frame_positions``), the last included."""
    from echoarena.judge.model import frame_positions

    return np.unique(np.r_[0, frame_positions(n_frames, k)])


def components(mask: np.ndarray) -> np.ndarray:
    """4-connected component labels of bool masks [..., H, W] (0 = background; a label is its smallest pixel index
    + 1), by propagating the minimum label to neighbours until nothing changes: vectorised over the leading axes,
    and no dependency beyond numpy."""
    H, W = mask.shape[-2:]
    big = H * W + 1
    lab = np.where(mask, np.arange(1, H * W + 1).reshape(H, W), big)
    while True:
        n = lab.copy()
        n[..., 1:, :] = np.minimum(n[..., 1:, :], lab[..., :-1, :])
        n[..., :-1, :] = np.minimum(n[..., :-1, :], lab[..., 1:, :])
        n[..., :, 1:] = np.minimum(n[..., :, 1:], lab[..., :, :-1])
        n[..., :, :-1] = np.minimum(n[..., :, :-1], lab[..., :, 1:])
        n = np.where(mask, n, big)
        if np.array_equal(n, lab):
            return np.where(mask, lab, 0)
        lab = n


def largest_blob(mask: np.ndarray, off_top: bool = False) -> np.ndarray:
    """The largest 4-connected component of a bool mask [H, W] (``off_top``: of those not touching the image's top
    edge, where the arm enters the side view at rest — it is white like the plate)."""
    lab = components(mask)
    ids, counts = np.unique(lab[lab > 0], return_counts=True)
    if off_top and len(ids):
        keep = ~np.isin(ids, np.unique(lab[0]))
        ids, counts = ids[keep], counts[keep]
    if not len(ids):
        return np.zeros_like(mask)
    return lab == ids[np.argmax(counts)]


# The judge's palette: the twin's (``twin/colours.py``), except the target, whose lit face shows a hue of about 44°
# at 128² — outside the shared palette's 18–36°, which finds only its shadowed part (a 4–6 cm error in its centre);
# no task that shows the target has a yellow cube, whose hue that is.
JUDGE_COLOURS = {**COLOURS, "target": {"hue": [(18, 50)], "sat": 0.6, "val": 0.45}}


def _mask(frames: np.ndarray, name: str, hsv: np.ndarray) -> np.ndarray:
    return colour_mask(frames, name, hsv=hsv, palette=JUDGE_COLOURS)


def _on_plane(us: np.ndarray, vs: np.ndarray, z: float, calib: dict) -> np.ndarray:
    """[M, 3]: where the lines of sight through pixel centres (``us``, ``vs``) meet the plane at height ``z`` (NaN
    where they do not, in front of the camera)."""
    K = np.asarray(calib["K"])
    T = np.asarray(calib["T_cam_base"])
    R, t = T[:3, :3], T[:3, 3]
    cam = -R.T @ t
    uv1 = np.stack([us + 0.5, vs + 0.5, np.ones(len(us))], 0)
    d = (R.T @ np.linalg.solve(K, uv1)).T  # [M, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z - cam[2]) / d[:, 2]
    p = cam + s[:, None] * d
    p[~(s > 0)] = np.nan
    return p


def _disc_centre(blob: np.ndarray, z: float, radius: float | None, calib: dict) -> np.ndarray:
    """The centre of a disc of known ``radius`` lying at height ``z`` from its blob [H, W]: the mean of its pixels on
    the plane, or — where the frame's edge cuts the disc, which biases that mean inward — the known-radius circle
    through its visible rim (pixels on the image's edge are not rim)."""
    H, W = blob.shape
    vs, us = np.nonzero(blob)
    centre = np.nanmean(_on_plane(us, vs, z, calib), axis=0)
    if radius is None or not (vs.min() == 0 or us.min() == 0 or vs.max() == H - 1 or us.max() == W - 1):
        return centre
    inner = np.zeros_like(blob)
    inner[1:-1, 1:-1] = blob[1:-1, 1:-1] & blob[:-2, 1:-1] & blob[2:, 1:-1] & blob[1:-1, :-2] & blob[1:-1, 2:]
    rim = blob & ~inner
    rim[0, :] = rim[-1, :] = rim[:, 0] = rim[:, -1] = False
    rv, ru = np.nonzero(rim)
    p = _on_plane(ru, rv, z, calib)[:, :2]
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 8:
        return centre
    c = centre[:2].copy()
    for _ in range(50):  # the fixed point of the known-radius circle fit
        d = c - p
        n = np.linalg.norm(d, axis=1, keepdims=True)
        c_new = (p + radius * d / np.maximum(n, 1e-9)).mean(axis=0)
        if np.linalg.norm(c_new - c) < 1e-5:
            c = c_new
            break
        c = c_new
    return np.array([c[0], c[1], z])


def _positions(
    frames: np.ndarray, heights: dict[str, float], calib: dict, min_pixels: int, fixed: bool = False
) -> dict[str, np.ndarray]:
    """{object: [T, 3]}: where each object's largest blob of its colour in each frame lies on the horizontal plane
    at the height ``heights`` gives it (NaN where fewer than ``min_pixels`` show). A cube: its centroid's line of
    sight there. ``fixed`` (the plate and target, read in the first frame): the mean of the blob's pixels on that
    plane — a disc cut by the frame's edge fitted by its rim — leaving out blobs that touch the image's top."""
    hsv = rgb_to_hsv(frames)
    out = {}
    for n, z in heights.items():
        m = _mask(frames, n, hsv)  # [T, H, W]
        pos = np.full((len(frames), 3), np.nan)
        for i, mi in enumerate(m):
            if mi.sum() < min_pixels:
                continue
            blob = largest_blob(mi, off_top=fixed)
            if blob.sum() < min_pixels:
                continue
            if fixed:
                pos[i] = _disc_centre(blob, z, PLATE_RADIUS if n == "plate" else None, calib)
            else:
                vs, us = np.nonzero(blob)
                pos[i] = _on_plane(np.array([us.mean()]), np.array([vs.mean()]), z, calib)[0]
        out[n] = pos
    return out


class GeometricJudge:
    """Verdicts ``{"success", "unsure", "p_success", "stages", "partial_credit"}`` from colour and geometry."""

    def __init__(self, config: GeometricJudgeConfig, path: str = ""):
        from echoarena import robots
        from echoarena.kinematics import Kinematics
        from echoarena.twin.calibration import twin_calibration

        self.config = config
        self.path = path
        self.tasks = list(config.tasks)
        self.cameras = [config.camera]
        self.stages = list(STAGES)
        calib = twin_calibration(config.image_size)
        if config.camera not in calib:
            raise ValueError(f"camera {config.camera!r}: the twin's calibrated fixed cameras are {list(calib)}")
        self.calib = calib[config.camera]
        T = np.asarray(self.calib["T_cam_base"])
        self.camera_position = -T[:3, :3].T @ T[:3, 3]
        self.kin = Kinematics.for_embodiment(robots.get("panda"))
        self.threshold = 0.5  # the leaderboard's report names a judge's band; this one abstains by geometry

    @classmethod
    def from_pretrained(cls, path: str | Path) -> GeometricJudge:
        path = Path(path)
        f = path / GEOMETRIC_FILE
        if not f.is_file():
            raise FileNotFoundError(f"--judge {path}: no {GEOMETRIC_FILE} there (`echoarena judge-geometric`)")
        try:
            cfg = GeometricJudgeConfig(**json.loads(f.read_text())["config"])
        except (TypeError, ValueError, KeyError) as e:
            raise ValueError(f"{f}: {e}") from None
        return cls(cfg, str(path))

    reads_commands = True

    @property
    def image_size(self) -> tuple[int, int]:
        return self.config.image_size

    def steps_read(self, spec, episode_steps: int) -> list[int]:
        return read_positions(episode_steps + 1, self.config.num_frames).tolist()

    def judge(self, episodes: list[tuple], batch: int = 32) -> list[dict]:
        """``episodes``: (camera → frames in time order, task, the commanded joints [steps, 8]) each → one verdict
        each (``batch`` is the trained judges' and ignored: nothing here is batched)."""
        return [self.judge_one(*ep) if len(ep) > 2 else self._needs_commands() for ep in episodes]

    def _needs_commands(self):
        raise ValueError(
            f"the judge {self.path or ''} reads each episode's commanded joints: pass (frames, task, commands)"
        )

    def judge_one(self, frames: dict, task: str, commands) -> dict:
        from echoarena.judge.inference import rendered_at

        if task not in self.tasks:
            raise ValueError(f"task {task!r}: this judge knows {self.tasks}")
        cam = self.config.camera
        if cam not in frames:
            raise ValueError(f"frames: missing camera {cam!r}; the judge reads it")
        cfg, spec = self.config, TASKS[task]
        n = len(frames[cam])
        pos = read_positions(n, cfg.num_frames)
        clip = np.stack([np.asarray(rendered_at(frames[cam], int(i), cam)) for i in pos])
        if clip.shape[1:] != (*cfg.image_size, 3):
            raise ValueError(f"frames[{cam!r}] are {clip.shape[1:]}; the judge reads {cfg.image_size} RGB")
        commands = np.asarray(commands, np.float64)
        if commands.ndim != 2 or commands.shape[1] != 8 or len(commands) < n - 1:
            raise ValueError(f"commands {commands.shape}: need [steps ≥ {n - 1}, 8] (the Panda's 7 joints and gripper)")
        # Frame i shows the state after command i − 1 (frame 0: before the first).
        cmd = commands[np.clip(pos - 1, 0, len(commands) - 1)]
        tcp = self.kin.fk_all(cmd, check=False)[:, 0, :3, 3]
        gripper_closed = cmd[:, 7] < 0.5
        gripper_closed[pos == 0] = False

        dst = spec.destination
        heights = {n: REST_Z.get(n, CUBE_HALF) for n in dict.fromkeys([*spec.sources, dst])}
        seen = _positions(clip, heights, self.calib, cfg.min_pixels)
        garbled = {s: np.zeros(len(pos), bool) for s in spec.sources}
        if cfg.garble_ratio is not None:
            hsv = rgb_to_hsv(clip)
            for src in spec.sources:  # each source's colour area against the first (real) frame's
                area = _mask(clip, src, hsv).sum(axis=(1, 2))
                if area[0] >= cfg.min_pixels:
                    garbled[src] = area > cfg.garble_ratio * area[0]
        if spec.kind != "push":  # where each source would rest on its destination: on the plate, or a cube higher
            z_on = PLATE_TOP + CUBE_HALF if spec.kind == "place" else 3 * CUBE_HALF
            onto = _positions(clip, dict.fromkeys(spec.sources, z_on), self.calib, cfg.min_pixels)
        if dst in ("plate", "target"):
            # Fixed to the table, and the first frame is always a real one: read it there, leaving out blobs that
            # touch the image's top (the arm, white like the plate, enters from it); where the arm hides it then, the
            # median of the frames that show it.
            first = _positions(clip[:1], {dst: heights[dst]}, self.calib, cfg.min_pixels, fixed=True)[dst]
            shown = seen[dst][np.isfinite(seen[dst]).all(axis=1)]
            ref = first[0] if np.isfinite(first[0]).all() else np.median(shown, axis=0) if len(shown) else first[0]
            seen[dst] = np.repeat(ref[None], len(pos), axis=0)
        elif np.isfinite(seen[dst][0]).all():
            # A cube to stack on: where the first frame shows it, until it is seen moved (knocked or carried) —
            # a cube set on top hides part of it, which shifts its visible centroid by 1–2 cm, as much as the
            # rubric's whole tolerance (1.1 cube half-sizes).
            q = seen[dst]
            moved = np.hypot(*(q[:, :2] - q[0, :2]).T) > cfg.moved_distance
            seen[dst] = np.where(moved[:, None], q, q[:1])
        near, on, dist_on = [], [], []
        for s in spec.sources:
            p, q = seen[s], seen[dst]
            dxy = np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1])
            if spec.kind == "push":  # inside the target square (the rubric's axis-aligned test), on the table
                d_on, thr = np.maximum(np.abs(p[:, 0] - q[:, 0]), np.abs(p[:, 1] - q[:, 1])), TARGET_HALF
                reach = TARGET_HALF + 0.04
            else:
                # Resting on the destination: where its line of sight meets the plane it would rest on there. In
                # the hand — the gripper closed and that line passing through its tool point — it is where the tool
                # point is, and rests only if the hand holds it at that height (the rubric tests the cube's
                # position, not the gripper: a cube set down and not yet let go counts).
                rest = PLATE_TOP + CUBE_HALF if spec.kind == "place" else 3 * CUBE_HALF
                on_plane = onto[s]
                held = gripper_closed & (_ray_distance(self.camera_position, p, tcp) < cfg.held_radius)
                at = np.where(held[:, None], _closest_on_ray(self.camera_position, p, tcp), on_plane)
                lifted = held & (np.abs(tcp[:, 2] - rest) > cfg.rest_tolerance)
                d = np.hypot(at[:, 0] - q[:, 0], at[:, 1] - q[:, 1])
                d_on = np.where(lifted, np.inf, d)
                if held[-1]:  # still in the closed hand when the episode ends: not released, as the rubric asks
                    d_on[-1] = np.inf
                thr = PLATE_RADIUS - 0.01 if spec.kind == "place" else 1.1 * CUBE_HALF
                reach = PLATE_RADIUS if spec.kind == "place" else 0.04
            dist_on.append((d_on, thr))  # NaN where the source is not seen
            near.append(np.nan_to_num(dxy, nan=np.inf) < reach)
            on.append(np.nan_to_num(d_on, nan=np.inf) < thr)
        return self._verdict(spec, seen, tcp, gripper_closed, near, on, dist_on, garbled)

    def _verdict(self, spec, seen, tcp, closed, near, on, dist_on, garbled) -> dict:
        cfg = self.config
        k = cfg.hold_frames
        src0 = np.stack([seen[s][0] for s in spec.sources])  # where frame 0 shows the sources
        reach = any(
            _held_for(np.hypot(tcp[:, 0] - p[0], tcp[:, 1] - p[1]) < 0.05, 1) for p in src0 if np.isfinite(p).all()
        )
        moved = any(
            _held_for(np.nan_to_num(np.hypot(*(seen[s][:, :2] - src0[j, :2]).T), nan=0) > cfg.moved_distance, k)
            for j, s in enumerate(spec.sources)
        )
        grasp = reach and moved
        reach_dst = all(_held_for(x, k) for x in near)
        # The final state decides, as the twin's does: each source's deciding distance is the largest over the last
        # ``hold_frames`` read frames that show it (a cube the arm hides at the end is where it was last seen).
        final, smeared = [], False
        for s, (d, _) in zip(spec.sources, dist_on, strict=True):
            shown = np.nonzero(np.isfinite(d) | np.isposinf(d))[0][-k:]
            final.append(float(d[shown].max()) if len(shown) >= k else np.nan)
            smeared |= bool(garbled[s][shown].any())
        complete = all(np.isfinite(f) and f < thr for f, (_, thr) in zip(final, dist_on, strict=True))
        # Unsure: a source seen in fewer than ``hold_frames`` read frames, or a deciding distance within the margin
        # of its threshold.
        unseen = any(np.isnan(f) for f in final)
        close = any(abs(f - thr) < cfg.margin for f, (_, thr) in zip(final, dist_on, strict=True) if np.isfinite(f))
        unsure = bool(close or unseen or smeared)
        stages = {"reach_source": reach, "grasp": grasp, "reach_destination": reach_dst, "complete": complete}
        # The weakest source decides: its distance past (or short of) its threshold; one not seen leans to failure.
        margin = max((f - thr) if not np.isnan(f) else cfg.margin for f, (_, thr) in zip(final, dist_on, strict=True))
        p = float(1 / (1 + np.exp(np.clip(margin, -1, 1) / 0.01)))  # a soft p(success) for reports
        return {
            "judge": "geometric",
            "success": None if unsure else bool(complete),
            "unsure": unsure,
            "p_success": round(p, 4),
            "stages": {s: float(v) for s, v in stages.items()},
            "partial_credit": sum(stages.values()) / len(STAGES),
            # metres past (> 0) or short of (< 0) the rubric's threshold, for the weakest source at the end
            "margin_m": round(float(np.clip(margin, -1, 1)), 4),
        }


def _ray_distance(origin: np.ndarray, through: np.ndarray, points: np.ndarray) -> np.ndarray:
    """[T]: how far each of ``points`` [T, 3] lies from the line from ``origin`` through ``through`` [T, 3] (NaN where
    ``through`` is)."""
    d = through - origin
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    w = points - origin
    return np.linalg.norm(w - (w * d).sum(1, keepdims=True) * d, axis=1)


def _closest_on_ray(origin: np.ndarray, through: np.ndarray, points: np.ndarray) -> np.ndarray:
    """[T, 3]: the point of the line from ``origin`` through ``through`` nearest each of ``points``."""
    d = through - origin
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return origin + ((points - origin) * d).sum(1, keepdims=True) * d


def _held_for(x: np.ndarray, k: int) -> bool:
    """Whether ``x`` is true in ``k`` consecutive entries somewhere."""
    run = 0
    for v in x:
        run = run + 1 if v else 0
        if run >= k:
            return True
    return False
