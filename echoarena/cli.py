"""The ``echoarena`` command line. Each subcommand's ``--help`` says what it does."""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 96x96, got {text!r}") from None
    return h, w


def _ratio(text: str) -> float | None:
    if text.lower() == "natural":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1] or 'natural', got {text!r}") from None


def cmd_robots(args: argparse.Namespace) -> int:
    from echoarena import robots

    for name in robots.names():
        e = robots.get(name)
        arms = "; ".join(
            f"{a.side}: {len(a.joints)} joints → {a.ee_frame}" + (" + gripper" if a.gripper else "") for a in e.arms
        )
        print(
            f"{name}\t{e.action_dim}-d action ({arms}); cameras {', '.join(e.cameras) or '-'}; "
            f"{e.control_hz:g} Hz — {e.description}"
        )
    return 0


def cmd_twin_tasks(args: argparse.Namespace) -> int:
    from echoarena.twin.tasks import TASKS

    for t in TASKS.values():
        print(f"{t.name}\t{t.instruction}\t({t.episode_steps} steps, rubric {t.rubric})")
    if args.sizes:
        from echoarena.twin.object_sizes import measure_object_sizes

        sizes = measure_object_sizes(list(TASKS), list(range(args.sizes)))
        print(f"\nobject span in pixels (shorter side of its mask's bounding box) over seeds 0…{args.sizes - 1}:")
        print("task\tcamera\tobject\tmin\tmedian\tat the frame's edge")
        for o in sizes:
            print(f"{o.task}\t{o.camera}\t{o.obj}\t{o.min}\t{o.median:g}\t{o.edge_share:.0%}")
    return 0


def cmd_twin_generate(args: argparse.Namespace) -> int:
    from echoarena.twin.generate import GenerateConfig, generate
    from echoarena.twin.tasks import TASKS

    if args.task_agnostic:
        tasks: tuple[str, ...] = ()
    elif not args.task:
        raise ValueError("--task is required (a task name, a comma-separated list, or 'all'), or pass --task-agnostic")
    else:
        tasks = tuple(TASKS) if args.task == "all" else tuple(t.strip() for t in args.task.split(",") if t.strip())
    cfg = GenerateConfig(
        tasks=tasks,
        episodes=args.episodes,
        out=Path(args.out),
        success_ratio=args.success_ratio,
        seed=args.seed,
        workers=args.workers,
        image_size=args.image_size,
        task_agnostic=args.task_agnostic,
    )
    summary = generate(cfg, progress=not args.quiet)
    print(json.dumps(summary, indent=1))
    return 0


def cmd_data_info(args: argparse.Namespace) -> int:
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    ds = LeRobotV3Dataset(args.dataset)
    succ = [bool(r.get("success")) for r in ds.episodes]
    print(
        json.dumps(
            {
                "root": str(ds.root),
                "episodes": len(ds),
                "frames": ds.num_frames,
                "fps": ds.fps,
                "cameras": ds.cameras,
                "tasks": ds.tasks,
                "success_rate": sum(succ) / len(succ) if succ else None,
                "features": {k: f["shape"] for k, f in ds.info["features"].items()},
            },
            indent=1,
        )
    )
    if args.verify:
        for i in range(len(ds)):
            ds.arrays(i)
            for c in ds.cameras:
                ds.video(i, c)
        print(f"verified: all {len(ds)} episodes decode, with as many frames as their metadata says")
    return 0


def cmd_train_vae(args: argparse.Namespace) -> int:
    from echoarena.wm.vae import TwinVAEConfig, train_vae

    shape = [k for k in ("downsample", "latent_channels", "width", "layers_per_block") if getattr(args, k) is not None]
    if args.init and shape:
        raise ValueError(f"--{shape[0].replace('_', '-')}: the --init VAE fixes the codec's shape; drop one of the two")
    if args.decoder_only and not args.init:
        raise ValueError("--decoder-only: needs --init (the VAE whose encoder stays as it is)")
    cfg = TwinVAEConfig(
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        max_minutes=args.max_minutes,
        stop_after=args.stop_after,
        object_weight=args.object_weight,
        init=args.init,
        decoder_only=args.decoder_only,
        latent_noise=args.latent_noise,
        **{
            k: getattr(args, k)
            for k in ("downsample", "latent_channels", "width", "layers_per_block")
            if getattr(args, k) is not None  # the codec's shape: TwinVAEConfig's defaults unless given
        },
    )
    command = "echoarena " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    metrics = train_vae(args.data, args.out, cfg, progress=not args.quiet, command=command)
    print(json.dumps(metrics, indent=1))
    return 0


