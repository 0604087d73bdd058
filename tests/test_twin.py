"""The MuJoCo twin: determinism, tasks, the rubrics computed from state, and the experts' skill knobs."""

import numpy as np
import pytest

from echoarena.twin.env import HOME_Q, TwinConfig, TwinEnv
from echoarena.twin.experts import RandomMotionExpert, ScriptedExpert, Skill
from echoarena.twin.tasks import TASKS, Outcome, get_task


def run(env, expert):
    while not env.done:
        obs = env.step(expert.act())
    return obs


def test_at_least_four_tasks_with_instructions():
    assert len(TASKS) >= 4
    for t in TASKS.values():
        assert t.instruction and t.episode_steps % 15 == 0


def test_same_seed_same_frames_different_seed_different_layout():
    cfg = TwinConfig(image_size=(48, 64))
    a, b = TwinEnv("pick_place_red", cfg), TwinEnv("pick_place_red", cfg)
    o1, o2 = a.reset(5), b.reset(5)
    assert o1.images["side"].shape == (48, 64, 3) and set(o1.images) == {"side", "wrist"}
    for cam in o1.images:
        np.testing.assert_array_equal(o1.images[cam], o2.images[cam])
    e1, e2 = ScriptedExpert(a, Skill(noise=0.01), seed=1), ScriptedExpert(b, Skill(noise=0.01), seed=1)
    for _ in range(12):
        o1, o2 = a.step(e1.act()), b.step(e2.act())
    for cam in o1.images:
        np.testing.assert_array_equal(o1.images[cam], o2.images[cam])
    np.testing.assert_array_equal(o1.state, o2.state)
    other = TwinEnv("pick_place_red", cfg).reset(6)
    assert not np.array_equal(other.images["side"], TwinEnv("pick_place_red", cfg).reset(5).images["side"])
    c = TwinEnv("pick_place_red", TwinConfig(render=False))
    c.reset(6)
    assert c.layout["poses"] != a.layout["poses"]


def test_joint_position_tracking_is_tight():
    env = TwinEnv("pick_place_red", TwinConfig(render=False))
    env.reset(0)
    target = HOME_Q + np.array([0.2, 0.1, -0.1, 0.15, 0.1, -0.1, 0.2])
    for _ in range(5):
        obs = env.step(np.r_[target, 1.0])
    assert np.abs(obs.state[:7] - target).max() < 1e-3


@pytest.mark.parametrize("task", sorted(TASKS))
def test_clean_expert_succeeds_and_scores_full_credit(task):
    env = TwinEnv(task, TwinConfig(render=False))
    env.reset(11)
    run(env, ScriptedExpert(env, Skill(), seed=0))
    out = env.outcome()
    assert out.success, out.stages
    assert out.partial_credit == 1.0 and out.score("binary") == 1.0 and out.score("grasp_success") == 1.0


def test_failure_knobs_fail_with_the_right_partial_credit():
    env = TwinEnv("pick_place_red", TwinConfig(render=False))
    # A grasp 5 cm off misses the cube: at most the reach stage.
    env.reset(2)
    run(env, ScriptedExpert(env, Skill(grasp_offset=0.05), seed=0))
    assert not env.outcome().success and not env.outcome().stages["grasp"]
    # Placing 12 cm off the plate: reached and grasped, not completed.
    env.reset(2)
    run(env, ScriptedExpert(env, Skill(place_offset=0.12), seed=0))
    o = env.outcome()
    assert o.stages["grasp"] and not o.success and o.score("grasp_success") == 0.5
    # A slow arm runs out of time.
    env.reset(2)
    run(env, ScriptedExpert(env, Skill(speed=0.4), seed=0))
    assert not env.outcome().success
    # The wrong object: nothing of the task's rubric.
    env.reset(2)
    run(env, ScriptedExpert(env, Skill(wrong_target=True), seed=0))
    assert env.outcome().partial_credit <= 0.25


def test_random_motion_moves_the_arm_within_limits():
    env = TwinEnv("both_cubes_plate", TwinConfig(render=False))
    env.reset(0)
    ex = RandomMotionExpert(env, seed=3)
    states = [env.step(ex.act()).state for _ in range(40)]
    spread = np.ptp(np.array(states)[:, :7], axis=0)
    assert spread.max() > 0.3  # it really moves
    assert env.outcome().partial_credit <= 0.75


def test_rubrics():
    o = Outcome()
    o.stages.update(reach_source=True, grasp=True)
    assert o.partial_credit == 0.5 and o.score("grasp_success") == 0.5 and o.score("binary") == 0.0
    with pytest.raises(ValueError, match="unknown rubric"):
        o.score("nope")


def test_bad_input_is_refused_clearly():
    with pytest.raises(KeyError, match="unknown task 'fly'.*pick_place_red"):
        get_task("fly")
    with pytest.raises(ValueError, match="image_size"):
        TwinConfig(image_size=(4, 4))
    with pytest.raises(ValueError, match="control_hz"):
        TwinConfig(control_hz=7)
    env = TwinEnv("pick_place_red", TwinConfig(render=False))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.r_[HOME_Q, 1.0])
    env.reset(0)
    with pytest.raises(ValueError, match=r"action\[0\]\[0\].*finite"):
        env.step(np.r_[np.nan, HOME_Q[1:], 1.0])
    with pytest.raises(ValueError, match="panda_joint4"):
        env.step(np.r_[HOME_Q[:3], 0.5, HOME_Q[4:], 1.0])
    assert env.t == 0  # refused actions did not advance the episode


