"""Source experts for the Go1: a gait generator per skill, with proprioceptive feedback.

Each expert is a :class:`~gym_legged.policy.LocomotionPolicy` in numpy (nothing to train,
nothing to download) built from one idea: the contact schedule is fixed by a phase clock,
so the gait is exactly the one asked for (trot: diagonal pairs; pace: lateral pairs),
and the feedback on top makes it track the command and stay up under the dataset's
randomization:

* foot trajectories from the clock: stance feet move against the commanded body velocity
  (linear and yaw), swing feet fly to a Raibert touchdown point (half a stance ahead,
  plus a correction proportional to the velocity error);
* inverse kinematics to joint targets, plus a gravity-compensation offset (J^T f / Kp)
  for the stance legs, and a virtual PD (targets pushed past the desired angles) that
  makes the env's soft loop (Kp 35, Kd 0.5) track like a stiffer one;
* attitude feedback: stance legs lengthen or shorten to hold the body level;
* a proprioceptive velocity estimate (stance feet's motion in the body frame, filtered)
  closes the speed loop with an integrator on the stride. A *privileged* generator (a
  teacher for :mod:`gym_legged.go1.distill`) takes the simulator's true base velocity,
  ``obs[PRIVILEGED_VELOCITY]``, in place of the estimate.

See ``docs/experts.md`` for the reasoning, the measured tables and the parameters.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gym_legged.go1 import constants as c
from gym_legged.go1 import kinematics as kin
from gym_legged.go1.skills import SKILLS, check_skill
from gym_legged.policy import LocomotionPolicy

__all__ = ["EXPERT_SETS", "GAITS", "PRIVILEGED_VELOCITY", "GaitExpert", "GaitParams", "SKILLS", "expert_set_files",
           "make_expert"]  # fmt: skip

#: The observation key a privileged generator reads its velocity from: the simulator's
#: true base velocity in the body frame (the env's ``info["base_lin_vel"]`` of the step
#: that gave the observation; zeros for a robot just reset, which starts at rest).
PRIVILEGED_VELOCITY = "base_lin_vel"


@dataclass(frozen=True)
class GaitParams:
    """One gait's clock, its foot trajectories and its feedback gains (SI units).

    Attributes:
        period: gait cycle (s).
        duty: fraction of the cycle a foot is on the ground.
        offsets: phase offset of each leg (FR, FL, RR, RL), in cycles.
        swing_height: peak foot clearance (m).
        height: nominal abduction-joint-to-foot height in stance (m).
        stance_width: outward shift of the feet from under the hips (m).
        weight_compensation: fraction of the robot's weight the stance legs' feedforward
            (J^T f / Kp added to the targets) carries.
        raibert: touchdown shift per m/s of velocity error (s).
        attitude: stance-leg length change per rad of roll or pitch (m/rad).
        speed_integral: commanded-velocity correction per m of accumulated speed error (1/s).
        integral_limit: bound of the accumulated speed error (m).
        velocity_scale: calibration of the leg-kinematics velocity estimate, which
            reads about 80 % of the body's speed: on the steps where the clock has no
            foot in mid-stance (12 % of trot's, 14 % of pace's) the measurement is 0,
            and the stance feet's own apparent speed is about 91-95 % of the body's
            (docs/experts-log.md, twenty-ninth session).
        yaw_gain: proportional feedback of the yaw-rate error onto the commanded yaw rate.
        stance_gain, swing_gain: virtual PD gain, as a multiple of the env's Kp, in
            stance and in swing (the target is pushed past the desired angle).
        damping: virtual joint damping, as seconds of joint velocity taken off the target.
        lead: joint-velocity prediction horizon (s) of the virtual PD.
    """

    period: float
    duty: float
    offsets: tuple[float, float, float, float]
    swing_height: float = 0.07
    height: float = 0.27
    stance_width: float = 0.0
    weight_compensation: float = 0.3
    raibert: float = 0.05
    attitude: float = 0.15
    speed_integral: float = 2.0
    integral_limit: float = 0.15
    velocity_scale: float = 1.25
    yaw_gain: float = 1.0
    stance_gain: float = 1.7
    swing_gain: float = 1.3
    damping: float = 0.015
    lead: float = 0.0


#: The gait clocks. Offsets in leg order FR, FL, RR, RL: trot pairs FR with RL and FL with
#: RR (MuJoCo Playground's trot phases [0, pi, pi, 0]); pace pairs FR with RR and FL with
#: RL ([0, pi, 0, pi]); the turning skills' gait is a faster trot.
GAITS: dict[str, GaitParams] = {
    "trot": GaitParams(period=0.4, duty=0.55, offsets=(0.0, 0.5, 0.5, 0.0)),
    # Pacing rolls the body towards the swinging side: a shorter cycle and stronger
    # attitude feedback hold it up.
    "pace": GaitParams(period=0.3, duty=0.55, offsets=(0.0, 0.5, 0.0, 0.5), attitude=0.4),
    # Turning in place trots at 5 Hz: the body yaws back and forth within each stride, and
    # less so the shorter the stride (the generator alone at 0.3 rad/s: 300 % per-step
    # error with a 0.4 s cycle, 57 % with 0.25 s, 37 % with 0.2 s; docs/experts.md).
    "turn": GaitParams(period=0.2, duty=0.55, offsets=(0.0, 0.5, 0.5, 0.0)),
}
#: The gait each skill walks with: the turning skills trot in place, with a shorter cycle.
SKILL_GAIT = {"trot": "trot", "pace": "pace", "turn_left": "turn", "turn_right": "turn"}

_DEFAULT = np.array(c.DEFAULT_POSE).reshape(4, 3)
#: Weight of the robot (N): URDF masses, all links, times g.
ROBOT_WEIGHT = 13.1 * 9.81
_LOW = (np.array([c.JOINT_RANGE[j][0] for j in c.LEG_JOINTS]) + 0.02)[None, None, :]
_HIGH = (np.array([c.JOINT_RANGE[j][1] for j in c.LEG_JOINTS]) - 0.02)[None, None, :]


class GaitExpert(LocomotionPolicy):
    """A clock-driven gait with feedback, for a batch of robots (see the module docstring).

    Args:
        skill: one of :data:`~gym_legged.go1.skills.SKILLS`; sets the gait.
        params: override the skill's :class:`GaitParams`.
        privileged: take the true base velocity, ``obs[PRIVILEGED_VELOCITY]`` (N, 2 or 3),
            in place of the proprioceptive estimate: a teacher's generator, which only
            simulation can feed.
    """

    def __init__(self, skill: str, params: GaitParams | None = None, privileged: bool = False) -> None:
        self.skill = check_skill(skill)
        self.privileged = bool(privileged)
        self.name = f"gait:{skill}"  # the generator alone; a ResidualExpert over it is expert:<skill>
        self.params = params or GAITS[SKILL_GAIT[skill]]
        self.dt = c.CONTROL_DT
        # (4, 3) stance-centre foot positions relative to each abduction joint.
        self.nominal = np.zeros((4, 3))
        self.nominal[:, 1] = kin.SIDE * (kin.L1 + self.params.stance_width)
        self.nominal[:, 2] = -self.params.height
        self.reset(1)

    # ------------------------------------------------------------------ state
    def reset(self, num_envs: int) -> None:
        n = num_envs
        self.n = n
        self.phase = np.zeros(n)
        self.v_est = np.zeros((n, 2))
        self.wz_est = np.zeros(n)
        self.speed_err = np.zeros((n, 2))
        self.prev_feet: np.ndarray | None = None
        self.prev_stance = np.ones((n, 4), dtype=bool)
        self.prev_mid_stance = np.ones((n, 4), dtype=bool)
        self.swing_start = np.tile(self.nominal, (n, 1, 1))

    def reset_envs(self, idx: np.ndarray) -> None:
        idx = np.asarray(idx)
        self.phase[idx] = 0.0
        self.v_est[idx] = 0.0
        self.wz_est[idx] = 0.0
        self.speed_err[idx] = 0.0
        self.prev_stance[idx] = True
        self.prev_mid_stance[idx] = True
        if self.prev_feet is not None:
            self.prev_feet[idx] = self.nominal

    def leg_phase(self) -> np.ndarray:
        """(N, 4) each leg's phase in its cycle, in [0, 1): stance while below ``duty``."""
        return (self.phase[:, None] + np.asarray(self.params.offsets)) % 1.0

    # ------------------------------------------------------------------ control
    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        p = self.params
        ro = np.asarray(obs["robot_io"], dtype=np.float64)
        cmd = np.asarray(obs["goal"], dtype=np.float64)
        n = len(ro)
        if n != self.n:
            self.reset(n)
        q = ro[:, 6:18].reshape(n, 4, 3) + _DEFAULT
        w = ro[:, 0:3]
        g = ro[:, 3:6]
        feet = kin.forward(q)  # (N, 4, 3) relative to abduction joints

        # Velocity estimate: stance feet are (nearly) fixed on the ground, so the body moves
        # at minus their velocity in the body frame, less the rotation's share.
        if self.prev_feet is None:
            self.prev_feet = feet.copy()
        foot_vel = (feet - self.prev_feet) / self.dt
        rel = feet + kin.HIP_POS
        ground_vel = -foot_vel - np.cross(w[:, None, :], rel)
        stance = self.prev_mid_stance
        count = stance.sum(1, keepdims=True)
        v_meas = (ground_vel[..., :2] * stance[..., None]).sum(1) / np.maximum(count, 1)
        if self.privileged:
            if PRIVILEGED_VELOCITY not in obs:
                raise ValueError(
                    f"a privileged {self.skill} generator needs obs[{PRIVILEGED_VELOCITY!r}], the true base velocity "
                    f"(the env's info[{PRIVILEGED_VELOCITY!r}]); only simulation gives it (distill-expert feeds its "
                    f"teacher with it), so a deployable expert must not be privileged"
                )
            self.v_est = np.asarray(obs[PRIVILEGED_VELOCITY], dtype=np.float64)[:, :2].copy()
        else:
            self.v_est += 0.15 * (p.velocity_scale * v_meas - self.v_est)
        self.prev_feet = feet

        # Speed loop: integrate the error on the commanded planar velocity.
        self.speed_err += (cmd[:, :2] - self.v_est) * self.dt
        self.speed_err = np.clip(self.speed_err, -p.integral_limit, p.integral_limit)
        v_ref = cmd[:, :2] + p.speed_integral * self.speed_err

        # The clock.
        self.phase = (self.phase + self.dt / p.period) % 1.0
        leg_phase = self.leg_phase()
        in_stance = leg_phase < p.duty
        t_stance = p.duty * p.period

        # Yaw: the commanded rate plus proportional feedback on the (filtered) gyro.
        self.wz_est += 0.2 * (w[:, 2] - self.wz_est)
        wz = cmd[:, 2] + p.yaw_gain * (cmd[:, 2] - self.wz_est)
        # Ground velocity seen by each foot in the body frame: -(v + w x r).
        nominal = self.nominal
        r = nominal + kin.HIP_POS  # (4, 3) from the trunk origin
        foot_v = np.zeros((n, 4, 3))
        foot_v[..., 0] = -(v_ref[:, None, 0] - wz[:, None] * r[..., 1])
        foot_v[..., 1] = -(v_ref[:, None, 1] + wz[:, None] * r[..., 0])

        # Stance: from +half a stride to -half a stride around the nominal point.
        s = np.where(in_stance, leg_phase / p.duty, (leg_phase - p.duty) / (1.0 - p.duty))
        stance_pos = nominal + foot_v * (s[..., None] - 0.5) * t_stance
        # Swing: from where the foot left the ground to the Raibert touchdown point.
        err = np.zeros((n, 1, 3))
        err[:, 0, :2] = self.v_est - cmd[:, :2]
        touchdown = nominal - foot_v * 0.5 * t_stance + p.raibert * err
        lift = in_stance[..., None] < self.prev_stance[..., None]  # just left the ground
        self.swing_start = np.where(lift, feet, self.swing_start)
        blend = 0.5 - 0.5 * np.cos(np.pi * s)[..., None]
        swing_pos = self.swing_start + (touchdown - self.swing_start) * blend
        swing_pos[..., 2] = nominal[..., 2] + p.swing_height * np.sin(np.pi * s)
        target = np.where(in_stance[..., None], stance_pos, swing_pos)

        # Attitude: gravity in the body frame gives roll and pitch; stance legs on the low
        # side lengthen (z more negative) to lift it.
        roll = np.arctan2(g[:, 1], -g[:, 2])
        pitch = np.arcsin(np.clip(-g[:, 0], -1.0, 1.0))
        dz = p.attitude * (-roll[:, None] * kin.SIDE[None, :] * 0.5 + pitch[:, None] * np.sign(r[..., 0]) * 0.5)
        target[..., 2] += np.where(in_stance, dz, 0.0)

        joints = kin.inverse(target)
        # Gravity compensation: stance feet share the weight; the torques J^T f that push
        # them down with it, divided by Kp, are the target offset the PD loop needs.
        share = np.where(in_stance, 1.0, 0.0)
        share = share / np.maximum(share.sum(1, keepdims=True), 1.0)
        force = np.zeros((n, 4, 3))
        force[..., 2] = -ROBOT_WEIGHT * share * p.weight_compensation
        tau = np.einsum("nlij,nli->nlj", kin.jacobian(joints), force)
        joints = joints + tau / c.KP
        # Virtual PD: the env's loop is soft (Kp 35, Kd 0.5); pushing the target past the
        # desired angle by (gain - 1) times the error, less a velocity term, makes it act
        # like a stiffer, better damped loop of gain x Kp.
        qd = ro[:, 18:30].reshape(n, 4, 3)
        gain = np.where(in_stance, p.stance_gain, p.swing_gain)[..., None]
        q_ahead = q + p.lead * qd  # where the joints will be when this target takes hold
        joints = joints + (gain - 1.0) * (joints - q_ahead) - p.damping * qd
        joints = np.clip(joints, _LOW, _HIGH)
        self.prev_stance = in_stance
        self.prev_mid_stance = in_stance & (s > 0.15) & (s < 0.85)
        action = (joints - _DEFAULT).reshape(n, 12) / c.ACTION_SCALE
        return np.clip(action, -1.0, 1.0).astype(np.float32)


