"""The throw scene: MuJoCo/MJX models, a host-side index of ids, the held-dart initial state.

Three models come from one MJCF file (scenes/iiwa14_wsg50_dart.xml):
  * ``mj_model`` / ``mjx_model``: the full throw scene (free dart held by finger-pad contacts).
  * ``arm_model``: the same arm and gripper with the dart welded at its nominal grasp pose and no
    contacts. It is what kinematics (forward kinematics, Jacobians) and inverse dynamics of a plan
    use: the held dart's load is part of the arm's inverse dynamics.
  * ``planning_model``: the throw scene with the arm/gripper collision capsules switched on, for
    self-collision and arm-dart clearance checks.
Names are resolved to integer ids once here; jitted code only sees integers.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import pathlib

import mujoco
import numpy as np

_PACKAGE = pathlib.Path(__file__).resolve().parents[1]  # mjxdart/
SCENE_DIR = _PACKAGE / "scenes"  # an installed wheel carries the scenes inside the package
if not SCENE_DIR.exists():  # running from a source checkout: scenes/ sits beside the package
    SCENE_DIR = _PACKAGE.parent / "scenes"
DEFAULT_SCENE = "iiwa14_wsg50_dart.xml"

ARM_JOINTS = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
FINGER_JOINTS = ("wsg_left_finger_joint", "wsg_right_finger_joint")
PAD_GEOMS = ("left_pad_rear", "left_pad_front", "right_pad_rear", "right_pad_front")

# Nominal grasp: the dart's COM in the gripper body frame, its z axis along the approach (body y).
DART_COM_IN_GRIPPER = np.array([0.0, 0.102, 0.0])  # m; tool site at body y 0.096, tip 60 mm ahead
DART_XYAXES_IN_GRIPPER = np.array([1.0, 0.0, 0.0, 0.0, 0.0, -1.0])  # dart x, dart y in body frame
DART_TIP_OFFSET = 0.054  # m, COM -> tip along dart +z
DART_TAIL_OFFSET = -0.091  # m, COM -> end of the flights
BARREL_RADIUS = 0.0035  # m
PAD_RADIUS = 0.004  # m
FINGER_KP = 20000.0  # N/m, must match the scene's finger actuators
GRASP_FORCE = 20.0  # N per finger at rest (squeeze command = contact position - force/kp)
FINGER_OPEN = 0.02  # m per finger, the width commanded at release (well clear of the barrel)


def put_model(m: mujoco.MjModel):
    """``mjx.put_model`` with a clear error when mujoco and mujoco-mjx come from different releases.

    mujoco-mjx reads every MjModel field it knows by name; paired with a mujoco that renamed or
    dropped one (mujoco-mjx 3.17 with mujoco 4.1 lacks ``geom_solmix``) it fails with a bare
    AttributeError deep inside its io module. This names both versions and the fix instead.
    """
    from mujoco import mjx

    try:
        return mjx.put_model(m)
    except AttributeError as e:
        from importlib.metadata import PackageNotFoundError, version

        try:
            mjx_version = version("mujoco-mjx")
        except PackageNotFoundError:
            mjx_version = "unknown"
        raise RuntimeError(
            f"mujoco {mujoco.__version__} and mujoco-mjx {mjx_version} do not match ({e}); install "
            "the pair pyproject.toml allows (pip install -e .) or the same release of both"
        ) from e


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """Integer ids and addresses of everything mjxdart touches (host-side, static)."""

    arm_qpos: np.ndarray  # (7,) qpos addresses of iiwa_joint_1..7
    arm_dof: np.ndarray  # (7,) dof addresses
    arm_actuators: np.ndarray  # (7,) actuator ids
    finger_qpos: np.ndarray  # (2,) left, right
    finger_dof: np.ndarray  # (2,)
    finger_actuators: np.ndarray  # (2,)
    dart_body: int
    dart_qpos: int  # first of 7 (pos 3, quat 4)
    dart_dof: int  # first of 6 (lin 3, ang 3; free joints order linear first in qvel)
    dart_geom: int
    pad_geoms: np.ndarray  # (4,)
    pad_pairs: np.ndarray  # (4,) contact pair ids
    tip_site: int
    tail_site: int
    tool_site: int
    flange_site: int
    gripper_body: int
    link7_body: int
    board_body: int
    board_mocap: int
    arm_kp: np.ndarray  # (7,) servo stiffness, N m/rad
    arm_kv: np.ndarray  # (7,) servo damping, N m s/rad
    arm_torque_limit: np.ndarray  # (7,) actuator force range, N m
    arm_implicit_inertia: np.ndarray  # (7,) kg m^2: dt x the velocity derivative the integrator treats
    #   implicitly (implicit, implicitfast: servo kv + joint damping; Euler: joint damping; RK4: 0). The
    #   explicit servo force, which forcerange clamps, must also drive it: tau_ID + this * qdd.
    finger_contact_q: np.ndarray  # (2,) finger joint positions where the pads touch the barrel


@dataclasses.dataclass(frozen=True)
class Scene:
    """Static scene data. Only host objects and the (static) mjx model; never mutated."""

    path: pathlib.Path
    mj_model: mujoco.MjModel
    arm_model: mujoco.MjModel
    index: SceneIndex
    arm_tool_site: int  # tool site id in arm_model
    arm_tip_site: int  # dart tip site id in arm_model
    arm_dart_body: int  # welded dart body id in arm_model

    @functools.cached_property
    def mjx_model(self):
        """The full throw scene on the default jax device (concrete even when first used under jit)."""
        import jax

        with jax.ensure_compile_time_eval():
            return put_model(self.mj_model)

    @functools.cached_property
    def arm_chain(self):
        """kinematics.chain_from_scene(self), built once (the inverse dynamics of every command series)."""
        from mjxdart.physics import kinematics

        return kinematics.chain_from_scene(self)

    @property
    def timestep(self) -> float:
        """The scene's step, s: the control period of every command series (one row per step)."""
        return float(self.mj_model.opt.timestep)

    def physics_model(self, substeps: int = 1):
        """The mjx model that steps the scene `substeps` times per control period (timestep / substeps,
        every other number the scene's), built once per count; 1 is `mjx_model` itself."""
        if substeps == 1:
            return self.mjx_model
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"physics substeps: {substeps!r}, allowed an integer >= 1")
        cache = self.__dict__.setdefault("_physics_models", {})
        if substeps not in cache:
            import jax

            m = copy.copy(self.mj_model)
            m.opt.timestep = self.timestep / substeps
            with jax.ensure_compile_time_eval():
                cache[substeps] = put_model(m)
        return cache[substeps]