def test_the_side_view_frames_the_task_objects_large_enough_to_keep():
    """The re-framed twin's claim, checked: every task object spans ≥ 12 px in the side view at the default
    resolution, and the wrist view sees the object the tool approaches (``echoarena twin tasks --sizes``)."""
    from echoarena.twin.object_sizes import measure_object_sizes, object_span

    assert object_span(np.zeros((4, 4), bool)) == (0, False)
    m = np.zeros((10, 10), bool)
    m[0:3, 2:9] = True
    assert object_span(m) == (3, True)
    sizes = measure_object_sizes(list(TASKS), [0, 1])
    cams = {(o.task, o.camera) for o in sizes}
    assert cams == {(t, c) for t in TASKS for c in ("side", "wrist")}
    for o in sizes:
        assert o.min >= 12, o.to_dict()


def test_side_camera_calibration_projects_objects_onto_their_pixels(tmp_path):
    """The calibrated side camera (end-effector maps use it) puts each object's centre within 1.5 px of the centre
    of its pixels in MuJoCo's own segmentation render, and reads back the twin's calibration for twin data."""
    import mujoco

    from echoarena.twin.calibration import dataset_calibration, project, twin_calibration
    from echoarena.twin.env import TwinConfig, TwinEnv

    cal = twin_calibration((128, 128))
    assert list(cal) == ["side"]
    with TwinEnv("pick_place_red", TwinConfig()) as env:
        seg = mujoco.Renderer(env.model, 128, 128)
        seg.enable_segmentation_rendering()
        for seed in (0, 1):
            env.reset(seed)
            seg.update_scene(env.data, camera="side")
            ids = seg.render()
            for name in ("red_cube", "distractor"):
                gid = env.model.geom(f"{name}_geom").id
                ys, xs = np.nonzero((ids[..., 0] == gid) & (ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)))
                uv, front = project(cal["side"], np.asarray(env.object_pose(name)[0])[None])
                u, v = uv[0]
                assert front[0] and abs(u - (xs.mean() + 0.5)) < 1.5 and abs(v - (ys.mean() + 0.5)) < 1.5
        seg.close()
    import json

    (tmp_path / "meta").mkdir()
    assert dataset_calibration(tmp_path, (128, 128)) == {}  # not the twin's, no calibration file: none
    (tmp_path / "meta" / "echoarena_generation.json").write_text("{}")
    assert dataset_calibration(tmp_path, (128, 128)) == cal
    own = {"corner": {"K": np.eye(3).tolist(), "T_cam_base": np.eye(4).tolist()}}
    (tmp_path / "meta" / "camera_calibration.json").write_text(json.dumps(own))
    assert dataset_calibration(tmp_path, (128, 128)) == own  # a dataset's own calibration comes first
    (tmp_path / "meta" / "camera_calibration.json").write_text(json.dumps({"corner": {"K": [1, 2]}}))
    with pytest.raises(ValueError, match="'corner' needs 'K'"):
        dataset_calibration(tmp_path, (128, 128))


def test_recolour_paints_the_cubes_per_seed_and_changes_nothing_else():
    """``TwinConfig.recolour``: each seed paints the task's cubes in distinct cube colours of its own draw; the
    layout, the physics and the rubric are the default episode's, and without it nothing changes (the datasets and
    headline scenes made before it stay what they are)."""
    from echoarena.twin.colours import colour_mask
    from echoarena.twin.env import CUBES

    cfg, rc = TwinConfig(image_size=(64, 64)), TwinConfig(image_size=(64, 64), recolour=True)
    plain, painted = TwinEnv("stack_green_yellow", cfg), TwinEnv("stack_green_yellow", rc)
    drawn = []
    for seed in range(6):
        a, b = plain.reset(seed), painted.reset(seed)
        colours = painted.layout.pop("cube_colours")
        assert painted.layout == plain.layout and "cube_colours" not in plain.layout
        assert set(colours) == {"green_cube", "yellow_cube"} and len(set(colours.values())) == 2
        assert set(colours.values()) <= set(CUBES)
        for cube, colour in colours.items():  # the cube shows in its painted colour where the plain one shows
            shown = colour_mask(a.images["side"], cube)
            assert colour_mask(b.images["side"], colour)[shown].mean() > 0.8
        drawn.append(tuple(colours.values()))
        np.testing.assert_array_equal(painted.reset(seed).images["side"], b.images["side"])  # its own, every time
    assert len(set(drawn)) > 2 and any(d != ("green_cube", "yellow_cube") for d in drawn)
    np.testing.assert_array_equal(
        plain.reset(3).images["side"], TwinEnv("stack_green_yellow", cfg).reset(3).images["side"]
    )
    for env in (plain, painted):  # the same expert does the same thing in both: the rubric reads bodies
        env.reset(11)
        run(env, ScriptedExpert(env, Skill(), seed=0))
    assert painted.outcome().success and painted.outcome().stages == plain.outcome().stages