#: The trained parameters that ship with the package (written by ``diffuseloco train-experts``).
TRAINED_PARAMS = Path(__file__).with_name("expert_params.json")
#: The trained residuals that ship with the package, one ``<skill>.npz`` each (written by
#: ``diffuseloco train-experts``; see :mod:`gym_legged.go1.residual`).
RESIDUAL_DIR = Path(__file__).with_name("residuals")
#: Named sets of shipped residuals, a folder of ``<skill>.npz`` each: ``shipped``, the experts of
#: ``docs/experts.md`` (:data:`RESIDUAL_DIR`); ``2026-12-15``, the four residuals of that day,
#: whose collection trained the shipped default policy (``docs/policy.md``).
EXPERT_SETS = {"shipped": RESIDUAL_DIR, "2026-12-15": RESIDUAL_DIR / "2026-12-15"}


def expert_set_files(name: str, skills: tuple[str, ...] | list[str] = SKILLS) -> dict[str, Path]:
    """The residual file of each of ``skills`` in the expert set ``name``; ValueError listing the sets."""
    if name not in EXPERT_SETS:
        raise ValueError(f"unknown expert set {name!r}; valid sets: {list(EXPERT_SETS)}")
    return {check_skill(s): EXPERT_SETS[name] / f"{s}.npz" for s in skills}


