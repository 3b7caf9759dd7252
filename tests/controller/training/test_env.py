"""The training env: command sampling, curriculum gating, determinism, checkpoint/resume, export round trip."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
import torch

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import projected_gravity
from ulc_teleop.controller.training.config import (
    CPU_BASE_ORIENTATION,
    CPU_LEG_STD_MAX,
    CPU_RESIDUAL_STD_MAX,
    CurriculumCfg,
    TaskCfg,
    task_cfg,
)
from ulc_teleop.controller.training.env import Curriculum, UlcEnv, sample_goals
from ulc_teleop.controller.training.posture import (
    BOW_BALANCE_TOLERANCE,
    BOW_WAIST_PITCH,
    bow_posture,
    bow_tilt_limit,
    bow_torso_yaw,
    bow_waist_twist,
    commanded_bow,
    pelvis_pitch,
    pelvis_quat,
    pelvis_tilt_allowance,
)
from ulc_teleop.controller.ulc_policy import OBS_DIM
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, LEG_JOINTS, WAIST_JOINTS


def test_goals_stay_in_alpha_scaled_ranges():
    rng = np.random.default_rng(0)
    goals = sample_goals(rng, 2000, alpha2=0.0, alpha3=0.0, standing_fraction=0.1)
    np.testing.assert_allclose(goals[:, 3:], np.tile(C.DEFAULT[3:], (2000, 1)))
    assert goals[:, 0].min() >= C.LOWER[0] and goals[:, 0].max() <= C.UPPER[0]
    half = sample_goals(rng, 2000, alpha2=0.5, alpha3=0.5, standing_fraction=0.0)
    low = C.DEFAULT + 0.5 * (C.LOWER - C.DEFAULT)
    high = C.DEFAULT + 0.5 * (C.UPPER - C.DEFAULT)
    assert np.all(half[:, 3:] >= low[3:] - 1e-12) and np.all(half[:, 3:] <= high[3:] + 1e-12)  # velocity: always full range (T1)
    assert half[:, C.HEIGHT].min() < C.DEFAULT[C.HEIGHT] - 0.1


def test_a_share_of_goals_sits_on_the_faces_and_corners_of_the_alpha_box():
    rng = np.random.default_rng(1)
    alpha = 0.2
    low = C.DEFAULT + alpha * (C.LOWER - C.DEFAULT)
    high = C.DEFAULT + alpha * (C.UPPER - C.DEFAULT)
    staged = slice(C.HEIGHT, C.DIM)
    uniform = sample_goals(rng, 4000, alpha, alpha, 0.0)
    extreme = sample_goals(rng, 4000, alpha, alpha, 0.0, extreme_fraction=0.4)
    for goals in (uniform, extreme):
        assert np.all(goals[:, staged] >= low[staged] - 1e-12) and np.all(goals[:, staged] <= high[staged] + 1e-12)
    on_end = np.isclose(extreme[:, staged], low[staged]) | np.isclose(extreme[:, staged], high[staged])
    on_end[:, 0] &= ~np.isclose(low[C.HEIGHT], high[C.HEIGHT])
    rows = on_end.any(axis=1)
    assert 0.35 < rows.mean() < 0.45  # the extreme share, each of its fields at an end with p = 1/2
    assert 0.45 < on_end[rows][:, 1:].mean() < 0.55
    assert not (np.isclose(uniform[:, staged], low[staged]) | np.isclose(uniform[:, staged], high[staged]))[:, 1:].any()


def test_cpu_goals_lean_the_torso_as_far_as_their_squat_needs():
    from ulc_teleop.controller.ulc_policy import lean_for_squat

    env = UlcEnv(task_cfg("cpu", 64), seed=0, nthread=1)
    env.curriculum.alpha2 = env.curriculum.alpha3 = 1.0
    env._resample(np.arange(64))
    goals = env.commands.interpolator.goal
    np.testing.assert_array_equal(lean_for_squat(goals, env.squat_torso_reach), goals)
    deep = (goals[:, C.HEIGHT] < 0.4) & (np.abs(goals[:, C.index("torso_yaw")]) < 0.5)  # untwisted: leaning forward
    assert deep.any() and np.all(goals[deep, C.index("torso_pitch")] > 0.2)
    env.close()
    assert not TaskCfg().commands.lean_for_squat  # the paper task's goals are as sampled


def test_a_share_of_goals_only_walks():
    rng = np.random.default_rng(2)
    goals = sample_goals(rng, 4000, 0.85, 0.25, 0.0, extreme_fraction=0.25, locomotion_fraction=0.2)
    plain = np.all(goals[:, C.HEIGHT:] == C.DEFAULT[C.HEIGHT:], axis=1)
    assert 0.17 < plain.mean() < 0.23
    assert np.abs(goals[plain, 0]).max() > 0.4  # they walk over the full velocity range
    assert task_cfg("cpu").commands.locomotion_fraction == 0.2 and TaskCfg().commands.locomotion_fraction == 0.0


def test_the_cpu_velocity_gate_is_above_what_standing_still_scores():
    cfg = task_cfg("cpu")
    goals = sample_goals(np.random.default_rng(0), 20000, 0.75, 0.15, cfg.commands.standing_fraction, cfg.commands.extreme_fraction,
                         cfg.commands.locomotion_fraction)
    standing_still = np.exp(-np.sum(goals[:, C.VELOCITY][:, :2] ** 2, axis=1) / cfg.rewards.track_velocity[1] ** 2).mean()
    assert cfg.curriculum.velocity > standing_still + 0.03


def _kernels(value: float) -> dict:
    return {name: np.full(4, value) for name in Curriculum.TRACKED}


def test_curriculum_advances_caps_and_resets_tracking():
    cfg = CurriculumCfg(every_updates=2)
    curriculum = Curriculum(cfg)
    curriculum.record(_kernels(0.5))
    curriculum.update(), curriculum.update()
    assert curriculum.alpha2 == 0.0  # conditions not met
    for _ in range(100):
        curriculum.record(_kernels(0.95))
        curriculum.update()
    assert curriculum.alpha2 == pytest.approx(0.98)
    assert curriculum.alpha3 == pytest.approx(1.0)
    assert curriculum.averages()["height"] == pytest.approx(0.95) or curriculum.averages()["height"] == 0.0
    curriculum = Curriculum(cfg)
    curriculum.record(_kernels(0.95))
    curriculum.update(), curriculum.update()
    assert curriculum.alpha2 == pytest.approx(0.05) and curriculum.averages()["height"] == 0.0  # reset after advance


def test_gates_judge_only_the_updates_since_the_last_check():
    curriculum = Curriculum(CurriculumCfg(every_updates=2))
    for _ in range(10):
        curriculum.record(_kernels(0.1))  # a long poor start...
    curriculum.update(), curriculum.update()
    assert curriculum.alpha2 == 0.0 and curriculum.averages()["velocity"] == 0.0
    assert curriculum.judged["velocity"] == pytest.approx(0.1)  # what the check saw, for the log
    curriculum.record(_kernels(0.95))  # ...does not dilute a good stretch afterwards
    curriculum.update(), curriculum.update()
    assert curriculum.alpha2 == pytest.approx(0.05)


def test_alpha3_waits_for_alpha2_cap():
    curriculum = Curriculum(CurriculumCfg(every_updates=1))
    curriculum.record(_kernels(0.95))
    curriculum.update()
    assert curriculum.alpha3 == 0.0 and curriculum.alpha2 > 0.0


def test_a_resumed_curriculum_judges_only_a_full_window_after_the_envs_settle():
    cfg = CurriculumCfg(every_updates=4)
    curriculum = Curriculum(cfg)
    for _ in range(6):  # mid-window when the checkpoint is written
        curriculum.record(_kernels(0.5))
        curriculum.update()
    resumed = Curriculum(cfg)
    resumed.load_state_dict(curriculum.state_dict())
    for _ in range(4):  # every env starts afresh: good-looking, not representative (not recorded)
        resumed.record(_kernels(0.95))
        resumed.update()
    for _ in range(2):  # the check at update 12 sees a 2-update window: not judged
        resumed.record(_kernels(0.5))
        resumed.update()
    assert resumed.updates == 12 and resumed.judged == {} and resumed.alpha2 == 0.0
    for _ in range(4):
        resumed.record(_kernels(0.5))
        resumed.update()
    assert resumed.judged["height"] == pytest.approx(0.5) and resumed.alpha2 == 0.0  # the settled window only


def test_t3_can_open_beside_t2_on_its_own_gate():
    cfg = CurriculumCfg(every_updates=1, upper=0.6, t3_after_alpha2=0.6)
    curriculum = Curriculum(cfg)
    curriculum.alpha2 = 0.6
    kernels = {**_kernels(0.95), "height": np.full(4, 0.5), "upper": np.full(4, 0.72)}  # T2 failing, T3 passing
    curriculum.record(kernels)
    curriculum.update()
    assert curriculum.alpha2 == pytest.approx(0.6) and curriculum.alpha3 == pytest.approx(0.05)
    curriculum.alpha2 = 0.55  # below the opening: T3 waits
    curriculum.record(kernels)
    curriculum.update()
    assert curriculum.alpha3 == pytest.approx(0.05)
    curriculum.alpha2 = cfg.alpha2_cap  # T2 done: C3 needs C2 again, as in the paper
    curriculum.record(kernels)
    curriculum.update()
    assert curriculum.alpha3 == pytest.approx(0.05)
    curriculum.record(_kernels(0.95))
    curriculum.update()
    assert curriculum.alpha3 == pytest.approx(0.10)


def test_squat_pelvis_pitch_is_masked_off_base_orientation():
    env = UlcEnv(TaskCfg(num_envs=3), seed=0, nthread=1)
    m = env._measure()
    squat_height = 0.45
    command = np.tile(C.DEFAULT, (3, 1))
    command[1:, C.HEIGHT] = squat_height
    pitch = float(pelvis_pitch(squat_height))
    assert pitch > 0.3
    # envs 0 and 1 pitch forward as the squat needs, env 2 stays upright; 1 and 2 were asked to squat
    m["gravity"] = np.array([[np.sin(pitch), 0.0, -np.cos(pitch)]] * 2 + [[0.0, 0.0, -1.0]])
    env._rewards(m, command)
    charged = env.episode_sums["base_orientation"] / 0.02 / env.cfg.rewards.base_orientation
    env.close()
    standing_allowance = float(pelvis_pitch(C.DEFAULT[C.HEIGHT]))  # ≈ 0.001 rad
    np.testing.assert_allclose(charged, [(pitch - standing_allowance) ** 2, 0.0, 0.0], atol=1e-12)


def test_the_cpu_profile_charges_pelvis_pitch_beyond_what_the_command_needs():
    """A lean-back or small bend is the waist's; only a bend past the waist's reach (or a squat) may tilt the pelvis."""
    env = UlcEnv(task_cfg("cpu", 4), seed=0, nthread=1)
    assert env.cfg.rewards.pelvis_tilt_by_need and not TaskCfg().rewards.pelvis_tilt_by_need
    assert env.cfg.rewards.base_orientation == CPU_BASE_ORIENTATION == 2 * TaskCfg().rewards.base_orientation
    m = env._measure()
    command = np.tile(C.DEFAULT, (4, 1))
    pitch_field = C.index("torso_pitch")
    command[:, pitch_field] = [-0.3, 0.3, 1.2, 1.2]  # lean back, small bend, deep bend, deep bend
    pelvis = np.array([0.4, 0.4, 0.4, 1.2 - BOW_WAIST_PITCH])  # the last pelvis gives the deep bend exactly what it needs
    m["gravity"] = np.column_stack([np.sin(pelvis), np.zeros(4), -np.cos(pelvis)])
    env._rewards(m, command)
    charged = env.episode_sums["base_orientation"] / 0.02 / env.cfg.rewards.base_orientation
    env.close()
    standing_allowance = float(pelvis_pitch(C.DEFAULT[C.HEIGHT]))
    np.testing.assert_allclose(charged, [(0.4 - standing_allowance) ** 2, (0.4 - standing_allowance) ** 2, 0.0, 0.0], atol=1e-12)
    assert pelvis_tilt_allowance(0.45, commanded_bow(0.0, 0.0))[1] == pytest.approx(pelvis_pitch(0.45))  # a squat keeps its own allowance


def test_the_cpu_profile_lets_a_bow_turned_aside_roll_the_pelvis_and_charges_pitching_it():
    env = UlcEnv(task_cfg("cpu", 3), seed=0, nthread=1)
    m = env._measure()
    command = np.tile(C.DEFAULT, (3, 1))
    bend = 0.9 - BOW_WAIST_PITCH
    command[:, C.index("torso_yaw")], command[:, C.index("torso_pitch")] = bow_torso_yaw(bend, 1.6), 0.9  # a deep bow turned aside
    rolled = projected_gravity(pelvis_quat(bend, twist=1.6))  # tilted about the twisted torso's pitch axis
    pitched = projected_gravity(pelvis_quat(0.33))  # what v9 does: pitched forward, about the wrong axis
    over_rolled = projected_gravity(pelvis_quat(bend + 0.2, twist=1.6))
    m["gravity"] = np.stack([rolled, pitched, over_rolled])
    env._rewards(m, command)
    charged = env.episode_sums["base_orientation"] / 0.02 / env.cfg.rewards.base_orientation
    env.close()
    assert charged[0] == pytest.approx(0.0, abs=1e-12)
    assert charged[1] == pytest.approx((0.33 - float(pelvis_pitch(C.DEFAULT[C.HEIGHT]))) ** 2, rel=1e-9)  # turned aside, no pitch is needed
    assert 0.15**2 < charged[2] < 0.25**2  # only the roll past the need


def test_the_cpu_profile_charges_the_legs_of_a_bow_turned_aside_only_past_what_that_bow_needs():
    """Same legs, four commands: the bow they balance, standing, a bow the waist makes alone, and the
    balanced bow while walking (charged as the paper's: the terms keep a gait's hip yaw and roll clean)."""
    bend, twist = 0.4, 1.6
    bowed_legs = bow_posture(bend, twist)[list(LEG_JOINTS)]
    command = np.tile(C.DEFAULT, (4, 1))
    for bowing in (0, 3):
        command[bowing, C.index("torso_yaw")], command[bowing, C.index("torso_pitch")] = bow_torso_yaw(bend, twist), BOW_WAIST_PITCH + bend
    command[3, 0] = 0.3
    command[2, C.index("torso_yaw")], command[2, C.index("torso_pitch")] = 1.6, 0.3
    charged = {}
    for profile, cfg in (("cpu", task_cfg("cpu", 4)), ("paper", TaskCfg(num_envs=4))):
        env = UlcEnv(cfg, seed=0, nthread=1)
        m = env._measure()
        m["q"] = m["q"].copy()
        m["q"][:, list(LEG_JOINTS)] = bowed_legs
        env._rewards(m, command)
        charged[profile] = {term: env.episode_sums[term] / 0.02 / getattr(cfg.rewards, term)
                            for term in ("hip_roll_deviation", "hip_yaw_ankle_roll_deviation")}
        env.close()
    for term, joints in (("hip_roll_deviation", ("hip_roll",)), ("hip_yaw_ankle_roll_deviation", ("hip_yaw", "ankle_roll"))):
        chosen = G1_JOINTS.select(lambda n, joints=joints: any(j in n for j in joints))
        paper = np.abs(bow_posture(bend, twist)[chosen] - G1_JOINTS.default[chosen]).sum()
        assert paper > 0.4  # both hips rolled about 0.45 rad; the hip yaws and ankle rolls 0.1–0.35
        np.testing.assert_allclose(charged["paper"][term], paper, rtol=1e-9)  # the paper's: from the default whatever the command
        np.testing.assert_allclose(charged["cpu"][term], [0.0, paper, paper, paper], rtol=1e-9, atol=1e-12)
    assert TaskCfg().rewards.leg_deviation_by_need is False
    assert TaskCfg().rewards.leg_allowance_standing_only is False


def test_the_cpu_profile_charges_the_com_term_only_for_commands_to_stand():
    env = UlcEnv(task_cfg("cpu", 2), seed=0, nthread=1)
    m = env._measure()
    m["com"] = m["com"].copy()
    m["com"][:, 0] += 0.2  # the CoM a step ahead of the feet, as in a walking gait
    command = np.tile(C.DEFAULT, (2, 1))
    command[1, 0] = 0.5
    env._rewards(m, command)
    scored = env.episode_sums["com_over_feet"] / 0.02 / env.cfg.rewards.com_over_feet[0]
    env.close()
    assert scored[0] < 0.5 and scored[1] == pytest.approx(1.0)
    assert TaskCfg().rewards.com_while_walking  # the paper's task charges it always


def _kernels_of_one_step(env, m, command, *terms):
    """Each tracking term's kernel (N,) for one reward evaluation: its episode sum over one 0.02 s step, per unit weight."""
    env._rewards(m, command)
    return [env.episode_sums[term] / 0.02 / getattr(env.cfg.rewards, term)[0] for term in terms]


