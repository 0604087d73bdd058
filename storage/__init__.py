"""What EchoArena keeps of its episodes: one MCAP log per episode and a SQLite index of them all.

- ``EpisodeLog`` writes an episode as MCAP in Foxglove schemas (camera images, joint commands, end-effector and
  link transforms, round markers), durable after every round so a killed run loses no finished round;
  ``open_episode_log`` (a ``LogHeader`` and the first frames) is how every writer — the closed loop, the service,
  recovery — starts one.
- ``read_episode`` / ``recover`` read logs back, finished or cut short, and rebuild a finished file.
- ``EpisodeIndex`` indexes episodes, judge results, human labels and API keys, safe under concurrent writers.
- ``storage.episode_inspect`` backs the ``echoarena inspect`` command (summary, verify, export, recover).
"""

from storage.episode_log import EpisodeLog, LogHeader, open_episode_log
from storage.index import EpisodeIndex
from storage.recover import EpisodeContent, EpisodeReadError, read_episode, recover

__all__ = [
    "EpisodeContent",
    "EpisodeIndex",
    "EpisodeLog",
    "EpisodeReadError",
    "LogHeader",
    "open_episode_log",
    "read_episode",
    "recover",
]
