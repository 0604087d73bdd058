"""A policy served elsewhere, named by its address: what a lab's own checkpoint behind an openpi server (π0, π0.5)
or an HTTP policy server is to ``rollout --policy`` and a leaderboard's ``policies``.

    ws://HOST:PORT?views=base_0_rgb,wrist_0_rgb&size=224x224&horizon=10     the openpi websocket protocol
    http://HOST:PORT?views=front&horizon=8                                  EchoArena's HTTP policy protocol

The query describes what the server wants (``PolicySpec``): ``views`` (its camera names, in its order; a config's
``camera_map`` maps them onto the world model's), ``size`` (HxW it is sent), ``horizon`` (joint targets per reply),
``frames`` (history per view), ``state`` (``joints`` or ``unified128``), ``format`` (openpi only: ``echoarena`` or
``droid``), ``timeout`` (seconds per reply). The address itself, query included, is the policy's name in results.
The query is not sent: openpi servers serve one policy per port.
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit, urlunsplit

from policies.base import Policy, PolicySpec

__all__ = ["SCHEMES", "is_remote", "remote_policy"]

SCHEMES = ("ws", "wss", "http", "https")
_KEYS = ("views", "size", "horizon", "frames", "state", "format", "timeout", "embodiment")


def is_remote(name: str) -> bool:
    """Whether ``name`` is a policy server's address rather than a policy's name or folder."""
    return urlsplit(name).scheme in SCHEMES and "://" in name


def _spec(name: str, q: dict[str, str]) -> tuple[PolicySpec, str, float]:
    def number(key: str, default: int) -> int:
        try:
            v = int(q.get(key, default))
        except ValueError:
            raise ValueError(f"policy {name!r}: {key}={q[key]!r} is not a whole number") from None
        if v < 1:
            raise ValueError(f"policy {name!r}: {key}={v} must be at least 1")
        return v

    size = (96, 96)
    if "size" in q:
        try:
            h, w = (int(x) for x in q["size"].lower().split("x"))
        except ValueError:
            raise ValueError(f"policy {name!r}: size={q['size']!r}; give HxW, e.g. size=224x224") from None
        if h < 8 or w < 8 or h > 4096 or w > 4096:
            raise ValueError(f"policy {name!r}: size={q['size']!r} must be between 8 and 4096 pixels a side")
        size = (h, w)
    views = tuple(v for v in q.get("views", "side,wrist").split(",") if v)
    try:
        timeout = float(q.get("timeout", 60.0))
    except ValueError:
        raise ValueError(f"policy {name!r}: timeout={q['timeout']!r} is not a number of seconds") from None
    if not 0 < timeout <= 3600:
        raise ValueError(f"policy {name!r}: timeout={timeout:g} must be between 0 and 3600 seconds")
    try:
        spec = PolicySpec(
            family="remote",
            horizon=number("horizon", 15),
            frames=number("frames", 1),
            views=views,
            image_size=size,
            embodiment=q.get("embodiment", "any"),
            state=q.get("state", "joints"),
            description=f"served at {name}",
        )
    except ValueError as e:
        raise ValueError(f"policy {name!r}: {e}") from None
    return spec, q.get("format", "echoarena"), timeout


def remote_policy(name: str):
    """The ``ReferencePolicy`` entry of the server at ``name`` (checked now: a bad address fails before any episode)."""
    from policies.registry import ReferencePolicy

    parts = urlsplit(name)
    if not parts.hostname or not parts.port:
        raise ValueError(f"policy {name!r}: give the server's host and port, e.g. ws://127.0.0.1:8000")
    raw = parse_qs(parts.query, keep_blank_values=True, strict_parsing=False)
    unknown = sorted(set(raw) - set(_KEYS))
    if unknown:
        raise ValueError(f"policy {name!r}: unknown query key(s) {unknown}; known: {', '.join(_KEYS)}")
    q = {k: v[-1] for k, v in raw.items()}
    spec, fmt, timeout = _spec(name, q)
    uri = urlunsplit((parts.scheme, parts.netloc, parts.path, "", ""))
    if parts.scheme in ("ws", "wss"):
        from policies.openpi import OBS_FORMATS, OpenPIPolicy

        if fmt not in OBS_FORMATS:
            raise ValueError(f"policy {name!r}: format={fmt!r}; choose one of {', '.join(OBS_FORMATS)}")

        def build(seed: int) -> Policy:
            return OpenPIPolicy(uri, spec, obs_format=fmt, seed=seed, timeout_s=timeout)

        kind = "openpi websocket"
    else:
        if "format" in q:
            raise ValueError(f"policy {name!r}: format= is for openpi (ws://) servers; the HTTP protocol has one")
        from policies.http_policy import HTTPPolicy

        def build(seed: int) -> Policy:
            return HTTPPolicy(uri, spec, seed=seed, timeout_s=timeout)

        kind = "HTTP"
    views = ", ".join(spec.views)
    desc = f"{kind} policy server at {uri} ({views} at {spec.image_size[0]}x{spec.image_size[1]}, H={spec.horizon})"
    return ReferencePolicy(name, desc, build, "remote")