# (measurement, its column, command field, command, three achieved values, sharp term, σ = 0.5 term)
_SHARP_KERNELS = {
    # standing, walking at 40 % and at 80 % of the command
    "walking": ("v_heading", 0, 0, 0.5, [0.0, 0.2, 0.4], "track_velocity_fine", "track_velocity"),
    # standing, and turning 0.28 and 0.15 rad/s short of the command
    "turning": ("gyro", 2, 2, 1.0, [0.0, 0.72, 0.85], "track_yaw_rate_fine", "track_yaw_rate"),
}


@pytest.mark.parametrize("motion", _SHARP_KERNELS)
def test_the_cpu_profile_rewards_moving_at_the_commanded_speed_more_sharply(motion):
    key, column, field, commanded, achieved, sharp_term, wide_term = _SHARP_KERNELS[motion]
    env = UlcEnv(task_cfg("cpu", 3), seed=0, nthread=1)
    m = env._measure()
    m[key] = np.zeros((3, 3))
    m[key][:, column] = achieved
    command = np.tile(C.DEFAULT, (3, 1))
    command[:, field] = commanded
    sharp, wide = _kernels_of_one_step(env, m, command, sharp_term, wide_term)
    sigma = getattr(env.cfg.rewards, sharp_term)[1]
    env.close()
    np.testing.assert_allclose(sharp, np.exp(-(commanded - np.array(achieved)) ** 2 / sigma**2), rtol=1e-9)
    assert sharp[2] - sharp[1] > 2 * (wide[2] - wide[1])  # closing the last gap pays over twice as much
    assert getattr(TaskCfg().rewards, sharp_term)[0] == 0.0  # the paper's task has the one kernel