def trained_params(skill: str, path: Path = TRAINED_PARAMS) -> GaitParams:
    """``skill``'s trained :class:`GaitParams` from ``path``, or the gait's defaults if untrained."""
    base = GAITS[SKILL_GAIT[check_skill(skill)]]
    if not path.exists():
        return base
    entry = json.loads(path.read_text()).get(skill)
    if not entry:
        return base
    fix = f"search it again (diffuseloco train-experts --method gait --skills {skill})"
    return gait_params(skill, entry["params"], f"{str(path)!r} ({skill})", fix)


def gait_params(skill: str, given: dict, source: str, fix: str) -> GaitParams:
    """``skill``'s gait defaults with the parameters in ``given`` (a JSON object) in their place.

    ValueError naming ``source`` and ``fix`` if ``given`` holds a parameter this version's
    :class:`GaitParams` does not have (a file written by another version).
    """
    unknown = sorted(set(given) - {f.name for f in dataclasses.fields(GaitParams)})
    if unknown:
        raise ValueError(f"{source} records gait parameters {unknown} that this version's gait does not have; {fix}")
    given = {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}  # JSON has lists, not tuples
    return dataclasses.replace(GAITS[SKILL_GAIT[check_skill(skill)]], **given)


def make_expert(skill: str, residual: bool = True, residual_file: str | Path | None = None,
                expert_set: str = "shipped") -> LocomotionPolicy:  # fmt: skip
    """The shipped expert for ``skill`` (one of :data:`SKILLS`).

    The gait expert with its trained parameters, plus its trained RL residual when one
    ships (``RESIDUAL_DIR/<skill>.npz``) and ``residual`` is true; ``residual=False`` gives
    the bare gait generator. ``residual_file`` puts another residual of the skill in the
    shipped one's place (one that ``diffuseloco train-experts --residual-dir`` wrote, or a
    residual shipped before, from git), on the gait parameters it records it was trained on
    (its ``meta["gait_params"]``; the shipped ones where it records none); ValueError if it
    is missing, unreadable, trained for another skill, or records parameters this version's
    gait does not have. A privileged teacher's file (``meta["privileged_velocity"]``,
    ``train-experts --privileged-velocity``) runs on a privileged generator, which needs the
    true base velocity in ``obs["base_lin_vel"]`` (the evaluation feeds it; a deployed robot
    has none). ``expert_set`` (a name of :data:`EXPERT_SETS`) takes the residual
    from that set, on the gait parameters it records, when no ``residual_file`` is given.
    """
    from gym_legged.go1.residual import ResidualExpert, load_residual, residual_path

    check_skill(skill)
    if expert_set != "shipped":
        set_file = expert_set_files(expert_set, [skill])[skill]  # ValueError for an unknown set
        if not residual:
            raise ValueError(f"expert set {expert_set!r} is a set of residuals; the bare gait generator "
                             "(residual=False, gait:<skill>) has none: drop the set")  # fmt: skip
        residual_file = set_file if residual_file is None else residual_file
    if residual_file is None:
        gait = GaitExpert(skill, trained_params(skill))
        path = residual_path(skill)
        if not residual or not path.exists():
            return gait
        return ResidualExpert(skill, load_residual(path), gait)
    path = Path(residual_file)
    if not path.is_file():
        raise ValueError(f"the {skill} residual {str(path)!r} does not exist; give the .npz file that "
                         "diffuseloco train-experts wrote (RESIDUAL_DIR/<skill>.npz)")  # fmt: skip
    loaded = load_residual(path)
    trained_for = loaded.meta.get("skill")
    if trained_for != skill:
        raise ValueError(f"{str(path)!r} is a residual of {trained_for!r}, not of {skill!r}; give a {skill} "
                         f"residual (diffuseloco train-experts --skills {skill} writes one)")  # fmt: skip
    recorded = loaded.meta.get("gait_params")
    if recorded is None:
        params = trained_params(skill)
    else:
        fix = f"retrain it (diffuseloco train-experts --skills {skill})"
        params = gait_params(skill, recorded, repr(str(path)), fix)
    privileged = bool(loaded.meta.get("privileged_velocity", False))  # a teacher runs on the true velocity
    return ResidualExpert(skill, loaded, GaitExpert(skill, params, privileged=privileged))