def _ids(m: mujoco.MjModel, kind: mujoco.mjtObj, names) -> np.ndarray:
    out = []
    for n in names:
        i = mujoco.mj_name2id(m, kind, n)
        if i < 0:
            raise ValueError(f"scene has no {kind.name[6:].lower()} named {n!r}")
        out.append(i)
    return np.array(out, dtype=np.int32)


def build_index(m: mujoco.MjModel) -> SceneIndex:
    """Resolves every name mjxdart uses to an integer id, once."""
    J = mujoco.mjtObj.mjOBJ_JOINT
    arm_j = _ids(m, J, ARM_JOINTS)
    fin_j = _ids(m, J, FINGER_JOINTS)
    act_of_joint = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
    arm_act = np.array([act_of_joint[j] for j in arm_j], dtype=np.int32)
    fin_act = np.array([act_of_joint[j] for j in fin_j], dtype=np.int32)
    dart_body = int(_ids(m, mujoco.mjtObj.mjOBJ_BODY, ["dart"])[0])
    dart_jnt = int(m.body_jntadr[dart_body])
    board_body = int(_ids(m, mujoco.mjtObj.mjOBJ_BODY, ["board"])[0])
    pads = _ids(m, mujoco.mjtObj.mjOBJ_GEOM, PAD_GEOMS)
    dart_geom = int(_ids(m, mujoco.mjtObj.mjOBJ_GEOM, ["dart_barrel"])[0])
    pairs = []
    for g in pads:
        match = [p for p in range(m.npair) if {m.pair_geom1[p], m.pair_geom2[p]} == {g, dart_geom}]
        if len(match) != 1:
            raise ValueError(f"scene needs exactly one contact pair between pad {g} and the dart")
        pairs.append(match[0])
    site = lambda n: int(_ids(m, mujoco.mjtObj.mjOBJ_SITE, [n])[0])  # noqa: E731
    contact = BARREL_RADIUS + PAD_RADIUS - PAD_RADIUS  # pads touch each other at q = 0
    return SceneIndex(
        arm_qpos=m.jnt_qposadr[arm_j].astype(np.int32),
        arm_dof=m.jnt_dofadr[arm_j].astype(np.int32),
        arm_actuators=arm_act,
        finger_qpos=m.jnt_qposadr[fin_j].astype(np.int32),
        finger_dof=m.jnt_dofadr[fin_j].astype(np.int32),
        finger_actuators=fin_act,
        dart_body=dart_body,
        dart_qpos=int(m.jnt_qposadr[dart_jnt]),
        dart_dof=int(m.jnt_dofadr[dart_jnt]),
        dart_geom=dart_geom,
        pad_geoms=pads,
        pad_pairs=np.array(pairs, dtype=np.int32),
        tip_site=site("dart_tip"),
        tail_site=site("dart_tail"),
        tool_site=site("tool"),
        flange_site=site("flange"),
        gripper_body=int(_ids(m, mujoco.mjtObj.mjOBJ_BODY, ["wsg_body"])[0]),
        link7_body=int(_ids(m, mujoco.mjtObj.mjOBJ_BODY, ["iiwa_link_7"])[0]),
        board_body=board_body,
        board_mocap=int(m.body_mocapid[board_body]),
        arm_kp=m.actuator_gainprm[arm_act, 0].copy(),
        arm_kv=-m.actuator_biasprm[arm_act, 2].copy(),
        arm_torque_limit=m.actuator_forcerange[arm_act, 1].copy(),
        arm_implicit_inertia=_implicit_inertia(m, arm_act, m.jnt_dofadr[arm_j]),
        finger_contact_q=np.array([-contact, contact]),
    )