def test_the_cpu_profile_raises_the_torso_weights_and_keeps_their_sigmas():
    paper, cpu = TaskCfg().rewards, task_cfg("cpu").rewards
    for term, factor in (("track_torso_yaw", 2.0), ("track_torso_roll", 4.0), ("track_torso_pitch", 4.0)):
        assert getattr(cpu, term) == (factor * getattr(paper, term)[0], getattr(paper, term)[1])
    assert paper.track_torso_roll == (0.25, 0.2) and paper.track_torso_pitch == (0.5, 0.2)


def test_the_cpu_profile_charges_the_residual_arm_actions_and_nothing_else():
    env = UlcEnv(task_cfg("cpu", 2), seed=0, nthread=1)
    m = env._measure()
    env.action[:] = 0.0
    env.action[0, ARM_JOINTS] = 2.0  # a steady arm residual, which the arm integrator would cancel
    env.action[1, WAIST_JOINTS] = 2.0  # legs and waist are not charged
    env.previous_action[:] = env.action
    env._rewards(m, np.tile(C.DEFAULT, (2, 1)))
    charged = env.episode_sums["arm_action"] / 0.02 / env.cfg.rewards.arm_action
    env.close()
    np.testing.assert_allclose(charged, [4.0 * len(ARM_JOINTS), 0.0])
    assert TaskCfg().rewards.arm_action == 0.0


