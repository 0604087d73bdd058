"""EchoArena: evaluate robot policies in a learned, joint-action-conditioned video world model."""

__version__ = "0.1.0"