def _implicit_inertia(m: mujoco.MjModel, act: np.ndarray, dofs: np.ndarray) -> np.ndarray:
    """(len(act),) dt * (servo velocity gain + joint damping) the integrator takes implicitly, kg m^2.

    Under implicitfast the step solves (M + dt D) qacc = f(qvel_k) with D the velocity derivative of
    the actuator and passive forces, so to follow a planned qacc the explicit forces must carry
    dt D qacc on top of the inverse dynamics (measured on the default plan's J6: 0.2 kg m^2 x 25
    rad/s^2 = 5 N m, 12 % of its 40 N m limit, which the feed-forward missed and the clamp then cut)."""
    integ = m.opt.integrator
    kv = -m.actuator_biasprm[act, 2]
    damping = m.dof_damping[dofs]
    if integ in (mujoco.mjtIntegrator.mjINT_IMPLICIT, mujoco.mjtIntegrator.mjINT_IMPLICITFAST):
        d = kv + damping
    elif integ == mujoco.mjtIntegrator.mjINT_EULER and not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP:
        d = damping
    else:
        d = np.zeros_like(kv)
    return (m.opt.timestep * d).astype(np.float64)


def dart_quat_in_gripper() -> np.ndarray:
    """(4,) quaternion of the held dart's frame in the gripper body frame (from DART_XYAXES_IN_GRIPPER)."""
    x, y = DART_XYAXES_IN_GRIPPER[:3], DART_XYAXES_IN_GRIPPER[3:]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, np.cross(x, y)]).flatten())
    return quat


def _arm_spec(path: pathlib.Path) -> mujoco.MjSpec:
    """The scene with the dart welded to the gripper at its nominal grasp and no contacts."""
    spec = mujoco.MjSpec.from_file(str(path))
    dart = spec.body("dart")
    mass, inertia = dart.mass, np.array(dart.inertia)
    for p in list(spec.pairs):
        spec.delete(p)
    spec.delete(dart)
    grip = spec.body("wsg_body")
    # An explicit quaternion: MjSpec ignores `alt.xyaxes` unless its orientation type is set too, which
    # silently left the welded dart in the gripper's orientation (found by test_scene's grasp check).
    held = grip.add_body(name="dart_held", pos=DART_COM_IN_GRIPPER, quat=dart_quat_in_gripper())
    held.mass = mass
    held.inertia = inertia
    held.explicitinertial = True
    held.add_site(name="dart_tip", pos=[0, 0, DART_TIP_OFFSET])
    # Inverse dynamics of a plan must not include joint-limit forces: limits are checked, not pushed.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return spec


def _validate_scene(m: mujoco.MjModel, index: SceneIndex) -> None:
    kp = m.actuator_gainprm[index.finger_actuators, 0]
    if not np.allclose(kp, FINGER_KP):
        raise ValueError(f"finger actuator kp {kp} differs from mjxdart.physics.scene.FINGER_KP={FINGER_KP}")


