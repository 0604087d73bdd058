"""What the service serves and its limits, as one record (every episode's MCAP keeps a copy of it)."""

from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = ["ServiceConfig"]


@dataclass
class ServiceConfig:
    """What the service serves and its limits (the defaults suit the twin model on a laptop)."""

    store: str = "out/store"  # episodes/<id>.mcap and index.sqlite
    steps: int = 1  # sampler steps by default (the twin model's best PSNR: BENCHMARKS.md)
    sampler: str = "ddim"
    max_chunk: int = 60  # actions per step request (4 rounds)
    max_body_bytes: int = 32 * 2**20
    session_ttl_s: float = 900.0  # an idle session expires (its episode is closed, marked expired)
    max_sessions_per_key: int = 64
    max_batch: int = 16
    max_wait_s: float = 0.02
    # A session counts as a batch peer (one whose next round the batcher waits for) only while it is stepping or
    # has stepped within this many seconds — or three of the model's latest rounds, if those take longer — so a
    # client that walked away without closing does not hold back everyone else's rounds until it expires.
    peer_idle_s: float = 5.0
    image_format: str = "jpeg"  # how episode frames are stored in MCAP

    def settings(self) -> dict:
        """Every field by name, as an episode log records the service that wrote it."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