def test_a_share_of_resets_loads_both_wrists_with_the_heaviest_payload():
    cfg = TaskCfg(num_envs=2)
    cfg.events.heavy_load_fraction = 0.3
    env = UlcEnv(cfg, seed=0, nthread=1)
    wrists = env._wrists
    payloads = []
    for _ in range(400):
        env._randomise(0)
        payloads.append(env.payload[0].copy())
        np.testing.assert_allclose(env.physics.models[0].body_mass[wrists], env._wrist_mass + env.payload[0])
    env.close()
    payloads = np.array(payloads)
    low, high = cfg.events.wrist_mass
    assert payloads.min() >= low and payloads.max() <= high
    heavy = np.all(payloads == high, axis=1)
    assert 0.22 < heavy.mean() < 0.38
    assert np.ptp(payloads[~heavy]) > 0.8 * (high - low)  # the rest stays uniform over the range


def test_the_base_mass_goes_on_the_torso_and_no_body_ever_weighs_nothing():
    env = UlcEnv(TaskCfg(num_envs=1), seed=0, nthread=1)
    model = env.physics.models[0]
    torso, pelvis = model.body("torso_link").id, model.body("pelvis").id
    assert env._base == torso
    default = model.body_mass.copy()
    torsos = []
    for _ in range(300):
        env._randomise(0)
        assert model.body_mass[1:].min() > 0.0  # body 0 is the world
        assert model.body_mass[pelvis] == default[pelvis]
        torsos.append(model.body_mass[torso] - env._base_mass)  # the model's own 7.8 kg
    env.close()
    low, high = TaskCfg().events.base_mass
    assert low <= min(torsos) < low + 0.5 and high - 0.5 < max(torsos) <= high
    cfg = TaskCfg(num_envs=1)
    cfg.events.base_mass_body = "pelvis"  # 3.8 kg: ±5 kg would make it negative
    with pytest.raises(ValueError, match="mass of zero or less"):
        UlcEnv(cfg, seed=0, nthread=1)


def test_the_centre_of_mass_follows_the_randomised_masses_wherever_the_robot_stands():
    """The CoM term's input: Σ m·x / Σ m with the masses this episode drew, not the compiled total."""
    env = UlcEnv(TaskCfg(num_envs=2), seed=3, nthread=1)
    env._reset_envs(np.array([0, 1]))
    qpos = env.physics.qpos.copy()
    qpos[:, 0:2] = [[3.0, -2.0], [-1.5, 4.0]]  # walked away from the origin
    env.physics.set_state(np.array([0, 1]), qpos, np.zeros((2, env.physics.model.nv)))
    measured = env._measure()["com"]
    for i in range(2):
        model, data = env.physics.models[i], mujoco.MjData(env.physics.models[i])
        data.qpos[:] = qpos[i]
        mujoco.mj_kinematics(model, data)
        assert model.body_mass.sum() != pytest.approx(env.physics.model.body_mass.sum())  # the draw changed it
        true = (model.body_mass[:, None] * data.xipos).sum(0) / model.body_mass.sum()
        np.testing.assert_allclose(measured[i], true, atol=1e-9)
    env.close()


def test_a_share_of_resets_starts_in_a_held_bow_past_the_waists_reach():
    cfg = TaskCfg(num_envs=64)
    cfg.events.bow_start_fraction = 0.5
    env = UlcEnv(cfg, seed=0, nthread=1)
    pitch, yaw = C.index("torso_pitch"), C.index("torso_yaw")
    assert np.allclose(env.commands.effective, C.DEFAULT)  # α3 = 0: every start stands
    env.curriculum.alpha3 = 0.8
    env._reset_envs(np.arange(64))
    command = env.commands.effective
    bowed = command[:, pitch] > 0
    assert 0.3 < bowed.mean() < 0.7
    deepest = C.DEFAULT[pitch] + 0.8 * (C.UPPER[pitch] - C.DEFAULT[pitch])
    reach = G1_JOINTS.upper[G1_JOINTS.index["waist_pitch_joint"]]
    assert np.all(command[bowed, pitch] >= reach) and np.all(command[bowed, pitch] <= deepest)
    twist = command[bowed, yaw]
    assert np.abs(twist).max() <= 0.8 * C.UPPER[yaw] + 0.1 and np.abs(twist).max() > 1.0  # twisted, within α3's range
    waist_twist = bow_waist_twist(command[bowed, pitch] - BOW_WAIST_PITCH, twist)
    assert np.all(command[bowed, pitch] <= BOW_WAIST_PITCH + bow_tilt_limit(waist_twist) + 1e-9)  # no deeper than it balances
    others = (np.arange(C.DIM) != pitch) & (np.arange(C.DIM) != yaw)
    np.testing.assert_allclose(command[:, others], np.tile(C.DEFAULT[others], (64, 1)))  # standing still, arms down
    np.testing.assert_allclose(command[~bowed, yaw], C.DEFAULT[yaw])
    m = env._measure()
    np.testing.assert_allclose(m["torso"][:, [0, 2]], command[:, [yaw, pitch]], atol=0.08)  # the torso starts at its goal (joint noise)
    feet_z = m["feet_pos"][..., 2]
    assert np.all(np.abs(feet_z[bowed] - feet_z[~bowed].mean()) < BOW_BALANCE_TOLERANCE)  # on the floor like a standing start's
    # The start's last action is the one that holds its posture: the PD targets are the start's joints.
    targets = env.joint_targets(env.action, command)
    assert np.abs(targets - m["q"]).max() < 1.5 * cfg.events.reset_joint_noise
    assert np.all(np.abs(env.action[~bowed]) == 0.0)
    hips = [G1_JOINTS.index["left_hip_pitch_joint"], G1_JOINTS.index["right_hip_pitch_joint"]]
    untwisted = bowed & (np.abs(command[:, yaw]) < 0.5)
    assert untwisted.any() and np.all(m["q"][untwisted][:, hips] < G1_JOINTS.default[hips] - 0.05)  # the hips flexed for the bow
    np.testing.assert_allclose(m["q"][bowed, G1_JOINTS.index["waist_yaw_joint"]], waist_twist, atol=1.5 * cfg.events.reset_joint_noise)
    tilt = np.arccos(-m["gravity"][:, 2])  # the pelvis tilted by what the waist leaves of the bow
    np.testing.assert_allclose(tilt[bowed], command[bowed, pitch] - BOW_WAIST_PITCH, atol=1e-6)
    obs, _, done, _ = env.step(torch.as_tensor(env.action, dtype=torch.float32))
    assert not done.any()
    env.curriculum.alpha3 = 1.0  # bows to 1.57 rad: the start's pelvis would pass the fall tilt
    env._reset_envs(np.arange(64))
    bows = env.commands.effective[:, pitch]
    assert bows.max() <= BOW_WAIST_PITCH + env.cfg.terminations.max_tilt - 0.1 + 1e-9 < C.UPPER[pitch]
    obs, _, done, _ = env.step(torch.as_tensor(env.action, dtype=torch.float32))
    assert not done.any()
    env.close()