@functools.lru_cache(maxsize=4)
def load_scene(path: str | None = None) -> Scene:
    """The throw scene (default scenes/iiwa14_wsg50_dart.xml) and its derived models, one object per
    path in a process: compiled programs are keyed by the scene object (rollout.shared_throw_program),
    so a new object means new compiles. Scenes written on the fly (c_reference.scene_variant) are read
    with read_scene and never enter this cache, where they would evict the scene the search runs."""
    return read_scene(path)


def read_scene(path: str | None = None) -> Scene:
    """A new Scene object read from `path` (default scenes/iiwa14_wsg50_dart.xml), not cached."""
    p = pathlib.Path(path) if path else SCENE_DIR / DEFAULT_SCENE
    if not p.exists():
        raise FileNotFoundError(f"scene file {str(p)!r} does not exist")
    m = mujoco.MjModel.from_xml_path(str(p))
    index = build_index(m)
    _validate_scene(m, index)
    arm = _arm_spec(p).compile()
    return Scene(
        path=p,
        mj_model=m,
        arm_model=arm,
        index=index,
        arm_tool_site=mujoco.mj_name2id(arm, mujoco.mjtObj.mjOBJ_SITE, "tool"),
        arm_tip_site=mujoco.mj_name2id(arm, mujoco.mjtObj.mjOBJ_SITE, "dart_tip"),
        arm_dart_body=mujoco.mj_name2id(arm, mujoco.mjtObj.mjOBJ_BODY, "dart_held"),
    )


# MjOption fields a benchmark or probe may change: name -> (type, lowest, highest allowed).
SOLVER_OPTIONS = {"iterations": (int, 1, 1000), "ls_iterations": (int, 1, 1000), "tolerance": (float, 0.0, 1.0)}


def with_solver_options(scene: Scene, **options: float) -> Scene:
    """A copy of `scene` whose full model has other constraint-solver settings (SOLVER_OPTIONS:
    iterations=, ls_iterations=, tolerance=), for the C model and the MJX model alike (benchmarks,
    convergence probes). The copy keeps the scene's path: the search's helpers cached by path (NLP,
    retargeter, shaper) do not depend on these options, and the throw programs are cached per scene
    object."""
    m = copy.deepcopy(scene.mj_model)
    for name, value in options.items():
        if name not in SOLVER_OPTIONS:
            raise ValueError(f"solver option {name!r}: allowed {', '.join(SOLVER_OPTIONS)}")
        kind, lo, hi = SOLVER_OPTIONS[name]
        if kind is int:
            ok = isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi
            allowed = f"an integer {lo} .. {hi}"
        else:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and lo <= value <= hi
            allowed = f"a number {lo:g} .. {hi:g}"
        if not ok:
            raise ValueError(f"{name}: {value!r}, allowed {allowed}")
        setattr(m.opt, name, value)
    return dataclasses.replace(scene, mj_model=m)


# the integrators MJX steps (its IntegratorType); newton.step covers Euler and implicitfast and falls back
# to mjx.step for RK4
INTEGRATORS = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "rk4": mujoco.mjtIntegrator.mjINT_RK4,
               "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}  # fmt: skip


def with_integrator(scene: Scene, integrator: str) -> Scene:
    """A copy of `scene` whose full model integrates with `integrator` (a name in INTEGRATORS), for
    the C model and the MJX model alike, its index rebuilt (arm_implicit_inertia depends on the
    integrator). For benchmarks and integrator studies; the scene file's own is Euler. The copy keeps
    the scene's path, as with_solver_options' does."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator: {integrator!r}, allowed {', '.join(INTEGRATORS)}")
    m = copy.deepcopy(scene.mj_model)
    m.opt.integrator = INTEGRATORS[integrator]
    return dataclasses.replace(scene, mj_model=m, index=build_index(m))


def load_planning_model(path: str | None = None) -> mujoco.MjModel:
    """The throw scene with arm/gripper self-collision geoms (group 3) switched on.

    Contacts between bodies joined by a joint are excluded by MuJoCo itself; the dart's own contacts
    stay the explicit pad pairs. Used on the host (C MuJoCo) for self-collision checks.
    """
    scene = load_scene(path)
    m = mujoco.MjModel.from_xml_path(str(scene.path))
    col = m.geom_group == 3
    m.geom_contype[col] = 1
    m.geom_conaffinity[col] = 1
    return m


def finger_commands(open_width: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(closed, open) finger servo commands, each (2,) m: the grasp squeeze and the release width."""
    contact = BARREL_RADIUS
    squeeze = GRASP_FORCE / FINGER_KP
    closed = np.array([-(contact - squeeze), contact - squeeze])
    w = FINGER_OPEN if open_width is None else open_width
    opened = np.array([-w, w])
    return closed, opened


