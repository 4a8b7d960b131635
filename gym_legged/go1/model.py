"""The Go1 MuJoCo model, built in code from :mod:`gym_legged.go1.constants`.

:func:`build_spec` returns a :class:`mujoco.MjSpec` (robot, ground, terrain, sensors);
:func:`build_model` compiles it. The kinematic tree follows Unitree's URDF link for link;
fixed URDF links (IMU, rotors, feet) are separate bodies that MuJoCo's ``fusestatic``
compiler option merges into their parents, so the compiled masses and inertias are the
URDF's, lumped exactly as a rigid assembly.

Collision uses the URDF's own primitives (trunk box, hip cylinders, thigh and calf boxes,
foot spheres). The robot does not collide with itself (``contype=1, conaffinity=0``);
ground and terrain geoms have ``contype=0, conaffinity=1``.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from gym_legged.go1 import constants as c

#: Terrains that :func:`build_spec` knows, with what they add in front of the start.
TERRAINS: dict[str, str] = {
    "flat": "a plane",
    "step": "a plane and a box step of `step_height` from x = 1 m to x = 2 m",
    "ramp": "a plane and a ramp of slope `ramp_angle` from x = 1 m up to a 2 m platform",
}

RAMP_LENGTH = 2.0  # m, along the slope
#: Slices of ``MjData.sensordata``, as :func:`build_spec` adds the sensors. Base
#: quantities are in the trunk frame; joints in action order; contacts are the number of
#: contacts found on each geom of :data:`CONTACT_GEOMS`.
SENSOR_LAYOUT: dict[str, slice] = {
    "base_ang_vel": slice(0, 3),
    "world_z_in_base": slice(3, 6),
    "joint_pos": slice(6, 18),
    "joint_vel": slice(18, 30),
    "base_lin_vel": slice(30, 33),
    "torques": slice(33, 45),
    "foot_contacts": slice(45, 49),
    "body_contacts": slice(49, 54),  # trunk and hips: a fall
    "limb_contacts": slice(54, 62),  # thighs and calves: penalized
}
_ROBOT_COLLISION = {"contype": 1, "conaffinity": 0}
_GROUND_COLLISION = {"contype": 0, "conaffinity": 1}
#: Geoms with a contact sensor, in sensor order: feet, trunk, hips, thighs, calves.
CONTACT_GEOMS: tuple[str, ...] = (
    c.FOOT_GEOMS
    + ("trunk_collision",)
    + tuple(f"{leg}_{link}_collision" for link in ("hip", "thigh", "calf") for leg in c.LEGS)
)


def _mirror_inertia(full: tuple[float, ...], side: int, end: int) -> list[float]:
    """Mirror a (ixx, iyy, izz, ixy, ixz, iyz) tensor: y -> side * y, x -> end * x."""
    ixx, iyy, izz, ixy, ixz, iyz = full
    return [ixx, iyy, izz, ixy * side * end, ixz * end, iyz * side]


def _inertial(body: mujoco.MjsBody, mass: float, com, full_inertia) -> None:
    body.mass = mass
    body.ipos = list(com)
    body.fullinertia = list(full_inertia)
    body.explicitinertial = True


def _fixed_link(parent: mujoco.MjsBody, name: str, pos, mass: float, diag) -> mujoco.MjsBody:
    """A jointless child body that ``fusestatic`` lumps into ``parent``."""
    body = parent.add_body(name=name, pos=list(pos))
    _inertial(body, mass, (0.0, 0.0, 0.0), (*diag, 0.0, 0.0, 0.0))
    return body


def _add_leg(trunk: mujoco.MjsBody, leg: str) -> None:
    side, end = c.LEG_SIGNS[leg]
    rot_x = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]  # cylinder axis -> y

    # Hip rotor on the trunk (axis x).
    _fixed_link(
        trunk,
        f"{leg}_hip_rotor",
        (c.HIP_ROTOR_OFFSET[0] * end, c.HIP_ROTOR_OFFSET[1] * side, 0.0),
        c.ROTOR_MASS,
        (c.ROTOR_INERTIA_AXIAL, c.ROTOR_INERTIA_RADIAL, c.ROTOR_INERTIA_RADIAL),
    )

    hip = trunk.add_body(name=f"{leg}_hip", pos=[c.HIP_OFFSET[0] * end, c.HIP_OFFSET[1] * side, 0.0])
    hcx, hcy, hcz = c.HIP_COM_FR
    _inertial(hip, c.HIP_MASS, (hcx * end, -hcy * side, hcz), _mirror_inertia(c.HIP_INERTIA_FR, -side, end))
    _add_joint(hip, leg, "hip", axis=(1.0, 0.0, 0.0))
    hip.add_geom(
        name=f"{leg}_hip_collision",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[c.HIP_CYLINDER[0], c.HIP_CYLINDER[1], 0.0],
        pos=[0.0, c.THIGH_OFFSET * side, 0.0],
        quat=rot_x,
        **_ROBOT_COLLISION,
    )
    _fixed_link(
        hip,
        f"{leg}_thigh_rotor",
        (0.0, -c.THIGH_ROTOR_Y * side, 0.0),
        c.ROTOR_MASS,
        (c.ROTOR_INERTIA_RADIAL, c.ROTOR_INERTIA_AXIAL, c.ROTOR_INERTIA_RADIAL),
    )

    thigh = hip.add_body(name=f"{leg}_thigh", pos=[0.0, c.THIGH_OFFSET * side, 0.0])
    tcx, tcy, tcz = c.THIGH_COM_FR
    _inertial(thigh, c.THIGH_MASS, (tcx, -tcy * side, tcz), _mirror_inertia(c.THIGH_INERTIA_FR, -side, 1))
    _add_joint(thigh, leg, "thigh", axis=(0.0, 1.0, 0.0))
    thigh.add_geom(
        name=f"{leg}_thigh_collision",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[s / 2 for s in c.THIGH_BOX],
        pos=[0.0, 0.0, -c.THIGH_LENGTH / 2],
        **_ROBOT_COLLISION,
    )
    _fixed_link(
        thigh,
        f"{leg}_calf_rotor",
        (0.0, -c.CALF_ROTOR_Y * side, 0.0),
        c.ROTOR_MASS,
        (c.ROTOR_INERTIA_RADIAL, c.ROTOR_INERTIA_AXIAL, c.ROTOR_INERTIA_RADIAL),
    )

    calf = thigh.add_body(name=f"{leg}_calf", pos=[0.0, 0.0, -c.THIGH_LENGTH])
    _inertial(calf, c.CALF_MASS, c.CALF_COM, c.CALF_INERTIA)
    _add_joint(calf, leg, "calf", axis=(0.0, 1.0, 0.0))
    calf.add_geom(
        name=f"{leg}_calf_collision",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[s / 2 for s in c.CALF_BOX],
        pos=[0.0, 0.0, -c.CALF_LENGTH / 2],
        **_ROBOT_COLLISION,
    )
    foot = _fixed_link(calf, f"{leg}_foot_link", (0.0, 0.0, -c.CALF_LENGTH), c.FOOT_MASS, (c.FOOT_INERTIA,) * 3)
    foot.add_geom(
        name=f"{leg}_foot",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[c.FOOT_RADIUS, 0.0, 0.0],
        friction=[c.GROUND_FRICTION, 0.02, 0.01],
        condim=3,
        priority=1,
        **_ROBOT_COLLISION,
    )
    foot.add_site(name=f"{leg}_foot", size=[c.FOOT_RADIUS, 0.0, 0.0])


def _add_joint(body: mujoco.MjsBody, leg: str, part: str, axis) -> None:
    body.add_joint(
        name=f"{leg}_{part}_joint",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=list(axis),
        range=list(c.JOINT_RANGE[part]),
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        armature=c.ARMATURE,
        damping=c.JOINT_DAMPING,
        frictionloss=c.JOINT_FRICTION,
        actfrclimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        actfrcrange=[-c.TORQUE_LIMIT[part], c.TORQUE_LIMIT[part]],
    )


def _add_terrain(spec: mujoco.MjSpec, terrain: str, step_height: float, ramp_angle: float) -> None:
    world = spec.worldbody
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.25, 0.3, 0.35],
        rgb2=[0.15, 0.2, 0.25],
        width=256,
        height=256,
    )
    spec.add_material(name="ground", textures=["", "grid"], texrepeat=[4.0, 4.0], texuniform=True)
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 0.05],
        material="ground",
        friction=[c.GROUND_FRICTION, 0.005, 0.0001],
        **_GROUND_COLLISION,
    )
    obstacle = {"rgba": [0.55, 0.45, 0.35, 1.0], "friction": [c.GROUND_FRICTION, 0.005, 0.0001]}
    if terrain == "step":
        world.add_geom(
            name="terrain_step",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5, 1.5, step_height / 2],
            pos=[1.5, 0.0, step_height / 2],
            **obstacle,
            **_GROUND_COLLISION,
        )
    elif terrain == "ramp":
        length = RAMP_LENGTH
        rise = length * math.sin(ramp_angle)
        thickness = 0.05
        # Box tilted about y so its top face rises from (1, 0) to (1 + L cos a, rise).
        cx = 1.0 + 0.5 * length * math.cos(ramp_angle) + 0.5 * thickness * math.sin(ramp_angle)
        cz = 0.5 * rise - 0.5 * thickness * math.cos(ramp_angle)
        world.add_geom(
            name="terrain_ramp",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[length / 2, 1.5, thickness / 2],
            pos=[cx, 0.0, cz],
            quat=[math.cos(-ramp_angle / 2), 0.0, math.sin(-ramp_angle / 2), 0.0],
            **obstacle,
            **_GROUND_COLLISION,
        )
        top_x = 1.0 + length * math.cos(ramp_angle)
        world.add_geom(
            name="terrain_platform",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[1.0, 1.5, rise / 2],
            pos=[top_x + 1.0, 0.0, rise / 2],
            **obstacle,
            **_GROUND_COLLISION,
        )
    elif terrain != "flat":
        raise ValueError(f"terrain must be one of {sorted(TERRAINS)}, got {terrain!r}")


def build_spec(terrain: str = "flat", step_height: float = 0.05, ramp_angle: float = 0.1,
               physics_dt: float = c.PHYSICS_DT) -> mujoco.MjSpec:  # fmt: skip
    """The Go1 on ``terrain`` (one of :data:`TERRAINS`), as an editable ``MjSpec``.

    Args:
        terrain: ``"flat"``, ``"step"`` or ``"ramp"``.
        step_height: height of the step (m), for ``terrain="step"``.
        ramp_angle: slope of the ramp (rad), for ``terrain="ramp"``.
        physics_dt: the physics timestep (s); the Menagerie Go1's 0.002 by default.
    """
    if terrain not in TERRAINS:
        raise ValueError(f"terrain must be one of {sorted(TERRAINS)}, got {terrain!r}")
    spec = mujoco.MjSpec()
    spec.modelname = "go1"
    spec.compiler.fusestatic = True
    spec.compiler.autolimits = True
    spec.compiler.degree = False  # every angle here is in radians
    spec.option.timestep = physics_dt
    # Elliptic friction cones with a high impedance ratio, as the Menagerie Go1: feet that
    # do not creep under load (pyramidal cones let a loaded foot slide slowly).
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 100.0
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480

    trunk = spec.worldbody.add_body(name=c.TRUNK, pos=[0.0, 0.0, c.STANDING_HEIGHT])
    _inertial(trunk, c.TRUNK_MASS, c.TRUNK_COM, c.TRUNK_INERTIA)
    trunk.add_freejoint(name="root")
    trunk.add_geom(
        name="trunk_collision",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[s / 2 for s in c.TRUNK_BOX],
        rgba=[0.2, 0.2, 0.2, 1.0],
        **_ROBOT_COLLISION,
    )
    trunk.add_site(name="base", size=[0.01, 0.0, 0.0])  # the trunk frame origin
    imu = _fixed_link(trunk, "imu_link", c.IMU_POS, c.IMU_MASS, (1e-4, 1e-4, 1e-4))
    imu.add_site(name="imu", size=[0.01, 0.0, 0.0])
    trunk.add_camera(
        name="tracking",
        mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
        pos=[0.0, -1.2, 0.6],
        xyaxes=[1.0, 0.0, 0.0, 0.0, 0.5, 1.0],
    )
    for leg in c.LEGS:
        _add_leg(trunk, leg)

    for leg in c.LEGS:
        for part in c.LEG_JOINTS:
            act = spec.add_actuator(
                name=f"{leg}_{part}",
                target=f"{leg}_{part}_joint",
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                ctrlrange=list(c.JOINT_RANGE[part]),
                ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                forcerange=[-c.TORQUE_LIMIT[part], c.TORQUE_LIMIT[part]],
                forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            )
            act.set_to_position(kp=c.KP, kv=c.KD)

    # Sensors, in the order of SENSOR_LAYOUT (the envs read them by these slices).
    # Frame sensors need XBODY (the body frame); BODY would mean its principal inertia frame.
    site, body = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_XBODY
    S = mujoco.mjtSensor
    spec.add_sensor(name="base_ang_vel", type=S.mjSENS_GYRO, objtype=site, objname="base")
    spec.add_sensor(name="world_z_in_base", type=S.mjSENS_FRAMEZAXIS, objtype=body, objname="world",
                    reftype=body, refname=c.TRUNK)  # fmt: skip
    for joint in c.JOINT_NAMES:
        spec.add_sensor(name=f"{joint}_pos", type=S.mjSENS_JOINTPOS, objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=joint)
    for joint in c.JOINT_NAMES:
        spec.add_sensor(name=f"{joint}_vel", type=S.mjSENS_JOINTVEL, objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=joint)
    spec.add_sensor(name="base_lin_vel", type=S.mjSENS_VELOCIMETER, objtype=site, objname="base")
    for leg in c.LEGS:
        for part in c.LEG_JOINTS:
            spec.add_sensor(name=f"{leg}_{part}_torque", type=S.mjSENS_ACTUATORFRC,
                            objtype=mujoco.mjtObj.mjOBJ_ACTUATOR, objname=f"{leg}_{part}")  # fmt: skip
    for geom in CONTACT_GEOMS:
        spec.add_sensor(
            name=f"{geom}_contact",
            type=S.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=geom,
            intprm=[1, 0, 1],  # data="found", reduce="none", num=1
        )

    spec.worldbody.add_light(
        name="sun", pos=[0.0, 0.0, 4.0], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )
    _add_terrain(spec, terrain, step_height, ramp_angle)

    home = spec.add_key(name="home")
    home.qpos = [0.0, 0.0, c.STANDING_HEIGHT, 1.0, 0.0, 0.0, 0.0, *c.DEFAULT_POSE]
    home.ctrl = list(c.DEFAULT_POSE)
    return spec


def build_model(terrain: str = "flat", **kwargs) -> mujoco.MjModel:
    """Compile :func:`build_spec`."""
    return build_spec(terrain, **kwargs).compile()


def terrain_height(config, x: np.ndarray, y: np.ndarray) -> np.ndarray | float:
    """Ground height (m) under points (x, y) for the terrain of ``config`` (vectorized)."""
    if config.terrain == "flat":
        return 0.0
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    h = np.zeros(np.broadcast(x, y).shape)
    inside = np.abs(y) <= 1.5
    if config.terrain == "step":
        h = np.where(inside & (x >= 1.0) & (x <= 2.0), config.step_height, h)
    elif config.terrain == "ramp":
        a = config.ramp_angle
        top_x = 1.0 + RAMP_LENGTH * math.cos(a)
        rise = RAMP_LENGTH * math.sin(a)
        on_ramp = inside & (x >= 1.0) & (x < top_x)
        on_top = inside & (x >= top_x) & (x <= top_x + 2.0)
        h = np.where(on_ramp, (x - 1.0) * math.tan(a), h)
        h = np.where(on_top, rise, h)
    return h