@pytest.mark.parametrize("part", ["arm", "torso"])
def test_the_env_adds_the_integrators_offsets_to_the_targets(part):
    """Arms: ∫(commanded − measured joint angle); waist: ∫(torso command − measured torso angle)."""
    from ulc_teleop.controller.frames import wrap_angle

    cfg = TaskCfg(num_envs=2)
    setattr(cfg.actions, f"{part}_integral_gain", 2.0)
    env = UlcEnv(cfg, seed=0, nthread=1)
    integrator = getattr(env, f"{part}_integrator")
    joints = ARM_JOINTS if part == "arm" else WAIST_JOINTS
    measure = (lambda: env._joint_pos()[:, ARM_JOINTS]) if part == "arm" else env._torso_angles
    wanted = (lambda: C.commanded_joint_angles(env.commands.effective, ARM_JOINTS)) if part == "arm" else (
        lambda: env.commands.effective[:, C.TORSO])
    offsets = np.zeros((2, len(joints)))
    for _ in range(3):
        measured = measure().copy()
        env.step(torch.zeros(2, 29))
        offsets = offsets + 2.0 * 0.02 * wrap_angle(wanted() - measured)
        sent = env.physics._ctrl[:, 0, env.physics.actuator_of_joint] / G1_JOINTS.kp
        np.testing.assert_allclose(sent[:, joints], C.commanded_joint_angles(env.commands.effective, joints) + offsets, atol=1e-12)
    assert np.abs(offsets).max() > 1e-4
    env._reset_envs(np.array([1]))
    assert not integrator.offset[1].any() and integrator.offset[0].any()
    env.close()


def test_the_env_scales_the_waist_actions_by_its_config():
    cfg = TaskCfg(num_envs=2)
    cfg.actions.arm_integral_gain = cfg.actions.torso_integral_gain = 0.0
    cfg.actions.waist_action_scale = (0.0, 0.1, 0.25)
    env = UlcEnv(cfg, seed=0, nthread=1)
    env.step(torch.ones(2, 29))
    sent = env.physics._ctrl[:, 0, env.physics.actuator_of_joint] / G1_JOINTS.kp
    commanded = C.commanded_joint_angles(env.commands.effective, WAIST_JOINTS)
    np.testing.assert_allclose(sent[:, WAIST_JOINTS] - commanded, [[0.0, 0.1, 0.25]] * 2, atol=1e-12)
    env.close()


def test_the_env_clamps_targets_as_the_safety_layer_does_at_run_time():
    """The targets the physics holds are what the runtime's safety layer would send for the same ones."""
    from ulc_teleop.controller.safety import SafetyLayer
    from ulc_teleop.controller.ulc_policy import ACTION_CLIP

    env = UlcEnv(TaskCfg(num_envs=2), seed=0, nthread=1)
    actions = torch.full((2, 29), ACTION_CLIP)
    actions[1] = -ACTION_CLIP
    q = env._joint_pos().copy()
    wanted = env.joint_targets(np.clip(actions.numpy().astype(np.float64), -ACTION_CLIP, ACTION_CLIP), env.commands.effective)
    env.step(actions)
    sent = env.physics._ctrl[:, 0, env.physics.actuator_of_joint] / G1_JOINTS.kp
    clamped = SafetyLayer().clamp_targets(wanted, q)
    assert np.abs(clamped - wanted).max() > 0.1  # the clamp bound
    np.testing.assert_allclose(sent[:, LEG_JOINTS], clamped[:, LEG_JOINTS], atol=1e-9)
    env.close()


def _rollout(seed: int, steps: int = 20) -> np.ndarray:
    env = UlcEnv(TaskCfg(num_envs=4), seed=seed, nthread=1)
    actions = torch.as_tensor(np.random.default_rng(1).normal(size=(steps, 4, 29)) * 0.3, dtype=torch.float32)
    rewards = []
    for a in actions:
        obs, reward, done, extras = env.step(a)
        rewards.append(reward.numpy())
    assert obs["policy"].shape == (4, OBS_DIM)
    env.close()
    return np.array(rewards)


def test_env_is_deterministic_for_a_seed():
    np.testing.assert_array_equal(_rollout(3), _rollout(3))
    assert not np.array_equal(_rollout(3), _rollout(4))


@pytest.fixture(scope="module")
def trainer(tmp_path_factory):
    from ulc_teleop.controller.training.trainer import Trainer

    trainer = Trainer(tmp_path_factory.mktemp("run"), num_envs=8, nthread=1)
    trainer.distill(1, total=2, steps_per_iteration=8)
    trainer.start_ppo()
    trainer.ppo(1)
    return trainer


def test_tensorboard_writes_one_event_file_for_many_chunks(trainer):
    trainer.ppo(1, critic_warmup=0)
    trainer.ppo(1, critic_warmup=0)
    assert len(list((trainer.run_dir / "tb").glob("events.out.tfevents.*"))) == 1


def test_checkpoint_resume_gives_the_same_next_update(trainer):
    from ulc_teleop.controller.training.trainer import Trainer

    trainer.save()
    torch_state = torch.get_rng_state()
    resumed = Trainer(trainer.run_dir, num_envs=8, nthread=1)
    resumed.load()
    for a, b in zip(trainer.actor.state_dict().values(), resumed.actor.state_dict().values()):
        torch.testing.assert_close(a, b)
    assert resumed.state == trainer.state
    assert resumed.runner.alg.kickstart_iterations == trainer.runner.alg.kickstart_iterations
    for a, b in zip(trainer.runner.alg.teacher.state_dict().values(), resumed.runner.alg.teacher.state_dict().values()):
        torch.testing.assert_close(a, b)
    assert resumed.env.rng.bit_generator.state == trainer.env.rng.bit_generator.state
    torch.set_rng_state(torch_state)


def test_export_runtime_round_trip(trainer, tmp_path):
    from ulc_teleop.controller.ulc_policy import UlcController

    path = trainer.export(tmp_path, "test_policy", weights="last", mirror_average=False)
    controller = UlcController(path)
    obs = trainer.env.get_observations()
    with torch.no_grad():
        expected = trainer.actor(obs).numpy()
    actual = controller.session.run(None, {"obs": obs["policy"].numpy()})[0]
    np.testing.assert_allclose(actual, expected, atol=1e-5)
    assert controller.metadata["steps_trained"] == trainer.state.env_steps
    assert controller.metadata["mirror_averaged"] is False