def cmd_vae_eval(args: argparse.Namespace) -> int:
    from echoarena.wm.vae import codec_card, evaluate_vae

    for vae in args.vae:
        result = evaluate_vae(vae, args.data, every=args.every)
        print(json.dumps(result))
        if args.card:
            (Path(vae) / "README.md").write_text(codec_card(vae, result))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from echoarena.wm.train import TrainConfig, train

    cfg = TrainConfig(
        data=args.data,
        out=args.out,
        vae=args.vae,
        preset=args.preset,
        stage=args.stage,
        interface=args.interface,
        init=args.init,
        val_data=args.val_data or [],
        embodiment=args.embodiment,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        object_weight=args.object_weight,
        concat_condition=args.concat_condition,
        patch_size=args.patch_size,
        cond_noise=args.cond_noise,
        anchor=args.anchor,
        pushforward=args.pushforward,
        prediction_type=args.prediction_type,
        residual=args.residual,
        context_frames=args.context_frames,
        ee_maps=args.ee_maps,
        ckpt_every=args.ckpt_every,
        val_every=args.ckpt_every,
        cache=args.cache,
        resume_from=args.resume_from,
    )
    command = "echoarena " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    last = train(cfg, progress=not args.quiet, max_minutes=args.max_minutes, command=command)
    print(json.dumps(last))
    return 0


def cmd_fidelity(args: argparse.Namespace) -> int:
    from echoarena.wm.fidelity import FidelityConfig, run_fidelity

    cfg = FidelityConfig(
        model=args.model,
        data=args.data,
        out=args.out,
        rounds=args.rounds,
        episodes=args.episodes,
        sampler=args.sampler,
        steps=args.steps,
        strength=args.strength,
        cond_noise_level=args.cond_noise_level,
        seed=args.seed,
        batch_size=args.batch_size,
        summary_only=args.summary_only,
        still=args.still,
    )
    command = "echoarena " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    report = run_fidelity(cfg, progress=not args.quiet, update_card_=args.card, command=command)
    print(json.dumps(report["summary"], indent=1))
    return 0


def cmd_policies(args: argparse.Namespace) -> int:
    from policies import registry

    for name in registry.names():
        spec, desc = registry.make(name).spec, registry.REFERENCE[name].description
        size = f"{spec.image_size[0]}x{spec.image_size[1]}"
        views = ",".join(spec.views)
        print(f"{name}\t{spec.family}, H={spec.horizon}, f={spec.frames}, {views} {size}, {spec.embodiment} — {desc}")
    return 0


def cmd_rollout(args: argparse.Namespace) -> int:
    from echoarena.rollout import RolloutConfig, rollout

    cfg = RolloutConfig(
        policy=args.policy,
        task=args.task,
        env=args.env,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        model=args.model,
        steps=args.steps,
        frame_every=args.frame_every,
        sampler=args.sampler,
        batch=args.batch,
        lerobot=args.lerobot,
    )
    for line in rollout(cfg):
        print(line, flush=True)
    return 0


