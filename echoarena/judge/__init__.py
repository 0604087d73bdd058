"""The automatic judge of world-model episodes: a small classifier that reads only frames and says which rubric
stages an episode reached — or that it is unsure.

A world-model episode has no simulator state, so its success must be read off the generated video (EchoArena used
people; WorldEval and Ctrl-World a VLM). ``JudgeNet`` sees ``num_frames`` frames of every view spread over the
episode (stages latch, so a grasp seen mid-episode counts even if the cube is later dropped), encodes each with a
small shared CNN, pools over time, and predicts the four latched stages of the twin rubric (reach the source, grasp,
reach the destination, complete) for the episode's task. It is trained on twin episodes whose stages come from
simulator state — or, for a lab's own tasks, on any dataset's episodes that record their success (an episode
``success`` column or LeRobot's ``next.success``), and then predicts success alone for the dataset's task texts.
Half of the training frames are passed through the world model's own VAE first, so the judge has seen the blur it
will meet in generated frames. With ``--world-model`` it also learns from generated frames themselves: each training
episode's recorded joint targets replayed open loop through that world model from its first frame, labelled with
what happened (``replay_through``) — the frames the judge will actually read.

It abstains: ``unsure`` when the success probability is inside the band calibrated on held-out episodes so that
the confident verdicts reach ``target_accuracy``. Its agreement with ground truth and its coverage are measured on
held-out episodes by ``echoarena judge-eval`` (and reported beside every leaderboard).
"""

from echoarena.judge.card import write_card
from echoarena.judge.episodes import load_episodes, replay_through
from echoarena.judge.evaluation import agreement, evaluate_judge
from echoarena.judge.inference import FrameJudge, default_judge_path
from echoarena.judge.model import JudgeNet, frame_positions
from echoarena.judge.training import JudgeTrainConfig, calibrate_threshold, train_judge

__all__ = [
    "FrameJudge",
    "JudgeNet",
    "JudgeTrainConfig",
    "agreement",
    "calibrate_threshold",
    "default_judge_path",
    "evaluate_judge",
    "frame_positions",
    "load_episodes",
    "replay_through",
    "train_judge",
    "write_card",
]