def test_the_default_export_is_the_actor_averaged_with_its_mirror_image(trainer, tmp_path):
    """½(π(o) + M·π(M·o)) in the runtime, to 1e-5: a mirrored state gets exactly the mirrored action."""
    from ulc_teleop.controller.training import symmetry as S
    from ulc_teleop.controller.ulc_policy import UlcController

    controller = UlcController(trainer.export(tmp_path, "mirrored", weights="last"))
    assert controller.metadata["mirror_averaged"] is True
    obs = trainer.env.get_observations()
    mirrored_obs, _ = S.augment(obs=obs)
    with torch.no_grad():
        answers = trainer.actor(mirrored_obs)
    n = obs.batch_size[0]
    expected = 0.5 * (answers[:n] + S.mirror(answers[n:], S.ACTION_SOURCE, S.ACTION_SIGN))
    run = lambda o: controller.session.run(None, {"obs": o.numpy()})[0]  # noqa: E731
    np.testing.assert_allclose(run(obs["policy"]), expected.numpy(), atol=1e-5)
    np.testing.assert_allclose(run(mirrored_obs[n:]["policy"]), S.mirror(expected, S.ACTION_SOURCE, S.ACTION_SIGN).numpy(), atol=1e-5)
    assert not np.allclose(expected.numpy(), answers[:n].numpy(), atol=1e-3)  # the trained actor alone is not symmetric


def test_export_labels_a_checkpoint_with_the_scale_it_was_trained_under(trainer, tmp_path):
    """A resume under a changed waist scale exports the old scale until the weights train under the new one."""
    from ulc_teleop.controller.training.trainer import Trainer
    from ulc_teleop.controller.ulc_policy import action_scales, action_scales_of

    trainer.save()
    torch_state = torch.get_rng_state()
    resumed = Trainer(trainer.run_dir, num_envs=8, nthread=1)
    resumed.env.action_scale = action_scales((0.1, 0.2, 0.15))  # the config moved on after the save
    assert not np.array_equal(resumed.env.action_scale, trainer.env.action_scale)
    resumed.load()
    exported = json.loads(resumed.export(tmp_path, "old").with_suffix(".json").read_text())
    np.testing.assert_array_equal(action_scales_of(exported), trainer.env.action_scale)
    resumed.ppo(1, critic_warmup=0)
    exported = json.loads(resumed.export(tmp_path, "new").with_suffix(".json").read_text())
    np.testing.assert_array_equal(action_scales_of(exported), resumed.env.action_scale)
    torch.set_rng_state(torch_state)


def test_a_checkpoint_from_before_the_tilt_compensation_exports_without_it_until_trained_with_it(trainer, tmp_path):
    from ulc_teleop.controller.training.trainer import Trainer

    trainer.save()
    payload = torch.load(trainer.checkpoint_path, weights_only=False)
    del payload["compensate_pelvis_tilt"]  # saved before the key existed
    older = Trainer(tmp_path / "older", num_envs=8, nthread=1)
    torch.save(payload, older.checkpoint_path)
    torch_state = torch.get_rng_state()
    older.load()
    assert not json.loads(older.export(tmp_path, "old").with_suffix(".json").read_text())["compensate_pelvis_tilt"]
    older.ppo(1, critic_warmup=0)
    assert json.loads(older.export(tmp_path, "new").with_suffix(".json").read_text())["compensate_pelvis_tilt"]
    older.save()
    assert torch.load(older.checkpoint_path, weights_only=False)["compensate_pelvis_tilt"] is True
    torch.set_rng_state(torch_state)


def test_standing_pose_measures_flat_feet_and_upright_torso():
    """Frame sensors are body frames: at the default pose the soles are flat and the torso upright."""
    env = UlcEnv(TaskCfg(num_envs=2), seed=0, nthread=1)
    env.physics.set_state(np.arange(2), np.tile(env._default_qpos, (2, 1)), np.zeros((2, env.physics.model.nv)))
    m = env._measure()
    from ulc_teleop.controller.frames import projected_gravity

    np.testing.assert_allclose(projected_gravity(m["feet_quat"])[..., 2], -1.0, atol=2e-3)
    np.testing.assert_allclose(m["torso"], 0.0, atol=2e-3)
    assert np.all(m["feet_pos"][:, 0, 1] > 0.05) and np.all(m["feet_pos"][:, 1, 1] < -0.05)  # left foot on the left
    env.close()


def test_kickstart_pulls_the_actor_towards_the_frozen_teacher_and_anneals(tmp_path):
    from ulc_teleop.controller.training.kickstart import HEIGHT_INDEX, TORSO_INDICES, squat_shift
    from ulc_teleop.controller.training.trainer import Trainer

    trainer = Trainer(tmp_path, num_envs=8, nthread=1)
    alg = trainer.runner.alg
    alg.set_teacher(alg.actor)
    with torch.no_grad():
        for parameter in alg.actor.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    obs = trainer.env.get_observations()
    bending = obs.clone()
    bending["policy"][:, TORSO_INDICES[2]] = 0.8  # a torso pitch command: not the walker's business

    def distance(o):
        with torch.no_grad():
            return float(torch.mean((alg.actor(o) - alg.teacher(o)) ** 2))

    before = distance(obs)
    for parameter in alg.actor.parameters():
        parameter.requires_grad_(True)
    alg.learning_rate = 1e-3
    assert alg._imitate(bending, 1.0) < 1e-6  # zero weight, nothing to imitate
    for _ in range(20):
        alg._imitate(obs, 1.0)
    assert distance(obs) < 0.5 * before
    # a squat command: the target folds the knees by the balanced posture's shift
    squatting = obs.clone()
    squatting["policy"][:, HEIGHT_INDEX] = -0.25
    knee = G1_JOINTS.index["left_knee_joint"]
    shift = squat_shift(squatting["policy"][:, HEIGHT_INDEX])
    assert float(shift[0, knee]) > 2.0  # > 0.5 rad more knee flexion at 0.5 m
    with torch.no_grad():
        knee_before = float(alg.actor(squatting)[:, knee].mean())
    for _ in range(30):
        alg._imitate(squatting, 1.0)
    with torch.no_grad():
        knee_after = float(alg.actor(squatting)[:, knee].mean())
    assert knee_after - knee_before > 0.5 * float(shift[0, knee])
    alg.kickstart_iterations = alg.kickstart.decay_iterations // 2
    assert alg.weight() == pytest.approx(0.5 * alg.kickstart.weight, rel=1e-3)
    alg.kickstart_iterations = alg.kickstart.decay_iterations
    assert alg.weight() == 0.0