def grasp_state(scene: Scene, arm_q: np.ndarray) -> np.ndarray:
    """Full-scene qpos (nq,) with the arm at arm_q (7,) rad and the dart held at the nominal grasp.

    The fingers sit at the barrel contact; `settled_grasp` refines this to static equilibrium.
    """
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    d.qpos[ix.arm_qpos] = arm_q
    d.qpos[ix.finger_qpos] = ix.finger_contact_q
    d.qpos[ix.dart_qpos : ix.dart_qpos + 3] = 0.0
    mujoco.mj_kinematics(m, d)
    R_g = d.xmat[ix.gripper_body].reshape(3, 3)
    R_dg = np.zeros(9)
    mujoco.mju_quat2Mat(R_dg, dart_quat_in_gripper())
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (R_g @ R_dg.reshape(3, 3)).flatten())
    qpos = d.qpos.copy()
    qpos[ix.dart_qpos : ix.dart_qpos + 3] = d.xpos[ix.gripper_body] + R_g @ DART_COM_IN_GRIPPER
    qpos[ix.dart_qpos + 3 : ix.dart_qpos + 7] = quat
    return qpos


def settled_grasp(scene: Scene, arm_q: np.ndarray, settle_time: float = 0.3) -> np.ndarray:
    """qpos (nq,) of the dart held in static equilibrium by the closed fingers, arm at arm_q.

    The arm is held by gravity-compensating servo commands; the fingers squeeze with
    GRASP_FORCE; C MuJoCo runs until the contacts settle. Velocities of the result are zero.
    """
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    d.qpos[:] = grasp_state(scene, arm_q)
    closed, _ = finger_commands()
    ctrl = arm_hold_command(scene, arm_q)
    for _ in range(int(round(settle_time / m.opt.timestep))):
        d.ctrl[ix.arm_actuators] = ctrl
        d.ctrl[ix.finger_actuators] = closed
        mujoco.mj_step(m, d)
    return d.qpos.copy()


def arm_hold_command(scene: Scene, arm_q: np.ndarray) -> np.ndarray:
    """Servo commands (7,) that hold the arm still at arm_q: q + tau_gravity / kp."""
    a = scene.arm_model
    d = mujoco.MjData(a)
    d.qpos[:7] = arm_q
    d.qpos[7:9] = scene.index.finger_contact_q
    mujoco.mj_inverse(a, d)
    return np.asarray(arm_q) + d.qfrc_inverse[:7] / scene.index.arm_kp


def load_dart_only_model(path: str | None = None) -> mujoco.MjModel:
    """The free dart alone (no arm, no board, no contacts): the constraint-free flight model in MJX."""
    scene = load_scene(path)
    spec = mujoco.MjSpec.from_file(str(scene.path))
    for a in list(spec.actuators):
        spec.delete(a)
    for p in list(spec.pairs):
        spec.delete(p)
    spec.delete(spec.body("iiwa_link_0"))
    spec.delete(spec.body("board"))
    spec.delete(spec.geom("floor"))
    return spec.compile()


REFERENCE_ARM_Q = np.array([0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0])  # rad, a neutral pose for the grasp settle


@functools.lru_cache(maxsize=4)
def _grasp_reference_cached(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    scene = read_scene(path)  # not load_scene: a variant's path must not evict the search's scene
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    d.qpos[:] = settled_grasp(scene, REFERENCE_ARM_Q)
    mujoco.mj_kinematics(m, d)
    b7 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "iiwa_link_7")
    R7, p7 = d.xmat[b7].reshape(3, 3), d.xpos[b7]
    rel_pos = R7.T @ (d.xpos[ix.dart_body] - p7)
    rel_rot = R7.T @ d.xmat[ix.dart_body].reshape(3, 3)
    return rel_pos, rel_rot, d.qpos[ix.finger_qpos].copy()


def grasp_reference(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dart COM in the link 7 frame (3,) m, dart rotation in link 7 (3, 3), finger qpos (2,) m) of the
    settled grasp: the held-dart equilibrium that every rollout starts from, whatever the arm pose."""
    return _grasp_reference_cached(str(scene.path))