def cmd_train_policy(args: argparse.Namespace) -> int:
    from policies.train_policy import PolicyTrainConfig, train_policy

    try:
        save_at = [int(x) for x in args.save_at.split(",")] if args.save_at else []
    except ValueError:
        raise ValueError(
            f"--save-at {args.save_at!r}: give whole step counts separated by commas, e.g. 300,1500"
        ) from None
    cfg = PolicyTrainConfig(
        family=args.family,
        data=args.data,
        out=args.out,
        steps=args.steps,
        save_at=save_at,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        all_episodes=args.all_episodes,
        hidden=args.hidden,
        shift=args.shift,
        pool=args.pool,
        downsample=args.downsample,
        state_steps=args.state_steps,
        backbone=args.backbone,
        vision_init=args.vision_init,
        ckpt_every=args.ckpt_every,
    )
    command = "echoarena " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    out = train_policy(cfg, progress=not args.quiet, command=command, max_minutes=args.max_minutes)
    print(json.dumps(out, indent=1))
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from api.service import ServiceConfig, create_app
    from echoarena.wm.world_model import WorldModel
    from storage import EpisodeIndex

    paths = args.model or [None]
    models = {}
    for p in paths:
        wm = WorldModel.from_pretrained(p)
        mid = Path(wm.path).name if Path(wm.path).name != "model" else Path(wm.path).parent.name
        if mid in models:
            raise ValueError(f"--model {p}: two models would share the id {mid!r}; rename one folder")
        models[mid] = wm
    cfg = ServiceConfig(
        store=args.store,
        steps=args.steps,
        sampler=args.sampler,
        max_batch=args.max_batch,
        max_wait_s=args.max_wait_ms / 1000,
        session_ttl_s=args.session_ttl,
    )
    from storage.reconcile import StoreLock, reconcile

    lock = StoreLock(args.store)  # one service per store, for the process's lifetime (the kernel drops it at exit)
    index = EpisodeIndex(Path(args.store) / "index.sqlite")
    for r in reconcile(index):  # episodes a killed server left "running": made true to their files
        print(f"reconciled episode {r['id']}: {r['status']} ({r.get('reason') or str(r.get('rounds')) + ' rounds'})")
    if args.create_key:
        key = index.create_key(args.create_key)
        if args.key_file:
            Path(args.key_file).write_text(key + "\n")
            os.chmod(args.key_file, 0o600)
            print(f"API key for {args.create_key!r} written to {args.key_file}", flush=True)
        else:
            print(f"API key for {args.create_key!r}: {key}", flush=True)
    boards = {}
    for d in args.leaderboard or []:
        if not (Path(d) / "config.json").is_file():
            raise ValueError(f"--leaderboard {d}: not a leaderboard output folder (no config.json)")
        boards[Path(d).resolve().name] = Path(d)
    app = create_app(models, cfg, index=index, leaderboards=boards)
    print(f"serving {sorted(models)} on http://{args.host}:{args.port} (OpenAPI page: /docs)", flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning" if args.quiet else "info")
    lock.release()
    return 0


def cmd_keys(args: argparse.Namespace) -> int:
    from storage import EpisodeIndex

    index = EpisodeIndex(Path(args.store) / "index.sqlite")
    if args.keys_command == "create":
        print(index.create_key(args.name))
    else:
        if not index.revoke_key(args.key):
            raise ValueError("that key is not in this store (or is revoked already)")
        print("revoked")
    return 0


def cmd_train_judge(args: argparse.Namespace) -> int:
    from echoarena.judge import JudgeTrainConfig, train_judge

    cfg = JudgeTrainConfig(
        data=args.data,
        val_data=args.val_data,
        out=args.out,
        vae=args.vae,
        steps=args.steps,
        batch_size=args.batch_size,
        seed=args.seed,
        target_accuracy=args.target_accuracy,
        world_models=args.world_model,
        replay_data=args.replay_data,
    )
    r = train_judge(cfg, progress=not args.quiet, command="echoarena " + shlex.join(sys.argv[1:]))
    print(json.dumps({"out": args.out, "wall_s": r["wall_s"], **r["metrics"]}, indent=2))
    return 0


def cmd_judge_eval(args: argparse.Namespace) -> int:
    from echoarena.judge import FrameJudge, evaluate_judge

    r = evaluate_judge(FrameJudge.from_pretrained(args.judge), args.data, args.world_model)
    text = json.dumps(r, indent=2)
    out = Path(args.out) if args.out else (Path(args.judge) / "judge_eval.json" if args.card else None)
    if out:
        out.write_text(text + "\n")
    if args.card:
        from echoarena.judge import write_card

        train_cmd = json.loads((Path(args.judge) / "judge.json").read_text()).get("command", "echoarena train-judge")
        print(f"card: {write_card(args.judge, r, train_cmd)}")
    print(text)
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from echoarena.leaderboard import LeaderboardConfig, run_leaderboard

    cfg = LeaderboardConfig.from_file(args.config)
    for k in ("backend", "workers", "judge"):
        if getattr(args, k) is not None:
            setattr(cfg, k, getattr(args, k))
    cfg.__post_init__()
    res = run_leaderboard(cfg, args.out, progress=not args.quiet)
    print(Path(args.out, "report.md").read_text())
    print(
        f"report: {Path(args.out, 'report.html')}  results: {Path(args.out, 'results.json')}  "
        f"episodes: {Path(args.out, 'mcap')}/ ({res['rows']} in the store)"
    )
    return 0


def cmd_evaluation(args: argparse.Namespace) -> int:
    from echoarena.evaluation import write_evaluation

    write_evaluation(args.run, args.out)
    print(f"wrote {args.out}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from echoarena.demo import run_demo

    run_demo(Path(args.out), episodes=args.episodes, task=args.task)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="echoarena",
        description="EchoArena: rank robot policies in a joint-action-conditioned video world model. "
        "The built-in MuJoCo twin supplies ground truth and training data.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser(
        "demo",
        help="run the main job on the embedded default and say where its output went",
        description="Starts the service with the shipped twin world model, runs a small leaderboard through it in "
        "closed loop (three reference policies, one task, a few episodes each, twin ground truth beside), prints "
        "the table and names the report and the MCAP files.",
    )
    s.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    s.add_argument("--episodes", type=int, default=4, help="episodes per policy in each environment (default 4)")
    s.add_argument("--task", default="push_blue_target", help="twin task (default push_blue_target)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser(
        "robots",
        help="list the registered embodiments and their action layouts",
        description="Embodiments from example-robot-data (Panda, UR5, SO-101, Baxter dual-arm).",
    )
    s.set_defaults(func=cmd_robots)

    twin = sub.add_parser(
        "twin",
        help="the MuJoCo twin: list tasks, generate datasets",
        description="The built-in MuJoCo twin of the scene.",
    )
    tsub = twin.add_subparsers(dest="twin_command", required=True, metavar="SUBCOMMAND")
    s = tsub.add_parser(
        "tasks",
        help="list the twin's tasks (name first, then the instruction)",
        description="One line per task: name, instruction, episode length and rubric.",
    )
    s.add_argument(
        "--sizes",
        type=int,
        default=0,
        metavar="N",
        help="also measure how many pixels each task object spans in the side view (scenes of seeds 0…N-1, at "
        "the start) and the wrist view (as the expert's tool approaches it)",
    )
    s.set_defaults(func=cmd_twin_tasks)
    s = tsub.add_parser(
        "generate",
        help="generate a LeRobot v3.0 dataset of twin episodes (balanced success/failure or play)",
        description="Run scripted experts in the twin, in parallel over processes, and write a LeRobot v3.0 "
        "dataset with per-episode success and partial credit. Re-running the same command resumes.",
    )
    s.add_argument("--task", help="task name, comma-separated names, or 'all' (see `echoarena twin tasks`)")
    s.add_argument(
        "--task-agnostic",
        action="store_true",
        help="record task-agnostic random motions (pre-training data) instead of task episodes",
    )
    s.add_argument("--episodes", type=int, required=True, help="episodes per task")
    s.add_argument(
        "--success-ratio",
        type=_ratio,
        default=0.5,
        help="fraction of successful episodes (default 0.5, as in the paper), or 'natural'",
    )
    s.add_argument("--seed", type=int, default=0, help="base seed: attempt k uses layout seed SEED+k")
    s.add_argument("--out", required=True, help="dataset folder (created, or resumed if it holds this plan)")
    s.add_argument("--workers", type=int, default=0, help="worker processes (default: one per CPU core)")
    s.add_argument("--image-size", type=_size, default=(128, 128), help="HEIGHTxWIDTH per view (default 128x128)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_twin_generate)

    data = sub.add_parser("data", help="inspect datasets", description="Datasets in the LeRobot v3.0 layout.")
    dsub = data.add_subparsers(dest="data_command", required=True, metavar="SUBCOMMAND")
    s = dsub.add_parser(
        "info",
        help="summarise a dataset folder (and --verify that every video decodes)",
        description="Print a dataset's size, cameras, tasks and success rate.",
    )
    s.add_argument("dataset", help="dataset folder")
    s.add_argument("--verify", action="store_true", help="decode every episode's data and videos")
    s.set_defaults(func=cmd_data_info)

    s = sub.add_parser(
        "train-vae",
        help="train the small twin VAE (diffusers AutoencoderKL) on dataset frames",
        description="Train a small AutoencoderKL on every camera frame of the datasets and write a diffusers folder "
        "with its measured latent scaling factor. Any diffusers VAE folder (e.g. the SDXL VAE) can be used instead.",
    )
    s.add_argument("--data", nargs="+", required=True, help="dataset folder(s)")
    s.add_argument("--out", required=True, help="output folder (a diffusers AutoencoderKL)")
    s.add_argument("--steps", type=int, default=3000, help="optimiser steps (default 3000)")
    s.add_argument("--batch-size", type=int, default=16, help="frames per step (default 16)")
    s.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (one-cycle; default 1e-3)")
    s.add_argument("--seed", type=int, default=3407, help="seed (default 3407)")
    s.add_argument("--max-minutes", type=float, help="stop early after this many minutes")
    s.add_argument(
        "--stop-after",
        type=int,
        help="stop after this many steps of the --steps schedule (replays a run that --max-minutes cut short)",
    )
    s.add_argument(
        "--object-weight", type=float, default=20.0, help="extra loss weight on object pixels (default 20; 0: none)"
    )
    s.add_argument(
        "--downsample", type=int, choices=[2, 4, 8, 16], help="spatial downsampling of the latents (TwinVAEConfig)"
    )
    s.add_argument("--latent-channels", type=int, help="latent channels (TwinVAEConfig)")
    s.add_argument("--width", type=int, help="codec channels at full resolution, doubling per level (TwinVAEConfig)")
    s.add_argument("--layers-per-block", type=int, help="resnet layers per resolution level (TwinVAEConfig)")
    s.add_argument("--init", help="continue from this diffusers VAE folder (its shape replaces the shape flags)")
    s.add_argument(
        "--decoder-only", action="store_true", help="train only the decoder: the latents stay valid for a world model"
    )
    s.add_argument(
        "--latent-noise",
        type=float,
        default=0.0,
        help="largest std of noise added to the scaled latents before decoding (robust decoder; default 0)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train_vae)

    s = sub.add_parser("vae-eval", help="a codec's round trip on held-out frames: PSNR and object IoU")
    s.add_argument("--vae", nargs="+", required=True, help="VAE folder(s), measured on the same frames")
    s.add_argument("--data", nargs="+", required=True, help="held-out dataset folder(s)")
    s.add_argument("--every", type=int, default=5, help="use every k-th frame (default 5)")
    s.add_argument("--card", action="store_true", help="write each VAE's model card (README.md) with the result")
    s.set_defaults(func=cmd_vae_eval)

    s = sub.add_parser(
        "train",
        help="train (or resume) the action-conditioned video DiT: one stage, pretrain or finetune",
        description="DDPM training on VAE latents of 16-frame clips (1 conditioning + 15 predicted frames). "
        "Re-running the same command resumes exactly; the exported model is refreshed in OUT/model at each checkpoint.",
    )
    s.add_argument("--data", nargs="+", required=True, help="training dataset folder(s)")
    s.add_argument("--out", required=True, help="run folder (created, or resumed)")
    s.add_argument("--vae", required=True, help="diffusers VAE folder (from `echoarena train-vae`, or e.g. SDXL's)")
    s.add_argument("--preset", default="twin", help="twin (default), simpler, robotwin or franka_real (Table 1)")
    s.add_argument("--stage", default="finetune", choices=["pretrain", "finetune"], help="lr and steps of this stage")
    s.add_argument(
        "--interface",
        default="joint",
        choices=["joint", "ee_pose", "ee_delta"],
        help="what conditions the frames: joint (default), ee_pose (Ctrl-World), ee_delta (IRASim)",
    )
    s.add_argument("--init", help="start from this run's (or model's) DiT, e.g. the pre-training run")
    s.add_argument("--val-data", nargs="*", help="validation dataset folder(s) (default: hold out 5%% of episodes)")
    s.add_argument("--embodiment", help="registry name (default: the preset's)")
    s.add_argument("--steps", type=int, help="optimiser steps (default: the preset's for the stage)")
    s.add_argument("--batch-size", type=int, help="clips per step (default: the preset's)")
    s.add_argument("--lr", type=float, help="learning rate (default: the preset's for the stage)")
    s.add_argument("--seed", type=int, help="seed (default 3407)")
    s.add_argument(
        "--object-weight",
        type=float,
        help="extra loss weight on latent cells that hold a task object (default: the preset's; 0: plain MSE)",
    )
    s.add_argument(
        "--concat-condition",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also concatenate the clean conditioning latent to every frame's channels (SVD-style; default: the "
        "preset's)",
    )
    s.add_argument(
        "--patch-size",
        type=int,
        help="latent cells per DiT token side (default: the preset's; 1 gives 4x the tokens of 2 and finer detail)",
    )
    s.add_argument(
        "--cond-noise",
        type=float,
        help="noise augmentation of the conditioning frame: largest std of the noise added to its latent, the DiT "
        "told the level (GameNGen, against closed-loop drift; default: the preset's, 0 = off)",
    )
    s.add_argument(
        "--anchor",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="give the DiT the episode's first latent beside every frame, a one-frame memory of the scene (added "
        "with zero weights to an --init model that lacks it; default: the preset's)",
    )
    s.add_argument(
        "--pushforward",
        type=int,
        help="train on conditioning frames the model generated itself over up to K closed-loop rounds (0–4; "
        "default: the preset's, 0 = the true frame)",
    )
    s.add_argument(
        "--prediction-type",
        choices=["epsilon", "v_prediction", "sample"],
        help="what the DiT predicts: the noise (IRASim), the velocity, or the clean frames (sample: x-prediction, "
        "JiT); default: the preset's",
    )
    s.add_argument(
        "--residual",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="diffuse each frame's difference from the last conditioning latent (default: the preset's)",
    )
    s.add_argument(
        "--context-frames",
        type=int,
        help="clean frames that condition a round: the last K frames (1–4; IRASim 1, DIAMOND 4; default: the preset's)",
    )
    s.add_argument(
        "--ee-maps",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="draw the commanded tool-centre point into each calibrated view as a per-frame DiT input (EnerVerse-AC; "
        "the twin's calibration, or the dataset's meta/camera_calibration.json; default: the preset's)",
    )
    s.add_argument("--ckpt-every", type=int, default=200, help="checkpoint and validate every N steps (default 200)")
    s.add_argument("--max-minutes", type=float, help="stop cleanly after this many minutes (resume later)")
    s.add_argument(
        "--resume-from",
        metavar="MODEL",
        help="when OUT has no checkpoint (a new machine), continue this run from a model it exported (e.g. the "
        "committed fp16 one): its step count, EMA weights and normalisation, with a fresh optimiser",
    )
    s.add_argument("--cache", help="latent cache folder (default ~/.cache/echoarena/latents or $ECHOARENA_CACHE)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser(
        "fidelity",
        help="open-loop fidelity of a world model on held-out episodes (PSNR/SSIM vs the repeat-frame baseline)",
        description="Replay held-out episodes' joint actions through the world model from their first frame, "
        "round after round, and score every predicted frame against the recorded one.",
    )
    s.add_argument("--model", default=None, help="world model folder (default: the shipped twin model)")
    s.add_argument("--data", required=True, help="held-out dataset folder")
    s.add_argument("--out", required=True, help="JSON report path (a PNG plot is written beside it)")
    s.add_argument("--rounds", type=int, default=3, help="rounds of 15 frames per episode (default 3)")
    s.add_argument("--episodes", type=int, help="use only the first N episodes")
    s.add_argument("--sampler", default="ddim", help="ddim (default), dpmsolver++ or ddpm")
    s.add_argument("--steps", type=int, default=1, help="sampler steps (default 1: the shipped model's best)")
    s.add_argument(
        "--strength",
        type=float,
        default=1.0,
        help="start from the repeat-frame prediction noised to this fraction of the schedule and run the last "
        "int(steps × strength) steps (default 1: from pure noise)",
    )
    s.add_argument(
        "--cond-noise-level",
        type=float,
        default=0.0,
        help="a model trained with --cond-noise: noise its conditioning latent to this std and tell it so "
        "(default 0: the context as it is)",
    )
    s.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    s.add_argument("--batch-size", type=int, default=8, help="episodes per world-model batch (default 8)")
    s.add_argument("--card", action="store_true", help="write the result into the model's card (README.md)")
    s.add_argument("--summary-only", action="store_true", help="leave the per-episode rows out of the JSON")
    s.add_argument(
        "--still",
        action="store_true",
        help="also roll each episode out with the arm holding still and score it against the first frame (drift)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_fidelity)

    s = sub.add_parser(
        "policies",
        help="list the reference policies and their specs",
        description="The named reference policies for the twin (all act from camera frames).",
    )
    s.set_defaults(func=cmd_policies)

    s = sub.add_parser(
        "rollout",
        help="run a policy in closed loop in the twin or the world model and write the episodes",
        description="Closed-loop episodes: the policy sees frames, returns joint chunks, the environment (the twin's "
        "ground truth, or the world model starting from the twin's first frame) renders what follows.",
    )
    s.add_argument(
        "--policy",
        required=True,
        help="reference policy name (see `echoarena policies`), or a train-policy checkpoint folder",
    )
    s.add_argument("--task", required=True, help="twin task (see `echoarena twin tasks`)")
    s.add_argument("--env", default="twin", choices=["twin", "wm"], help="twin (ground truth) or wm (world model)")
    s.add_argument("--episodes", type=int, default=4, help="episodes (default 4)")
    s.add_argument("--seed", type=int, default=0, help="episode k uses scene seed SEED+k (default 0)")
    s.add_argument("--out", required=True, help="output folder (episodes as a LeRobot v3.0 dataset + summary)")
    s.add_argument("--model", help="world model folder for --env wm (default: the shipped twin model)")
    s.add_argument("--steps", type=int, default=1, help="world-model sampler steps (default 1)")
    s.add_argument("--sampler", default="ddim", help="world-model sampler (default ddim)")
    s.add_argument("--lerobot", action="store_true", help="also write the episodes as a LeRobot v3.0 dataset")
    s.add_argument("--batch", type=int, default=8, help="episodes stepped together (default 8)")
    s.add_argument(
        "--frame-every",
        type=int,
        default=1,
        help="render/decode only every k-th frame (plus those the policy sees) — same results, faster, sparser "
        "MCAP logs (default 1: every frame)",
    )
    s.set_defaults(func=cmd_rollout)

    s = sub.add_parser(
        "train-policy",
        help="behaviour-clone a compact ACT or Diffusion Policy on twin episodes",
        description="Train a small ACT or DP (pixels + commanded joints → 15 joint targets) on a twin dataset's "
        "successful episodes; checkpoints at each --save-at budget give policies of several skill levels.",
    )
    s.add_argument("--family", required=True, choices=["act", "dp"], help="act or dp")
    s.add_argument("--data", nargs="+", required=True, help="twin dataset folder(s)")
    s.add_argument("--out", required=True, help="output folder (one step-N/ checkpoint per budget)")
    s.add_argument("--steps", type=int, default=4000, help="optimiser steps (default 4000)")
    s.add_argument("--save-at", help="comma-separated budgets to save at, e.g. 250,1000,4000")
    s.add_argument("--batch-size", type=int, default=32, help="samples per step (default 32)")
    s.add_argument("--lr", type=float, default=3e-4, help="AdamW learning rate (default 3e-4)")
    s.add_argument("--seed", type=int, default=3407, help="seed (default 3407)")
    s.add_argument("--all-episodes", action="store_true", help="learn from failed episodes too")
    s.add_argument("--hidden", type=int, default=96, help="model width (default 96)")
    s.add_argument("--shift", type=int, default=4, help="random-shift augmentation in pixels (default 4; 0 = off)")
    s.add_argument(
        "--pool",
        choices=["spatial_softmax", "avg"],
        help="DP: image features as spatial-softmax keypoints (default, Chi et al.) or the pooled map",
    )
    s.add_argument("--downsample", type=int, choices=[8, 16], help="DP: vision encoder stride (default 8)")
    s.add_argument("--ckpt-every", type=int, default=500, help="save the resumable state every N steps (default 500)")
    s.add_argument("--max-minutes", type=float, help="stop cleanly after this many minutes (the same command resumes)")
    s.add_argument(
        "--backbone",
        choices=["unet", "transformer"],
        help="DP: the denoiser, a FiLM U-Net (DP-C, default) or a transformer over observation tokens (DP-T)",
    )
    s.add_argument(
        "--state-steps", type=int, help="DP: proprioception steps it sees, 0-2 (default 2; 2 gives it velocity)"
    )
    s.add_argument(
        "--vision-init",
        help="start the vision encoder from this trained policy folder's (e.g. an ACT checkpoint; same width and "
        "stride)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train_policy)

    s = sub.add_parser(
        "serve",
        help="serve world models over HTTP (sessions, stateless rollouts, episode MCAP logs)",
        description="The EchoArena service: policy clients drive the world model in closed loop; every session is "
        "logged to an MCAP episode under --store and indexed. Every route but /healthz needs an API key.",
    )
    s.add_argument("--model", action="append", help="world model folder (repeatable; default: the shipped model)")
    s.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    s.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    s.add_argument("--store", default="out/store", help="episode store: MCAP files and the SQLite index")
    s.add_argument("--steps", type=int, default=1, help="sampler steps per round (default 1: BENCHMARKS.md)")
    s.add_argument("--sampler", default="ddim", help="ddim, dpmsolver++ or ddpm (default ddim)")
    s.add_argument("--max-batch", type=int, default=16, help="sessions batched into one forward (default 16)")
    s.add_argument("--max-wait-ms", type=float, default=20.0, help="longest wait for a batch to fill (default 20)")
    s.add_argument("--session-ttl", type=float, default=900.0, help="seconds an idle session lives (default 900)")
    s.add_argument("--leaderboard", action="append", help="publish a leaderboard output folder (repeatable)")
    s.add_argument("--create-key", metavar="NAME", help="create an API key for NAME at start and print it")
    s.add_argument("--key-file", help="write the created key to this file (mode 600) instead of printing it")
    s.add_argument("--quiet", action="store_true", help="log warnings only")
    s.set_defaults(func=cmd_serve)

    keys = sub.add_parser("keys", help="create or revoke API keys", description="API keys of a store (hashed).")
    ksub = keys.add_subparsers(dest="keys_command", required=True, metavar="SUBCOMMAND")
    s = ksub.add_parser("create", help="create a key for NAME and print it (it is not stored in clear)")
    s.add_argument("name")
    s.add_argument("--store", default="out/store")
    s.set_defaults(func=cmd_keys)
    s = ksub.add_parser("revoke", help="revoke a key")
    s.add_argument("key")
    s.add_argument("--store", default="out/store")
    s.set_defaults(func=cmd_keys)

    s = sub.add_parser(
        "train-judge",
        help="train the frame-reading judge of world-model episodes on twin episodes",
        description="A small classifier of the four rubric stages from frames, trained on twin episodes (stages from "
        "simulator state), with an abstention threshold calibrated on --val-data.",
    )
    s.add_argument("--data", nargs="+", required=True, help="twin task datasets to learn from")
    s.add_argument("--val-data", nargs="+", required=True, help="twin task datasets to calibrate on")
    s.add_argument("--vae", help="the world model's VAE folder: half the training clips pass through it")
    s.add_argument(
        "--world-model",
        nargs="+",
        default=[],
        help="world model folders: half the training clips are their open-loop replays of the training episodes "
        "(each episode through one model in turn, labelled with the twin's outcome), the frames an arena shows",
    )
    s.add_argument(
        "--replay-data",
        nargs="+",
        help="the --data datasets whose episodes are replayed (default: all); leave out the world models' own "
        "training data",
    )
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--steps", type=int, default=800, help="optimiser steps (default 800)")
    s.add_argument("--batch-size", type=int, default=32)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--target-accuracy", type=float, default=0.95, help="of confident verdicts (default 0.95)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_train_judge)

    s = sub.add_parser("judge-eval", help="measure the judge's agreement with ground truth on held-out twin episodes")
    s.add_argument("--judge", required=True, help="judge folder")
    s.add_argument("--data", nargs="+", required=True, help="held-out twin task datasets")
    s.add_argument(
        "--world-model",
        nargs="+",
        default=[],
        help="also score the judge on each world model's open-loop replay of those episodes",
    )
    s.add_argument("--out", help="write the result JSON here")
    s.add_argument("--card", action="store_true", help="write JUDGE/judge_eval.json and the model card README.md")
    s.set_defaults(func=cmd_judge_eval)

    s = sub.add_parser(
        "leaderboard",
        help="rank policies in world models against twin ground truth (resumable batch job)",
        description="Policies × tasks × world models × seeds: twin ground truth, world-model episodes judged from "
        "their frames, success rates with Wilson intervals, Pearson / Spearman / Kendall / MMRV against the twin, "
        "paired A/B; writes OUT/results.json, report.md, report.html and one MCAP per episode. Rerun to resume.",
    )
    s.add_argument("--config", required=True, help="leaderboard TOML (see echoarena/configs/)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--backend", choices=["process", "ray", "inline"], help="override the config's backend")
    s.add_argument("--workers", type=int, help="override the config's worker count")
    s.add_argument("--judge", help="override the config's frame judge folder")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_leaderboard)

    s = sub.add_parser("evaluation", help="write EVALUATION.md from the headline leaderboard run")
    s.add_argument("--run", default="runs/headline", help="the headline leaderboard's output folder")
    s.add_argument("--out", default="EVALUATION.md")
    s.set_defaults(func=cmd_evaluation)

    from storage import inspect as _inspect

    s = sub.add_parser(
        "inspect",
        help="summarise, verify, export or recover an episode MCAP file",
        description="An episode's MCAP file: topics, counts, duration, metadata and judge; --verify checks it; "
        "--export writes a video per camera; --recover salvages every finished round of a file cut short.",
    )
    _inspect.add_arguments(s)
    s.set_defaults(func=_inspect.run)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, KeyError, FileNotFoundError, RuntimeError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        print(f"echoarena: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("echoarena: interrupted; finished episodes are on disk and the same command resumes", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