def test_train_command_saves_a_checkpoint_on_sigterm(tmp_path):
    """A background run stopped by a signal leaves a checkpoint to resume from."""
    import signal
    import subprocess
    import sys
    import time

    run_dir = tmp_path / "run"
    process = subprocess.Popen(
        [sys.executable, "-m", "ulc_teleop.cli", "train", "--run-dir", str(run_dir), "--num-envs", "4", "--minutes", "5",
         "--distill-iterations", "1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (run_dir / "train_log.jsonl").exists():
        time.sleep(0.5)
    assert (run_dir / "train_log.jsonl").exists(), "the run never logged"
    process.send_signal(signal.SIGTERM)
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 0, output
    assert "stop requested" in output
    from ulc_teleop.controller.training.trainer import Trainer

    resumed = Trainer(run_dir, num_envs=4, nthread=1)
    resumed.load()
    assert resumed.state.phase == "ppo" and resumed.state.ppo_iterations >= 5
    from PIL import Image

    curves = np.asarray(Image.open(run_dir / "curves.png"))
    assert curves.shape[2] == 3 and curves.std() > 5  # drawn, not blank
    resumed.runner.alg.kickstart_iterations = 700  # as if far into the anneal
    resumed.save()
    subprocess.run([sys.executable, "-m", "ulc_teleop.cli", "train", "--run-dir", str(run_dir), "--num-envs", "4", "--minutes", "0",
                    "--resume", "--kickstart-at", "0", "--kickstart-min-speed", "0.2", "--exploration-std", "0.12", "0.05",
                    "--note", "anneal restarted"],
                   check=True, capture_output=True)
    restarted = Trainer(run_dir, num_envs=4, nthread=1)
    restarted.load()
    assert restarted.runner.alg.kickstart_iterations == 0 and restarted.runner.alg.kickstart.min_speed == 0.2
    std = torch.exp(restarted.actor.distribution.log_std_param.detach()).numpy()
    np.testing.assert_allclose(std[ARM_JOINTS], 0.05, rtol=1e-5)
    np.testing.assert_allclose(std[WAIST_JOINTS], CPU_RESIDUAL_STD_MAX, rtol=1e-5)  # asked for 0.12: over the ceiling
    np.testing.assert_allclose(np.delete(std, [*ARM_JOINTS, *WAIST_JOINTS]), 0.12, rtol=1e-5)
    last = json.loads((run_dir / "train_log.jsonl").read_text().splitlines()[-1])
    assert last["intervention"] == "anneal restarted" and last["ppo_iterations"] == resumed.state.ppo_iterations


def test_ppo_starts_with_less_exploration_noise_on_the_residual_arms(tmp_path):
    from ulc_teleop.controller.training.trainer import Trainer
    from ulc_teleop.robots.g1.joints import ARM_JOINTS, LEG_JOINTS

    trainer = Trainer(tmp_path, num_envs=2, nthread=1)
    trainer.start_ppo(initial_std=0.12, arm_std=0.05)  # both under the cpu profile's ceilings
    std = torch.exp(trainer.actor.distribution.log_std_param.detach()).numpy()
    np.testing.assert_allclose(std[ARM_JOINTS], 0.05, rtol=1e-6)
    np.testing.assert_allclose(std[LEG_JOINTS], 0.12, rtol=1e-6)


def test_the_cpu_profile_holds_the_residual_joints_and_legs_noise_under_their_ceilings_through_updates_and_loads(tmp_path):
    from ulc_teleop.controller.training.trainer import Trainer
    from ulc_teleop.robots.g1.joints import LEG_JOINTS

    trainer = Trainer(tmp_path, num_envs=4, nthread=1)
    trainer.start_ppo(initial_std=0.25, arm_std=0.1)
    log_std = trainer.actor.distribution.log_std_param
    with torch.no_grad():
        log_std.fill_(np.log(0.5))  # as if the entropy bonus had grown it
    trainer.save()  # a checkpoint from before the ceiling
    trainer.ppo(1, critic_warmup=0)
    std = torch.exp(log_std.detach()).numpy()
    np.testing.assert_allclose(std[[*ARM_JOINTS, *WAIST_JOINTS]], CPU_RESIDUAL_STD_MAX, rtol=1e-5)
    np.testing.assert_allclose(std[LEG_JOINTS], CPU_LEG_STD_MAX, rtol=1e-5)
    loaded = Trainer(tmp_path, num_envs=4, nthread=1)
    loaded.load()
    std = torch.exp(loaded.actor.distribution.log_std_param.detach()).numpy()
    np.testing.assert_allclose(std[[*ARM_JOINTS, *WAIST_JOINTS]], CPU_RESIDUAL_STD_MAX, rtol=1e-5)
    np.testing.assert_allclose(std[LEG_JOINTS], CPU_LEG_STD_MAX, rtol=1e-5)
    paper = Trainer(tmp_path / "paper", profile="paper", num_envs=4, nthread=1)
    assert paper.runner.alg.residual_std_max is None and paper.runner.alg.leg_std_max is None  # the paper's PPO has no ceiling


def test_holosoma_targets_step_with_the_env_and_feed_the_kickstart(tmp_path):
    from ulc_teleop.controller.training.kickstart import IMITATED_JOINTS
    from ulc_teleop.controller.training.trainer import Trainer

    trainer = Trainer(tmp_path, num_envs=8, nthread=1, kickstart_teacher="holosoma")
    env, alg = trainer.env, trainer.runner.alg
    targets = env.extra_observations["teacher"]
    obs = env.get_observations()
    phase = targets.policy._clock.phase.copy()
    np.testing.assert_array_equal(env.get_observations()["teacher"], obs["teacher"])  # asked again: cached
    np.testing.assert_array_equal(targets.policy._clock.phase, phase)  # and the teacher did not step twice
    arms = torch.as_tensor(ARM_JOINTS)
    assert torch.all(obs["teacher"][:, arms].abs() < 5.0)  # arms residual on the commanded joints
    trainer.start_ppo()
    trainer.ppo(2, critic_warmup=0)  # the group travels with the rollout
    assert "teacher" in alg.storage.observations
    obs = env.get_observations()
    for parameter in alg.actor.parameters():
        parameter.requires_grad_(True)

    def distance():
        with torch.no_grad():
            return float(torch.mean((alg.actor(obs) - obs["teacher"])[:, IMITATED_JOINTS] ** 2))

    before = distance()
    alg.learning_rate = 1e-3
    for _ in range(60):
        alg._imitate(obs, 1.0)
    assert distance() < 0.7 * before  # towards holosoma's actions (the fresh actor starts far from them)
    env.close()


def test_walking_guidance_imitates_only_walking_samples_at_the_teachers_height_and_persists(tmp_path):
    from dataclasses import replace

    from ulc_teleop.controller.training.kickstart import HEIGHT_INDEX, PLANAR_VELOCITY_INDICES, TORSO_INDICES
    from ulc_teleop.controller.training.trainer import Trainer

    trainer = Trainer(tmp_path, num_envs=4, nthread=1)
    alg = trainer.runner.alg
    alg.set_teacher(alg.actor)
    obs = torch.zeros(5, trainer.env.get_observations()["policy"].shape[1])
    obs[:, PLANAR_VELOCITY_INDICES[0]] = torch.tensor([0.3, 0.1, 0.3, 0.0, 0.0])
    obs[:, PLANAR_VELOCITY_INDICES[1]] = torch.tensor([0.0, 0.0, 0.0, 0.25, 0.0])
    obs[2, HEIGHT_INDEX] = -0.1  # a squat: holosoma does not know it
    obs[4, TORSO_INDICES[0]] = 0.3
    np.testing.assert_allclose(alg.sample_weights(obs), [1, 1, 1, 1, np.exp(-9)], rtol=1e-5)  # defaults: torso only
    alg.kickstart = replace(alg.kickstart, min_speed=0.2, height_sigma=0.05)
    np.testing.assert_allclose(alg.sample_weights(obs), [1, 0, np.exp(-4), 1, 0], rtol=1e-5, atol=1e-12)
    trainer.save()
    resumed = Trainer(tmp_path, num_envs=4, nthread=1)
    resumed.load()
    assert resumed.runner.alg.kickstart.min_speed == 0.2 and resumed.runner.alg.kickstart.height_sigma == 0.05
    assert Trainer(tmp_path / "fresh", num_envs=2, nthread=1).runner.alg.kickstart.min_speed == 0.0  # class default untouched


def test_the_cpu_profile_pulls_a_torso_far_off_its_command_through_the_wide_kernel():
    env = UlcEnv(task_cfg("cpu", 3), seed=0, nthread=1)
    m = env._measure()
    command = np.tile(C.DEFAULT, (3, 1))
    command[:, C.TORSO] = m["torso"]
    command[:, C.TORSO.start] += [0.0, 0.3, 0.5]  # on the command, 0.3 and 0.5 rad short of a twist
    wide, narrow = _kernels_of_one_step(env, m, command, "track_torso_coarse", "track_torso_yaw")
    sigma = env.cfg.rewards.track_torso_coarse[1]
    env.close()
    np.testing.assert_allclose(wide, np.exp(-np.array([0.0, 0.3, 0.5]) ** 2 / sigma**2), rtol=1e-9)
    assert narrow[2] < 0.01 and wide[1] - wide[2] > 3 * (narrow[1] - narrow[2])  # closing 0.5 → 0.3 rad pays 3× more
    assert TaskCfg().rewards.track_torso_coarse[0] == 0.0  # the paper's task has the σ = 0.2 kernels only


def test_the_cpu_profile_sets_new_goals_on_the_evaluations_cadence():
    from ulc_teleop.evaluation.harness import RESAMPLE_SECONDS

    cfg = task_cfg("cpu", 2)
    cfg.terminations.min_pelvis_height, cfg.terminations.max_tilt = -1.0, 4.0  # zero actions fall: no resets here
    env = UlcEnv(cfg, seed=0, nthread=1)
    every = int(round(RESAMPLE_SECONDS / 0.02))
    goal_calls = []
    set_goal = env.commands.set_goal

    def recording_set_goal(goal, env_ids):
        goal_calls.append(np.asarray(env_ids).tolist())
        set_goal(goal, env_ids)

    env.commands.set_goal = recording_set_goal
    envs_given_goals = []  # per step: the envs that got a new goal
    for _ in range(3 * every):
        goal_calls.clear()
        _, _, done, _ = env.step(torch.zeros(2, 29))
        assert not done.any()
        envs_given_goals.append(sorted(sum(goal_calls, [])))
    env.close()
    steps_with_goals = {step: envs for step, envs in enumerate(envs_given_goals, start=1) if envs}
    assert steps_with_goals == {every: [0, 1], 2 * every: [0, 1], 3 * every: [0, 1]}
    assert TaskCfg().commands.resample_seconds == 4.0  # the paper task's cadence is unchanged


def test_the_cpu_profile_shrinks_the_waist_actions_and_compensates_the_pelvis_tilt():
    from ulc_teleop.controller.frames import waist_angles_for_torso
    from ulc_teleop.controller.training.config import CPU_WAIST_TILT_ACTION_SCALE, CPU_WAIST_YAW_ACTION_SCALE
    from ulc_teleop.controller.ulc_policy import ACTION_SCALE

    env = UlcEnv(task_cfg("cpu", 2), seed=0, nthread=1)
    yaw, roll, pitch = WAIST_JOINTS
    assert env.action_scale[yaw] == CPU_WAIST_YAW_ACTION_SCALE < CPU_WAIST_TILT_ACTION_SCALE == env.action_scale[roll] == env.action_scale[pitch] < ACTION_SCALE
    assert np.all(np.delete(env.action_scale, WAIST_JOINTS) == ACTION_SCALE)
    env.physics.qpos[:, 3:7] = [[np.cos(0.15), 0.0, np.sin(0.15), 0.0], [np.cos(0.1), np.sin(0.1), 0.0, 0.0]]  # pitched 0.3, rolled 0.2
    command = np.tile(C.default_command(), (2, 1))
    command[:, C.TORSO] = [0.5, 0.1, 0.3]
    targets = env.joint_targets(np.zeros((2, 29)), command)
    np.testing.assert_allclose(targets[:, WAIST_JOINTS], waist_angles_for_torso(env.physics.qpos[:, 3:7], command[:, C.TORSO]))
    assert np.all(np.abs(targets[:, WAIST_JOINTS] - command[:, C.TORSO]).max(axis=1) > 0.15)
    env.close()
    paper = UlcEnv(TaskCfg(num_envs=2), seed=0, nthread=1)
    assert np.all(paper.action_scale == ACTION_SCALE)  # the paper task's
    assert not paper.cfg.actions.compensate_pelvis_tilt
    paper.close()


def test_export_carries_the_squat_lean_only_for_a_task_whose_goals_leaned(trainer, tmp_path):
    """The runtime leans every squat command by the metadata's table: a policy not trained so must not get one."""
    from ulc_teleop.controller.training.trainer import Trainer

    cpu = json.loads(trainer.export(tmp_path / "cpu", "cpu").with_suffix(".json").read_text())
    assert cpu["squat_torso_reach"] == trainer.env.squat_torso_reach is not None
    paper = Trainer(tmp_path / "paper_run", profile="paper", num_envs=2, nthread=1)
    meta = json.loads(paper.export(tmp_path / "paper", "paper").with_suffix(".json").read_text())
    assert meta["squat_torso_reach"] is None
