"""The ULC task as a composition of small config dataclasses (mjlab style).

Numbers are the ULC paper's (appendix tables) unless marked otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ulc_teleop.controller.integral_action import DEFAULT_GAIN, TORSO_INTEGRAL_LIMIT
from ulc_teleop.controller.safety import MAX_TILT
from ulc_teleop.controller.ulc_policy import ACTION_SCALE


@dataclass
class CommandsCfg:
    resample_seconds: float = 4.0
    interval: float = 1.0  # quintic interpolation time T_interval
    delay_p: float = 0.5  # stochastic delayed release Bernoulli p
    standing_fraction: float = 0.1  # share of velocity goals that are exactly zero (our choice)
    # Share of goals whose height/torso/arm fields are each, with probability 1/2, at an end
    # of the α-scaled range (our choice).  The runtime clamps a command beyond the trained
    # ranges onto the faces and corners of that box, and the console's sliders end there,
    # but uniform sampling almost never visits them: at α3 = 0.1 a policy that tracked its
    # box (no falls) fell in 27 of 30 whole-space evaluation episodes (docs/results.md).
    extreme_fraction: float = 0.25
    # Share of goals that only walk: height, torso and arms at their defaults (our choice; the cpu
    # profile's).  With α2 = 0.85 and α3 = 0.25 uniform sampling put 0.27 % of goals within 5 cm
    # of the default height and 0.1 rad of the upright torso, the operator's most common command
    # (docs/results.md, item 28).
    locomotion_fraction: float = 0.0
    # Goals' torso pitch raised to the lowest the balanced squat at their height allows for their
    # twist (``ulc_policy.lean_for_squat``), as the runtime raises every command: below ~0.53 m an
    # upright torso is not balanced, and the policy stepped backwards to hold it (items 46, 50).
    lean_for_squat: bool = False


@dataclass
class ActionsCfg:
    # Integral action on the arm targets, 1/s (our choice; ``integral_action.ArmIntegrator``): the
    # policy's arms stood 0.077 rad off target, the arm kernel 0.41 under T3's 0.5 gate.
    arm_integral_gain: float = DEFAULT_GAIN
    # Integral action on the waist targets from the torso orientation error, 1/s (our choice, since
    # 205.5 M steps; ``integral_action.TorsoIntegrator``): held, the policy twisted, pitched and rolled
    # its torso 0.04-0.1 rad short of the command, and T3's torso kernel held α3 at its 0.8 gate.
    # 0.5, not 2.0, since 221.7 M steps (session 12): trained 12.6 M steps with 2.0 the policy walked
    # worse (velocity kernel 0.76 -> 0.70, arm kernel 0.55 -> 0.47, whole-space E_v 0.314, E_w 0.349);
    # run at 0.5 without retraining, the same checkpoint scored E_v 0.284, E_w 0.282 and E_y 0.38
    # (0.33 at 2.0, 0.46 for v7 without one), and in the training env its deterministic torso kernel
    # stayed at 0.80 (0.83 at 2.0, 0.72 at 0) while the velocity kernel rose 0.752 -> 0.765 and the
    # arm kernel 0.546 -> 0.570.
    torso_integral_gain: float = 0.5
    # How far (rad per waist joint) the torso integrator may move the waist targets; in each
    # policy's metadata (``torso_integral_limit``; older policies ran at the default).
    torso_integral_limit: float = TORSO_INTEGRAL_LIMIT
    # What the policy's action is scaled by on the waist's yaw, roll and pitch (the other joints:
    # ``ulc_policy.ACTION_SCALE``, 0.25 as in the paper).  The waist is residual on the torso
    # command, and the policy learnt to work against large ones: held at torso yaw 1.5 rad its yaw
    # residual was −0.56 rad, at roll 0.3 its roll residual −0.50 (docs/results.md, item 38).
    # ``task_cfg`` shrinks it in the cpu profile (item 40).
    waist_action_scale: tuple[float, float, float] = (ACTION_SCALE, ACTION_SCALE, ACTION_SCALE)
    # The waist's residual is on the angles that put the torso at its command with the pelvis
    # tilted as it is measured (``frames.waist_angles_for_torso``), not on the command's angles,
    # which do so only with the pelvis level.  A squat pitches the pelvis forward 0.3-0.76 rad
    # (``posture.pelvis_pitch``) and the residual was what undid it, so shrinking the residual
    # made walking while squatting worse (docs/results.md, item 45).  In each policy's metadata
    # (``compensate_pelvis_tilt``; older policies ran without).
    compensate_pelvis_tilt: bool = False


@dataclass
class ObservationsCfg:
    # uniform noise half-widths
    ang_vel_noise: float = 0.2
    gravity_noise: float = 0.05
    joint_pos_noise: float = 0.01
    joint_vel_noise: float = 1.5


@dataclass
class RewardsCfg:
    """weight, and σ for the exp kernels (reward = w·exp(−err²/σ²)).

    Two of the paper's terms are not here: the stumble term (−2·Σ 1(‖f_xy‖ > 5|f_z|)) and the
    non-ankle contact term (−1 per contact over 1 N).  The training collision profile lets only
    the feet touch the floor, and the feet's touch sensors give the normal force alone, so
    neither can be measured (nor can a knee or hand touch the floor in training or evaluation).
    """

    track_velocity: tuple[float, float] = (1.0, 0.5)
    # A second, sharper velocity kernel (our choice; weight 0, off, in the paper's task).  With
    # σ = 0.5 a robot standing still under the evaluation's commands keeps 0.63 of the term, so
    # walking at 40 % of a command and at 80 % of it differ by little (``task_cfg``).
    track_velocity_fine: tuple[float, float] = (0.0, 0.25)
    track_yaw_rate: tuple[float, float] = (1.25, 0.5)
    # The same for the yaw rate (our choice; weight 0, off, in the paper's task): σ = 0.5 rad/s
    # keeps 0.73 of the term at a 0.28 rad/s error, what torso twists cost turning (``task_cfg``).
    track_yaw_rate_fine: tuple[float, float] = (0.0, 0.25)
    track_height: tuple[float, float] = (1.0, 0.4)
    track_arms: tuple[float, float] = (1.0, 0.35)
    track_torso_yaw: tuple[float, float] = (0.25, 0.2)
    track_torso_roll: tuple[float, float] = (0.25, 0.2)
    track_torso_pitch: tuple[float, float] = (0.5, 0.2)
    # A wider kernel on the whole torso error ‖(e_yaw, e_roll, e_pitch)‖ (our choice; weight 0, off,
    # in the paper's task).  At σ = 0.2 an error of 0.5 rad keeps 0.2 % of an axis's term, so
    # nothing pulls a torso that stops well short of a large command (``task_cfg``).
    track_torso_coarse: tuple[float, float] = (0.0, 0.5)
    com_over_feet: tuple[float, float] = (0.5, 0.2)
    com_while_walking: bool = True  # False: commands to walk (|cmd| > 0.1) score the CoM term's full value
    termination: float = -200.0
    lin_vel_z: float = -1.0
    power: float = -0.001
    joint_acc: float = -2.5e-7
    action_rate: float = -0.1
    # −w·‖a_arms‖² on the residual arm actions (our choice; 0, off, in the paper's task, which has
    # no arm integrator).  The integrator cancels any steady residual, so the reward has no
    # gradient against one and it drifts until the integrator saturates (``task_cfg``).
    arm_action: float = 0.0
    base_orientation: float = -5.0
    # How the base-orientation term treats pelvis tilt.  False (the paper's): pitch not charged while
    # the torso pitch command is non-zero (|cmd| ≥ 0.05), which in the whole command space is
    # nearly always, and charged beyond the squat's (``posture.pelvis_pitch``) otherwise; roll charged
    # unless the torso roll command is non-zero.  True (our choice): pitch and roll charged beyond
    # what the command needs (``posture.pelvis_tilt_allowance``: a bend past the waist's reach tilts
    # the pelvis about the twisted torso's pitch axis, so a bow twisted sideways may roll it).
    pelvis_tilt_by_need: bool = False
    joint_limits: float = -2.0
    waist_torque_limits: float = -2.0
    hip_yaw_ankle_roll_deviation: float = -0.15
    hip_roll_deviation: float = -0.3
    # What the two deviation terms charge from.  False (the paper's): the default pose.  True (our
    # choice): the joints' distance outside the range between the default and the balanced bow the
    # torso command asks for (``posture.bow_leg_allowance``): a bow turned aside rolls the pelvis on
    # both hip rolls, about 0.45 rad each at a 0.4 rad tilt, which the default-pose terms charge
    # 0.39 per second in all.  Commands the waist bends for alone are charged as the paper's.
    leg_deviation_by_need: bool = False
    # With ``leg_deviation_by_need``, whether commands to walk or turn (|(vx, vy, ωz)| > 0.1, the
    # air-time term's) keep the paper's charge from the default: those two terms are what keeps a
    # gait's hip yaw and roll clean, and the run walked shorter after the allowance (results item 57).
    leg_allowance_standing_only: bool = False
    feet_air_time: float = 0.3
    feet_slip: float = -0.25
    feet_force: float = -3e-3
    both_feet_air: float = -1.0
    feet_orientation: float = -0.5


@dataclass
class TerminationsCfg:
    min_pelvis_height: float = 0.2
    max_tilt: float = MAX_TILT  # the safety layer's: an episode ends where the robot would damp
    episode_seconds: float = 20.0


@dataclass
class EventsCfg:
    # The floor's friction coefficient (MuJoCo takes the larger of the floor's and the feet's 0.6).
    # MuJoCo's contact has one sliding coefficient, so the paper's dynamic friction [0.4, 0.7] has
    # no separate place, and restitution [0, 0.005] is not randomised (its soft contacts do not bounce).
    static_friction: tuple[float, float] = (0.7, 1.0)
    wrist_mass: tuple[float, float] = (0.0, 2.0)
    # Share of resets that put the top of ``wrist_mass`` on both wrists (our choice): a
    # carried box, the evaluation's loaded scenario.  Uniform loads give both wrists more
    # than 1.8 kg in 1 % of episodes, and at 69 M steps the policy fell in 31 % of the loaded
    # evaluation's episodes against 4 % without the load (docs/results.md).
    heavy_load_fraction: float = 0.25
    # Added to one body's mass at every reset: the paper's base mass ±5 kg, on the 7.8 kg torso as
    # Isaac Lab's G1 tasks put it.  Until 565.4 M steps it went on the 3.8 kg pelvis, whose mass it
    # made negative in 12 % of the resets (MuJoCo accepts that: gravity pushed that body up).
    base_mass: tuple[float, float] = (-5.0, 5.0)
    base_mass_body: str = "torso_link"
    reset_joint_noise: float = 0.05
    # Share of resets that start in a balanced bow past the waist's reach, twisted anywhere in α3's
    # range (our choice; the paper starts every episode standing), its torso goal held for the first goal's
    # time: reference-state initialisation (``posture.bow_posture``), so PPO sees the states
    # a deep bow holds in, which a policy that stops at the waist's reach never visits.
    bow_start_fraction: float = 0.0


@dataclass
class CurriculumCfg:
    every_updates: int = 50
    step: float = 0.05
    alpha2_cap: float = 0.98
    alpha3_cap: float = 1.0
    height: float = 0.85
    velocity: float = 0.8
    hip: float = 0.2
    upper: float = 0.8
    torso: float = 0.8
    t3_after_alpha2: float = 0.98  # T3 opens once α2 reaches this; the paper's: the α2 cap (strictly after T2)


@dataclass
class KickstartCfg:
    """Imitation of the frozen distilled actor during PPO (``kickstart.KickstartPPO``)."""

    weight: float = 0.3  # at the first PPO update, annealed linearly to 0 (1.0 overrode balance: see the run log)
    decay_iterations: int = 1500
    torso_sigma: float = 0.1  # rad: samples commanded to bend or twist the torso are imitated less
    # Walking guidance on a run that stopped walking (``train --kickstart-min-speed/--kickstart-height-sigma``):
    # only samples commanded to walk, at about the teacher's own height, are imitated.
    min_speed: float = 0.0  # m/s: samples with a slower velocity command (vx, vy) are not imitated
    height_sigma: float | None = None  # m: samples commanded off the default height imitated less (None: all, squat-shifted)


@dataclass
class TaskCfg:
    num_envs: int = 64
    decimation: int = 4
    commands: CommandsCfg = field(default_factory=CommandsCfg)
    actions: ActionsCfg = field(default_factory=ActionsCfg)
    observations: ObservationsCfg = field(default_factory=ObservationsCfg)
    rewards: RewardsCfg = field(default_factory=RewardsCfg)
    terminations: TerminationsCfg = field(default_factory=TerminationsCfg)
    events: EventsCfg = field(default_factory=EventsCfg)
    curriculum: CurriculumCfg = field(default_factory=CurriculumCfg)


SYMMETRY_MODES = ("off", "augment", "mirror-loss", "mirror-average")


@dataclass(frozen=True)
class SymmetryCfg:
    """Left-right mirror symmetry in PPO (rsl-rl's ``Symmetry`` extension, mirrors from ``symmetry.py``).

    ``augment`` adds mirrored copies of every sample to each PPO mini-batch.
    On 2 cores the update already takes about half of an iteration (256
    envs, medians: collection 0.86 s, update 0.95 s) and mirroring made it
    4 s, while more real envs cost collection time only.  ``mirror-loss``
    instead adds ``mirror_loss_coeff`` times the mean squared difference
    between the actor's actions in the mirrored states and the mirror of its
    actions (Mittal et al., ICRA 2024), on a sampled share of each mini-batch.
    ``mirror-average`` trains the actor averaged with its mirror image
    (``symmetry.MirrorAveragedMLPModel``), the actor that ships: exactly
    symmetric, so no loss is needed.
    """

    mode: str = "off"  # one of SYMMETRY_MODES
    mirror_loss_coeff: float = 0.1
    mirror_loss_fraction: float = 0.25  # of each mini-batch (``symmetry.SampledMirrorLoss``)

    def __post_init__(self):
        if self.mode not in SYMMETRY_MODES:
            raise ValueError(f"symmetry mode must be one of {SYMMETRY_MODES}, not {self.mode!r}")


NO_SYMMETRY = SymmetryCfg()


# Ceiling on the action noise of the joints whose actions are residual on commanded angles (arms
# and waist), applied after every update (our choice; the cpu profile's, since 200.1 M steps).  The
# entropy bonus grows every joint's noise, and a one-off reset (0.25, arms 0.1, at 99.2 M steps)
# had grown back to 0.44 by 199.5 M: 0.11 rad of white noise on each arm and waist target.  The
# curriculum gates read the kernels of this noisy policy.  Measured on that checkpoint in the
# training env (128 envs, 10 s), deterministic / with its noise / with arm and waist noise ≤ 0.2:
# arm kernel 0.69 / 0.52 / 0.63, torso 0.816 / 0.780 / 0.803, velocity 0.81 / 0.75 / 0.77; the
# noise alone held α3 at T3's 0.8 torso gate.  Lowered to 0.1 at 561.2 M steps, with the legs' (below),
# and to 0.07 at 738 M steps.
CPU_RESIDUAL_STD_MAX = 0.07

# Ceiling on the legs' action noise (the cpu profile's, since 254.6 M steps).  By then the entropy
# bonus had grown it to 0.42–0.57, and on the 237.3 M checkpoint (training env, 128 envs, same seeds)
# the yaw-rate kernel read 0.742 deterministic, 0.608 with the legs' noise capped at 0.3 and 0.579
# with it (torso 0.721 / 0.720 / 0.718): the noise drowns the turning signal PPO learns from,
# while the run's deterministic policy turned worse (E_ω 0.265 at 251.2 M) than v7 (0.226).  Under
# the ceiling its whole-space E_ω was 0.229 at 273.4 M (v8; docs/results.md item 37).  From 561.2 M
# steps 0.2 (arms and waist 0.1): every joint's noise had sat at its ceiling for 300 M steps while the
# deterministic policy, which is what runs, swung between checkpoints (docs/results.md item 54).
# From 738 M steps 0.15 (arms and waist 0.07): the noise had sat at those ceilings for another 175 M
# steps while the training kernels stayed flat from 684 M; PPO trains the noisy policy, the robot
# runs the mean, and less noise was meant to narrow that gap late in the run.  16 M steps on it
# is a wash, E_v 0.005 better and E_h, E_p 0.004-0.005 worse, kept (docs/results.md items 63–65).
CPU_LEG_STD_MAX = 0.15


# Time constant, in env steps, of the running average of the actor's weights that a run exports by
# default (``averaging.ActorAverage``).  Its mean age equals a uniform mean over 20 M steps, the span of
# the five checkpoints ``ulc_g1_v9`` averages (docs/results.md item 53).
ACTOR_AVERAGE_HORIZON_STEPS = 10_000_000
ACTOR_WEIGHTS = ("average", "last")  # what a run exports: that average, or the weights PPO last updated


def ppo_cfg(profile: str, symmetry: SymmetryCfg = NO_SYMMETRY) -> dict:
    """rsl-rl runner config: the paper's hyperparameters, or what 2 CPU cores afford (symmetry: see ``SymmetryCfg``)."""
    paper = profile == "paper"
    hidden = [1024, 512, 512, 256] if paper else [256, 256, 128]
    policy = {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "elu", "obs_normalization": True}
    algorithm = {
        "class_name": "ulc_teleop.controller.training.kickstart:KickstartPPO",  # rsl-rl PPO + an annealed imitation term
        "num_learning_epochs": 5, "num_mini_batches": 4, "clip_param": 0.2, "gamma": 0.99, "lam": 0.95, "entropy_coef": 0.006, "learning_rate": 1e-3, "schedule": "adaptive",
        "desired_kl": 0.01, "max_grad_norm": 1.0, "value_loss_coef": 1.0,
    }
    if not paper:
        algorithm["residual_std_max"] = CPU_RESIDUAL_STD_MAX
        algorithm["leg_std_max"] = CPU_LEG_STD_MAX
    actor_class = "ulc_teleop.controller.training.symmetry:MirrorAveragedMLPModel" if symmetry.mode == "mirror-average" else "MLPModel"
    if symmetry.mode in ("augment", "mirror-loss"):
        algorithm["symmetry_cfg"] = {"data_augmentation_func": "ulc_teleop.controller.training.symmetry:augment",
                                     "use_data_augmentation": symmetry.mode == "augment",
                                     "use_mirror_loss": symmetry.mode == "mirror-loss",
                                     "mirror_loss_coeff": symmetry.mirror_loss_coeff,
                                     "mirror_loss_fraction": symmetry.mirror_loss_fraction}
    return {
        "num_steps_per_env": 24,
        "logger": {"class_name": "ulc_teleop.controller.training.trainer:shared_summary_writer"},
        "save_interval": 1000000,  # checkpoints are written by our trainer on a wall-clock schedule
        "obs_groups": {"actor": ["policy"], "critic": ["policy", "privileged"]},
        "algorithm": algorithm,
        "actor": {**policy, "class_name": actor_class, "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "log"}},
        "critic": dict(policy),
    }


PROFILES = {"paper": 8192, "cpu": 256}  # envs: 256 is where 2 cores peak (5,600 env steps/s)


# The cpu profile's scale on the waist-yaw action (the paper's: ``ACTION_SCALE``, 0.25); see ``task_cfg``.
CPU_WAIST_YAW_ACTION_SCALE = 0.05
CPU_WAIST_TILT_ACTION_SCALE = 0.1  # the waist roll's and pitch's

# The cpu profile's weight on the base-orientation term (the paper's: −5.0), since 576.1 M steps
# (session 33).  v9 and the run's policy stand with the pelvis pitched 0.25–0.30 rad forward beyond
# anything the command needs (v8: 0.11), which the term charges only 0.43 reward/s of 13.8 at
# standing: the waist then sits near its back limit (a backward lean held at −0.45 rad reaches
# −0.27, arms raised forward pitch the torso 0.36–0.66 rad), and on a twisted torso the forward
# pelvis appears as roll the waist roll must spend its ±0.52 rad on (docs/results.md items 54–55).
CPU_BASE_ORIENTATION = -10.0


def task_cfg(profile: str, num_envs: int | None = None) -> TaskCfg:
    """The task for a profile: the paper's gates, or the cpu profile's.

    The cpu profile's velocity gate is R_vel ≥ 0.66, not the paper's 0.8
    (what a policy trained from scratch on 8192 envs reaches, which 2 cores
    cannot afford before T2 and T3 even start).  It was 0.6 (the distilled
    actor's level) until session 4 measured that a robot standing still scores
    0.62 on these goals (10 % of them standing): the T3 line then passed the
    gate at 0.62–0.63 while it stopped walking forward (+0.01 m/s held under a
    0.5 m/s command; the checkpoint before T3, scoring 0.67, walked at +0.23).  It also checks
    the gates every 20 updates instead of 50 (each check still sees 20 × 24
    steps of every env).

    And it tracks height with σ = 0.15 m instead of 0.4 m.  With 0.4 a policy
    that never bends its knees scores R_height ≈ 0.83 over the α2 = 0.65
    range, so it passes the 0.85 gate while ignoring the command (measured:
    the warm-started policy stood at 0.767 m for targets 0.7, 0.6 and 0.5 m),
    and the reward for squatting is too flat for 2 cores' worth of samples to
    find; with 0.15 the same policy scores about 0.4, and the gate means
    |Δh| ≲ 6 cm.

    T3 (torso and arms) opens at α2 = 0.7 beside T2
    (``CurriculumCfg.t3_after_alpha2``) instead of at the α2 cap: on 2 cores
    α2 took 9 M steps for its step from 0.7 to 0.75, so the paper's order
    would leave T3 out of reach of this compute.  A first opening at α2 = 0.6,
    with the waist learnt from the torso rewards alone, was undone: the torso
    kernel stayed at what an ignored command scores (0.77), within 500
    updates of α3 reaching 0.1 the velocity kernel fell from 0.63 to 0.55 and
    the episodes from 850 to 680 steps.  The waist is now residual on the
    torso command (``ulc_policy.RESIDUAL_JOINTS``).  T3's arm gate was R_upper ≥ 0.5, not
    0.8 (0.4 since session 13, below): with the arms at their default the policy held R_upper at 0.70–0.74
    for 2,500 updates, at 0.665–0.676 once α3 = 0.05 moved them, and at
    0.51–0.53 for 550 updates at α3 = 0.1 while the velocity and torso kernels
    recovered (the arms' 10 Hz PD gains let 0–2 kg wrist loads sag them), so
    0.8 would never open.  0.5 still means ‖Δq_arms‖ ≤ 0.29 rad over the 14
    joints, a mean joint error of about 0.06 rad (the outside check allows 0.12).
    The velocity reward's weight is 2.0, not 1.0 (since 63.3 M steps, session
    4): with T3's perturbations the policy gave up walking for balance, and
    at weight 1.0 walking earned only 1.0 × (0.67 − 0.62) per second over
    standing still.  And the CoM-over-feet term charges only commands to
    stand (since 99.2 M steps, session 6): a walking gait carries the CoM
    ahead of the feet by design (holosoma walking 0.4 m/s in this env scores
    0.21 of its 0.5, a robot standing 0.48), so the term pushed against the
    first forward lean of every step while the policy stood under forward
    commands.  The yaw-rate reward's weight is 2.5, not 1.25 (since 120.6 M
    steps, session 7): doubling the velocity weight alone had halved turning's
    share of the reward, and the policy turned at 0.65 rad/s under a held 1.0
    while holosoma's turning in the same env earned 0.47 reward/s more from
    that term (0.91 in all; ``benchmarks/reward_breakdown.py --vx 0 --wz 1``).
    A second velocity kernel with σ = 0.25 m/s and weight 1.0 rewards walking
    at the commanded speed rather than near it (since 158 M steps, session 9):
    held at vx = 0.5 the policy walked +0.20 m/s and its velocity term earned
    1.31 reward/s against holosoma's 1.67 at +0.40 m/s in the same env; the
    whole-space evaluation's E_v (0.35) was what standing still scores (0.34),
    and the sharper kernel scores those two walks 0.23 and 0.86.  The gates
    still read the σ = 0.5 kernel, so they mean what they meant.
    The residual arm actions cost 0.01·‖a_arms‖² (since 164 M steps, session
    9).  The arm integrator (``integral_action.ArmIntegrator``) cancels a steady residual, so
    nothing held the residual's bias down: at 162.9 M steps the actor's mean
    arm actions reached −2.2 (−0.55 rad) on the right wrist roll and yaw,
    ‖0.25·a_arms‖ averaged 1.41 rad over the 14 joints, and the integrators
    sat at their ±0.5 rad limit 68–69 % of the time on those two joints (up
    to 26 % on six others), where they can no longer correct anything: the arm
    kernel stood at 0.41–0.46 against T3's 0.5 gate.  The charge is 0.05, not
    0.01, since 181.5 M steps (session 10): 16 M steps after the re-centring
    the right wrist roll and yaw had drifted back to −1.95 and −2.15, their
    integrators saturated 29 % and 50 % of the time, and the training arm
    kernel fell from 0.48 to 0.43.
    The torso rewards weighed twice the paper's, 0.5 / 0.5 / 1.0 for yaw, roll
    and pitch (since 165.8 M steps, session 9; roll and pitch: below).  Raising the velocity and
    yaw-rate terms had cut the torso's share of the tracking weight from 19 %
    to 12 %, and with T3's arm gate open (arm kernel 0.55 once re-centred,
    ``recentre``) the torso kernel held α3: 0.73 / 0.73 / 0.78 against the
    0.8 gate, the torso rolling 0.109 rad off a command whose mean size was
    0.073 rad.  Doubled, the share is back at 21 %.  T2's height gate is
    R_height ≥ 0.8 with the σ = 0.15 kernel, not 0.85 (since 175.6 M steps,
    session 10): 0.8 still means |Δh| ≲ 7 cm, inside the outside check's
    E_h ≤ 0.08, and the whole-space E_h was already 0.055, but over the last
    12 M steps the kernel stayed at 0.81–0.84 (the squats below about 0.55 m
    that the policy does not reach) and held α3, and with it every torso
    and arm range, at 0.35.  And the height reward weighs 2.0, not 1.0
    (since 177.9 M steps, session 10), for the same reason as the torso's:
    the raised velocity, yaw-rate and torso terms had cut its share of the
    tracking weight from the paper's 19 % to 10 %, and the policy stood
    6 cm under a 0.75 m command (0.692 m held; 0.66–0.68 m walking) and
    compressed its squats (0.528 m for 0.45), a steady error the kernel
    charged only 0.15 of a 1.0 weight for.  A fifth of its goals only walk (``CommandsCfg.locomotion_fraction``, since
    105.6 M steps): as α2 and α3 widened, goals near the default height and
    torso became rare and the policy lost exactly the plain walking the
    operator asks for most.  T3's torso gate is R_torso ≥ 0.7, not 0.8 (since
    234.6 M steps, session 13): from α3 = 0.3 to 0.55 (120–235 M steps) the
    kernel sat at 0.74–0.80 and each 0.05 step took 15–25 M steps, which puts
    the full ranges 150 M steps (15 hours of these cores) away, and the
    evaluation clamps commands beyond the trained ranges: at α3 = 0.55 that
    clamping alone costs a uniform torso-yaw command 0.27 rad of E_y.  0.7
    still means a torso error of about 0.12 rad on each axis, inside the
    outside check's E_y, E_p, E_r ≤ 0.15.  For the same reason T3's arm gate
    is R_upper ≥ 0.4 since 236.8 M steps (session 13): with the torso gate at
    0.7, α3 went 0.55 → 0.65 in 0.6 M steps and the arm kernel then sat at
    0.45–0.49 under the 0.5 gate, while the evaluation's arm goals (within 50 %
    of the way to each joint limit) lie inside the trained range from α3 = 0.5
    on.  0.4 means ‖Δq_arms‖ ≤ 0.34 rad, a joint error of about 0.09 rad (the
    outside check allows 0.12).  A wider torso kernel, σ = 0.5 rad on the
    whole torso error with weight 1.0, joins the three σ = 0.2 ones (since
    279.2 M steps, session 15): held 5 s, ulc_g1_v8 twisted 1.21 rad for 1.5
    and rolled 0.15 for 0.3, its waist residual working against the command
    (0.25·a = −0.56 and −0.50 rad) and the torso integrator at its 0.3 rad
    limit; the σ = 0.2 kernels keep 12 % of their value at a 0.3 rad error
    and nothing at 0.5, the wide one 70 % and 37 %.  The gates still read the
    σ = 0.2 kernels.  Goals change every 2 s, not 4 (since 299.9 M steps,
    session 16), the cadence of the evaluation (``harness.RESAMPLE_SECONDS``)
    and of an operator at the console: with v8 over the evaluation's velocity
    goals alone E_v was 0.223 m/s in the second half-second of each goal's
    1 s ramp and 0.111 in its last half-second, over the whole space 0.328
    and 0.221 (E_ω 0.314 and 0.183; ``benchmarks/velocity_breakdown.py``),
    and at 4 s the ramps are a quarter of the training samples, not half.
    By 315.5 M steps the whole-space E_ω went 0.248 → 0.220 and E_v 0.247 →
    0.243, while E_y rose 0.288 → 0.329 (results item 39).  The waist-yaw
    action is scaled by 0.05, not 0.25 (``CPU_WAIST_YAW_ACTION_SCALE``, since
    323.1 M steps, session 17): the policy's yaw residual worked against large
    torso twists, and run with its yaw residual scaled down so, without
    retraining, ulc_g1_v8's whole-space E_y went 0.366 → 0.178 (0.154 with
    none) at the cost of E_v 0.231 → 0.268 and E_ω 0.229 → 0.320, with no
    falls (5 seeds; results item 40).  T3's gates are rescaled for the 2 s
    cadence (arms 0.2, torso 0.64, since 328.7 M steps): over the first 1 M
    steps after the switch the kernels the gates read fell from arms 0.46 to
    0.234 and torso 0.670 to 0.612 (velocity 0.755 → 0.70, still above its
    gate), while the evaluation's E_a stayed 0.070 and its E_ω improved: the
    gates measured the ramps' share of the samples, not the policy, and the
    arm gate held α3 whatever the policy did.  Judging only the envs whose
    goal had finished its ramp (327.2–328.7 M steps, tried) lifted the arm
    kernel to only 0.26.  Pelvis pitch is charged by what the command needs
    (``RewardsCfg.pelvis_tilt_by_need``, since 347.2 M steps, session 18; pitch only until 595 M): with
    the paper's mask it was free whenever the torso pitch command was not zero,
    and over the whole command space the 338.8 M policy held its pelvis 0.36 rad
    forward on average, so a backward lean left its waist at the limit (E_p
    0.230 on pitch goals below zero) and a deep bend got nothing from the hips
    (pelvis 0.356 there, 0.335 on small bends).  A second yaw-rate kernel
    with σ = 0.25 rad/s and weight 1.25 (half the σ = 0.5 one's, as for the
    velocity) rewards turning at the commanded rate (since 371.0 M steps,
    session 19): over the evaluation's goals the 369.7 M policy turned with
    E_ω 0.150 rad/s under velocity goals alone, 0.237 with torso-yaw goals
    added (0.28 while the twist ramps), 0.367 over the whole space, and the
    σ = 0.5 kernel pays 0.91 and 0.73 of its weight for errors of 0.15 and
    0.28, the sharp one 0.70 and 0.29 (``benchmarks/velocity_breakdown.py``).
    The sharp velocity kernel's weight is 2.0, not 1.0 (since 391.3 M steps,
    session 20): the 389.2 M policy walked at 72 % of a held 0.5 m/s command,
    its whole-space E_v (0.281) was barely below a robot standing still
    (0.337), and the velocity kernel T3's gate reads (0.625–0.656) stayed
    under its 0.66, which with the arm and torso gates held α3 at 0.80 from
    352.5 M steps; closing that 0.14 m/s gap paid 0.42 reward per second, now 0.69.
    The torso roll and pitch rewards weigh four times the paper's, 1.0 and 2.0
    (since 416.8 M steps, session 21): held 5 s, the 413.7 M policy's waist
    residual cancelled most of each roll and pitch command (0.25·a = −0.49 rad
    against a 0.3 rad roll, −0.84 against a 0.8 rad bend, its target near
    zero), so the torso rolled 0.21 for 0.3 and bent 0.52 for 0.8, and the
    whole-space E_p and E_r stayed at 0.245 and 0.168 (``benchmarks/torso_breakdown.py``).
    With that residual zeroed the torso rolled 0.33 and bent 0.61, but the legs,
    not trained for it, drifted: for the 0.8 rad bend the velocity and
    yaw-rate terms lost 1.45 reward/s, where the torso terms gained 0.39 at
    twice the paper's weights, 0.65 at four times (``benchmarks/reward_breakdown.py
    --torso 0 0 0.8 --against no-waist-residual``; results item 44).  Bending
    while standing still is the skill to learn, and it pays twice as much now.
    Scaled alone to 0.1 like the yaw's, the waist roll and pitch actions,
    from 434.0 M to 447.4 M steps (session 22, then resumed from 434.0 M), the
    torso followed held commands better (pitch 0.8 → 0.65, not 0.57; roll 0.3 →
    0.29, not 0.19) and the whole-space E_r went 0.167 → 0.162, but walking
    while squatting got worse (E_v at 0.45 m 0.167 → 0.232; whole E_v 0.264 →
    0.280), since the residual is what keeps the torso upright over a pitched
    pelvis faster than the torso integrator can, and T3's torso roll kernel
    under wrist loads fell 0.645 → 0.500, moving α3's gate out of reach
    (results item 45).  So the waist's residual is now on the angles that undo
    the measured pelvis tilt (``ActionsCfg.compensate_pelvis_tilt``), and with
    that the roll and pitch actions are scaled by 0.1 (both since 440.8 M
    steps, session 23): the residual no longer has the squat's tilt to undo,
    and a smaller one cancels less of the torso command.  Goals lean the torso
    forward as far as the balanced squat at their height needs (since 452.9 M
    steps, session 23; ``CommandsCfg.lean_for_squat``), as the runtime does with
    every command: held at 0.35 m with the torso upright, the 442.2 M policy
    walked backwards at 0.44 m/s, the reward's best answer to a pose it cannot
    balance in; since 493.6 M steps (session 27) that lean follows the torso's twist, as
    the squat's forward pelvis pitches a torso turned sideways or back by less or not at all
    (results item 50).  Feeding the legs' targets 0.3 of a deep bow's balanced posture
    was tried from 463.9 M to 478.3 M steps (sessions 24-25) and undone: held at a
    1.2 rad bow that policy ran backwards at 1.1-1.4 m/s (results item 48).
    Half the resets start in a balanced bow past the waist's reach with that
    bow as the first goal (``EventsCfg.bow_start_fraction``, session 26):
    started so, in bows of 0.53-1.13 rad, the 463.9 M policy stood up to
    0.69-0.75 rad within a second, without falling, as from standing it
    stops there; PPO had never seen a deep bow held.
    The base-orientation term weighs twice the paper's (``CPU_BASE_ORIENTATION``,
    since 576.1 M steps, session 33): the policy held its pelvis 0.25–0.30 rad
    forward while standing, past what any command needs.  Since 594 M steps
    (session 34) the tilt a deep bow needs follows the torso's twist, rolling the
    pelvis for a bow turned sideways (``posture.pelvis_tilt_allowance``), and the
    bow starts are twisted anywhere in α3's range (``posture.bow_posture``):
    twisted 1.6 rad the shipped v9 bent its torso 0.50 of a 0.9 rad bow with
    the pelvis pitched 0.33 rad forward, about the wrong axis, and never rolled.
    Since 616.2 M steps (session 35) the hip-roll and hip-yaw/ankle-roll deviation
    terms charge the legs only past that bow's balanced posture
    (``RewardsCfg.leg_deviation_by_need``): 21 M steps after the roll became free of the
    base-orientation term the policy still rolled 0.02 rad of the 0.4 a bow turned 1.6 rad
    needs, and the deviation terms charged that bow's legs 0.39 per second.
    Since 634 M steps (session 36) that allowance holds only for goals that stand
    still (``RewardsCfg.leg_allowance_standing_only``): with it on for every goal
    the policy walked shorter (held vx 0.40 reached 0.27, v9 0.34; results item 57).
    Every other threshold and weight is the paper's.
    """
    cfg = TaskCfg(num_envs=num_envs or PROFILES[profile])
    if profile == "cpu":
        cfg.curriculum.velocity = 0.66
        cfg.curriculum.height = 0.8
        cfg.curriculum.every_updates = 20
        cfg.rewards.track_height = (2.0, 0.15)
        cfg.rewards.track_velocity = (2.0, cfg.rewards.track_velocity[1])
        cfg.rewards.track_yaw_rate = (2.5, cfg.rewards.track_yaw_rate[1])
        cfg.rewards.track_velocity_fine = (2.0, cfg.rewards.track_velocity_fine[1])
        cfg.rewards.track_yaw_rate_fine = (1.25, cfg.rewards.track_yaw_rate_fine[1])
        cfg.rewards.arm_action = -0.05
        for term, factor in (("track_torso_yaw", 2.0), ("track_torso_roll", 4.0), ("track_torso_pitch", 4.0)):
            weight, sigma = getattr(cfg.rewards, term)
            setattr(cfg.rewards, term, (factor * weight, sigma))
        cfg.rewards.track_torso_coarse = (1.0, cfg.rewards.track_torso_coarse[1])
        cfg.rewards.com_while_walking = False
        cfg.rewards.pelvis_tilt_by_need = True
        cfg.rewards.leg_deviation_by_need = True
        cfg.rewards.leg_allowance_standing_only = True
        cfg.rewards.base_orientation = CPU_BASE_ORIENTATION
        cfg.commands.locomotion_fraction = 0.2
        cfg.commands.resample_seconds = 2.0
        cfg.actions.waist_action_scale = (CPU_WAIST_YAW_ACTION_SCALE, CPU_WAIST_TILT_ACTION_SCALE, CPU_WAIST_TILT_ACTION_SCALE)
        cfg.actions.compensate_pelvis_tilt = True
        cfg.commands.lean_for_squat = True
        cfg.events.bow_start_fraction = 0.5
        # T3's gates as set at the 4 s cadence (arms 0.4, torso 0.7), times what the 2 s cadence did to
        # the same policy's kernels at the switch (arms 0.46 -> 0.234, torso 0.670 -> 0.612).
        cfg.curriculum.upper = round(0.4 * 0.234 / 0.46, 2)
        cfg.curriculum.torso = round(0.7 * 0.612 / 0.670, 2)
        cfg.curriculum.t3_after_alpha2 = 0.7
    return cfg
