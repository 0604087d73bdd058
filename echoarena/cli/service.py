"""``echoarena serve|keys``: the HTTP service over world models, and the API keys of its episode store."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from echoarena.cli.arguments import add_detail_carry, config_from_args


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from api.service import ServiceConfig, create_app
    from echoarena.wm.precision import resolve_precision
    from echoarena.wm.world_model import WorldModel
    from storage import EpisodeIndex

    args.precision = resolve_precision(args.precision, "--precision")  # GET /v1/models reports what it resolved to
    paths = args.model or [None]
    models = {}
    for p in paths:
        wm = WorldModel.from_pretrained(p).with_precision(args.precision).with_detail_carry(args.detail_carry)
        if args.reproject_from != "round":
            wm.with_reproject_from(args.reproject_from)
        mid = Path(wm.path).name if Path(wm.path).name != "model" else Path(wm.path).parent.name
        if mid in models:
            raise ValueError(f"--model {p}: two models would share the id {mid!r}; rename one folder")
        models[mid] = wm
    cfg = config_from_args(ServiceConfig, args, max_wait_s=args.max_wait_ms / 1000, session_ttl_s=args.session_ttl)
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


def register(sub: argparse._SubParsersAction) -> None:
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
    s.add_argument(
        "--precision",
        choices=["fp32", "bf16", "auto"],
        default="fp32",
        help="bf16: the DiT and the codec under CPU autocast (about 2x on a CPU with AMX; GET /v1/models says which); "
        "auto: bf16 where the CPU has AMX, else fp32",
    )
    add_detail_carry(s, "; GET /v1/models says which")
    s.add_argument(
        "--reproject-from",
        choices=["round", "first"],
        default="round",
        help="models trained with --reproject: warp the round's conditioning latent (round, as trained) or the "
        "episode's first observation (first) into each frame's wrist pose; GET /v1/models says which",
    )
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
