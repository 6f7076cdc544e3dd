"""The MuJoCo model of the physics-engine cell: a Delta robot hanging from a compliant frame.

:func:`build_model` writes the MJCF from the options and compiles it; nothing here runs a
trajectory (that is :mod:`adapters.mujoco_cell`). The model, all in SI units (m, kg, s):

* **Frame**: one body at the robot's base plate with six joints (slides x, y, z and hinges
  about x, y, z through the base centre), its own mass and inertia, and an accelerometer site
  off its centre (the paper's frame IMU). Its springs and dampers are six fixed tendons, one
  per mode (*modal design*, below), calibrated so that its configured modes have the
  configured frequencies and damping ratios with the robot holding its home pose through its
  drives (*installed modes*, below).
* **Robot** (:mod:`adapters.delta_kinematics`): three upper arms hinged on the base at 120°,
  each with a motor (reflected rotor inertia as joint ``armature``) and a servo actuator; per
  arm a parallelogram of two rods with ball joints at the elbow; the platform (with payload
  and the platform IMU site) hangs from one rod's ball joint and the other five rod ends are
  tied to it by ``connect`` equality constraints, so it keeps its orientation.
* **Servos**: ``general`` actuators ``τ = kp·(c − q) − kv·q̇`` with the torque limit of the
  drive; the control ``c`` carries the reference plus velocity and inertia feed-forward
  (:meth:`ServoOptions.gains`).

Modal design. With ``M`` the 6×6 mass matrix of the frame coordinates (frame + robot held
rigid at the home pose, from ``mj_fullM``) and ``Φ`` the ``M``-orthonormal mode shapes of a
diagonal portal-frame stiffness ``K₀`` (:data:`PORTAL_FREQUENCY_RATIOS`), each tendon ``k``
has length ``u_k · q`` with ``u_k = M φ_k``, stiffness ``ω_k²`` and damping ``2 ζ_k ω_k``::

    K = Σ_k ω_k² u_k u_kᵀ = M Φ Ω² Φᵀ M,      C = M Φ (2 Z Ω) Φᵀ M

so ``Φᵀ K Φ = Ω²`` and ``Φᵀ C Φ = 2 Z Ω``: decoupled modes at ``ω_k, ζ_k`` for a rigid robot.
The tendons' rest lengths ``Φᵀ g / ω²`` (``g``: the gravity load on the frame coordinates)
put the static equilibrium at ``q = 0``, whatever the stiffness.

Installed modes. The robot is not rigid: its drives (PD servos holding the pose) turn the
frame's motion into arm motion and damp it through ``kv``, adding up to ≈ 20 % to a mode's
damping ratio and shifting its frequency by < 1 %. The configured frequencies and damping
ratios are those of the *installed* frame, the whole cell with the robot holding its home
pose, as an impact test on the rig measures them. :func:`build_model` gets there by a short
fixed-point iteration on the configured modes (:func:`installed_modes`: eigenvalues of the
linearised step of the full model): ``ω_k ← ω_k · f_k / f̂_k`` and ``ζ_k ← ζ_k + (ζ_k* − ζ̂_k)``
(the drives' share of the damping is nearly additive), until both match within
:data:`CALIBRATION_RTOL`. The modes not configured keep their portal-frame springs; the
robot couples them strongly (rocking against the arms), so they come out shifted and damped.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import linalg

from adapters.delta_kinematics import DeltaGeometry, inverse_kinematics

if TYPE_CHECKING:  # the mujoco extra is imported lazily, by the caller
    import mujoco

_Strict = ConfigDict(extra="forbid", strict=True, frozen=True)

# Ours: the frame's six coordinates, in the order of the joints and of PORTAL_FREQUENCY_RATIOS.
FRAME_JOINTS = ("frame_x", "frame_y", "frame_z", "frame_rx", "frame_ry", "frame_rz")
# Ours: decoupled frequencies of a portal frame relative to its Y sway, in FRAME_JOINTS order:
# X sway 1.3, Y sway 1.0 (the lowest), bounce 4.0, rocking about X and Y 2.6 and 2.9, torsion
# 1.8. They only shape the modes (how sway couples with rocking through the robot's hanging
# mass) and space the modes not configured; the frequencies come from FrameOptions.modes.
PORTAL_FREQUENCY_RATIOS = (1.3, 1.0, 4.0, 2.6, 2.9, 1.8)
N_FRAME_MODES = len(FRAME_JOINTS)
# Ours: the installed modes (robot holding its pose) match the configured ones to 1e-4
# (relative, frequency and damping ratio) after 2–4 steps of the fixed point; 8 is a backstop.
CALIBRATION_RTOL = 1e-4
CALIBRATION_MAX_STEPS = 8
# Ours: relative step of the centred finite differences of mjd_transitionFD.
LINEARISE_EPS = 1e-6


class ModeOptions(BaseModel):
    """One frame mode: natural frequency (Hz, > 0) and damping ratio ζ (in (0, 1))."""

    model_config = _Strict
    freq_hz: float = Field(gt=0)
    damping: float = Field(gt=0, lt=1)


# Ours: the lowest mode near 10 Hz (a stiffer frame than the paper's 7.6 Hz, as after the
# paper's mitigation), ζ = 0.02 (paper: the frame rings ≈ 3 s); the next two modes spaced like
# a portal frame's rocking/torsion, a little more damped.
DEFAULT_FRAME_MODES: tuple[dict[str, float], ...] = (
    {"freq_hz": 10.0, "damping": 0.02},
    {"freq_hz": 13.5, "damping": 0.025},
    {"freq_hz": 19.0, "damping": 0.03},
)


class FrameOptions(BaseModel):
    """The compliant frame the robot hangs from.

    Attributes
    ----------
    modes : list of ModeOptions
        The lowest 1–6 modes, ascending. Modes not given continue from the last given one
        with the portal frame's frequency ratios and its damping.
    mass_kg : float
        Moving mass of the frame top (beams and base plate), kg. Ours: 150.
    inertia_kg_m2 : [ixx, iyy, izz]
        Its inertia about its centre of mass, kg·m². Ours: a 1.2 × 1.2 × 0.2 m steel top.
    com_height_mm : float
        Its centre of mass above the base plate, mm. Ours: 100.
    imu_mm : [x, y, z]
        Frame IMU position in the base frame, mm; off-centre, so it also feels torsion.
    frequency_jitter : float
        Every repeat scales all frame frequencies by ``1 + ε``, ``ε ~ U(−x, x)``; in [0, 0.5).
        Ours: 0.005 (a few kelvin, a payload change).
    """

    model_config = _Strict
    modes: list[ModeOptions] = Field(
        default_factory=lambda: [ModeOptions(**m) for m in DEFAULT_FRAME_MODES],
        min_length=1, max_length=N_FRAME_MODES,
    )
    mass_kg: float = Field(150.0, gt=0)
    inertia_kg_m2: list[float] = Field(default_factory=lambda: [18.5, 18.5, 36.0],
                                       min_length=3, max_length=3)
    com_height_mm: float = 100.0
    imu_mm: list[float] = Field(default_factory=lambda: [450.0, 250.0, 0.0], min_length=3, max_length=3)
    frequency_jitter: float = Field(0.005, ge=0, lt=0.5)

    @model_validator(mode="after")
    def _ascending(self) -> FrameOptions:
        freqs = [m.freq_hz for m in self.modes]
        if any(b <= a for a, b in itertools.pairwise(freqs)):
            raise ValueError(f"modes: frequencies must be strictly ascending, got {freqs}")
        if any(x <= 0 for x in self.inertia_kg_m2):
            raise ValueError(f"inertia_kg_m2: must be > 0, got {self.inertia_kg_m2}")
        return self

    def all_modes(self) -> list[tuple[float, float]]:
        """``(freq_hz, damping)`` of all six modes: the given ones, then the portal ratios."""
        given = [(m.freq_hz, m.damping) for m in self.modes]
        ratios = sorted(PORTAL_FREQUENCY_RATIOS)
        last_f, last_z = given[-1]
        rest = [(last_f * r / ratios[len(given) - 1], last_z) for r in ratios[len(given):]]
        return given + rest


class RobotOptions(BaseModel):
    """The Delta robot: lengths (mm) and masses (kg).

    Ours: lengths of :class:`adapters.delta_kinematics.DeltaGeometry`; masses of a
    carbon-fibre Delta of that size (aluminium upper arms, carbon rods, a light platform)
    with a 1 kg payload, about 2.8 kg moving with the platform.

    Attributes
    ----------
    base_radius_mm, upper_arm_mm, forearm_mm, platform_radius_mm : float
        ``R, L, l, r`` of :class:`~adapters.delta_kinematics.DeltaGeometry`, mm.
    rod_spacing_mm : float
        Distance between the two rods of a parallelogram, mm.
    upper_arm_kg, rod_kg, platform_kg, payload_kg : float
        Mass of one upper arm, of one rod, of the platform and of the payload, kg.
    """

    model_config = _Strict
    base_radius_mm: float = Field(200.0, gt=0)
    upper_arm_mm: float = Field(400.0, gt=0)
    forearm_mm: float = Field(950.0, gt=0)
    platform_radius_mm: float = Field(60.0, gt=0)
    rod_spacing_mm: float = Field(100.0, gt=0)
    upper_arm_kg: float = Field(1.2, gt=0)
    rod_kg: float = Field(0.15, gt=0)
    platform_kg: float = Field(0.6, gt=0)
    payload_kg: float = Field(1.0, ge=0)

    def geometry(self) -> DeltaGeometry:
        """The four kinematic lengths."""
        return DeltaGeometry(self.base_radius_mm, self.upper_arm_mm, self.forearm_mm,
                             self.platform_radius_mm)

    def arm_inertia_kg_m2(self) -> float:
        """Load inertia one motor sees, kg·m² (without the rotor): the upper arm as a rod
        about its end plus, lumped at the elbow, both rods and a third of platform and payload."""
        arm_m = self.upper_arm_mm * 1e-3
        lumped = 2 * self.rod_kg + (self.platform_kg + self.payload_kg) / 3
        return self.upper_arm_kg * arm_m**2 / 3 + lumped * arm_m**2


class ServoOptions(BaseModel):
    """The joint drives: motor and gearbox, PD position loop, following-error monitor.

    Attributes
    ----------
    armature_kg_m2 : float
        Rotor inertia reflected to the arm (``J_rotor · gear²``), kg·m². Ours: 0.08
        (1.3e-4 kg·m² servo motor behind a 25:1 gearbox).
    peak_torque_nm : float
        Peak torque at the arm, N·m. Ours: 250 (10 N·m motor peak × 25).
    bandwidth_hz : float
        Position-loop natural frequency, Hz. Ours: 40 (a stiff industrial axis).
    damping : float
        Position-loop damping ratio. Ours: 0.7.
    max_following_error_deg : float
        The drive stops the trial (an :class:`~adapters.contract.AdapterError`) when any
        arm lags its reference by more than this, deg. Ours: 1 (≈ 7 mm at the elbow).
    """

    model_config = _Strict
    armature_kg_m2: float = Field(0.08, gt=0)
    peak_torque_nm: float = Field(250.0, gt=0)
    bandwidth_hz: float = Field(40.0, gt=0)
    damping: float = Field(0.7, gt=0)
    max_following_error_deg: float = Field(1.0, gt=0)

    def gains(self, load_inertia_kg_m2: float) -> tuple[float, float, float]:
        """``(kp N·m/rad, kv N·m·s/rad, J kg·m²)`` for a load inertia (rotor excluded).

        ``J = armature + load``; ``kp = J ω²``, ``kv = 2 ζ J ω`` (``ω = 2π·bandwidth``). The
        drive also feeds ``J`` forward (inertia feed-forward, as tuned drives do).
        """
        inertia = self.armature_kg_m2 + load_inertia_kg_m2
        omega = 2.0 * math.pi * self.bandwidth_hz
        return inertia * omega**2, 2.0 * self.damping * inertia * omega, inertia


@dataclass(frozen=True)
class FrameDesign:
    """The frame springs of :func:`build_model`, for the checks and the per-repeat jitter.

    Attributes
    ----------
    freq_hz, damping : ndarray of shape (6,)
        Target modal frequencies (Hz) and damping ratios, ascending: the configured modes, then
        the portal-frame ones (:meth:`FrameOptions.all_modes`).
    shapes : ndarray of shape (6, 6)
        ``Φ``: column ``k`` is mode ``k`` in the frame coordinates (m, rad), ``Φᵀ M Φ = I``.
    mass_matrix : ndarray of shape (6, 6)
        ``M`` of the frame coordinates at the home pose, kg, kg·m, kg·m².
    spring_freq_hz, spring_damping : ndarray of shape (6,)
        What the tendons of mode ``k`` are built with (frequency, Hz, and damping ratio for a
        rigid robot), after the calibration of the configured modes.
    installed_freq_hz, installed_damping : ndarray of shape (n_configured,)
        The configured modes of the whole model, robot holding its home pose
        (:func:`installed_modes`), Hz and damping ratio.
    """

    freq_hz: NDArray[np.float64]
    damping: NDArray[np.float64]
    shapes: NDArray[np.float64]
    mass_matrix: NDArray[np.float64]
    spring_freq_hz: NDArray[np.float64]
    spring_damping: NDArray[np.float64]
    installed_freq_hz: NDArray[np.float64]
    installed_damping: NDArray[np.float64]


def _vec(v: NDArray | list[float]) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def mjcf(robot: RobotOptions, frame: FrameOptions, servo: ServoOptions, home_mm: NDArray,
         timestep_s: float, tendons: list[tuple[NDArray, float, float, float]] | None = None) -> str:
    """The MJCF of the cell with the robot at ``home_mm`` (the reference configuration).

    Parameters
    ----------
    robot, frame, servo : options
    home_mm : ndarray of shape (3,)
        Platform centre at the reference pose (where the chains close), mm.
    timestep_s : float
        Physics step, s.
    tendons : list of (coef (6,), stiffness, damping, rest length), optional
        The frame springs; None builds the model without them (to measure ``M`` first).

    Returns
    -------
    str
        The MJCF document.
    """
    geo = robot.geometry()
    theta = inverse_kinematics(geo, home_mm[None, :])
    elbows = geo.elbows_mm(theta)[0] * 1e-3
    u, t = geo.radial(), geo.tangent()
    shoulders = geo.base_radius_mm * 1e-3 * u
    home = np.asarray(home_mm) * 1e-3
    half_w = robot.rod_spacing_mm * 1e-3 / 2
    r = geo.platform_radius_mm * 1e-3
    kp, kv, _ = servo.gains(robot.arm_inertia_kg_m2())
    com = [0.0, 0.0, frame.com_height_mm * 1e-3]
    lines = [
        '<mujoco model="quietframe-delta">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{timestep_s:.9g}" integrator="implicitfast" solver="Newton"'
        ' iterations="50" tolerance="1e-10">',
        '    <flag contact="disable"/>',
        '  </option>',
        '  <worldbody>',
        '    <body name="frame">',
        f'      <inertial pos="{_vec(com)}" mass="{frame.mass_kg:.9g}" '
        f'diaginertia="{_vec(frame.inertia_kg_m2)}"/>',
    ]
    axes = np.eye(3)
    for k, name in enumerate(FRAME_JOINTS):
        kind = "slide" if k < 3 else "hinge"
        lines.append(f'      <joint name="{name}" type="{kind}" axis="{_vec(axes[k % 3])}"/>')
    lines += [
        f'      <geom type="box" size="0.6 0.6 0.1" pos="{_vec(com)}" mass="0" rgba=".5 .5 .5 .3"/>',
        f'      <site name="frame_imu" pos="{_vec(np.asarray(frame.imu_mm) * 1e-3)}"/>',
    ]
    equality = []
    for i in range(3):
        lines += [
            f'      <body name="arm{i}" pos="{_vec(shoulders[i])}">',
            f'        <joint name="shoulder{i}" type="hinge" axis="{_vec(t[i])}" '
            f'armature="{servo.armature_kg_m2:.9g}"/>',
            f'        <geom type="capsule" size="0.025" fromto="0 0 0 {_vec(elbows[i] - shoulders[i])}" '
            f'mass="{robot.upper_arm_kg:.9g}"/>',
        ]
        for side, sign in (("a", 1.0), ("b", -1.0)):
            top = elbows[i] + sign * half_w * t[i]
            bottom = home + r * u[i] + sign * half_w * t[i]
            rod = f"rod{i}{side}"
            lines += [
                f'        <body name="{rod}" pos="{_vec(top - shoulders[i])}">',
                # Ours: a little damping and armature on the rod's ball joints keep the free
                # spin of a thin rod about its own axis well conditioned.
                f'          <joint name="{rod}_elbow" type="ball" damping="1e-4" armature="1e-5"/>',
                f'          <geom type="capsule" size="0.008" fromto="0 0 0 {_vec(bottom - top)}" '
                f'mass="{robot.rod_kg:.9g}"/>',
            ]
            if rod == "rod0a":
                lines += [
                    f'          <body name="platform" pos="{_vec(home - top)}">',
                    f'            <joint name="platform_ball" type="ball" pos="{_vec(bottom - home)}" '
                    'damping="1e-4"/>',
                    f'            <geom type="cylinder" size="{r + 0.01:.9g} 0.01" '
                    f'mass="{robot.platform_kg:.9g}"/>',
                    f'            <geom type="sphere" size="0.04" pos="0 0 -0.05" '
                    f'mass="{robot.payload_kg:.9g}"/>',
                    '            <site name="platform_imu"/>',
                    '          </body>',
                ]
            else:
                # Physics + Ours: as stiff as MuJoCo resolves stably (time constant of two steps);
                # the chains then close within 0.4 mm at the fastest corner of the search box.
                equality.append(f'    <connect body1="{rod}" body2="platform" anchor="{_vec(bottom - top)}"'
                                f' solref="{2 * timestep_s:.9g} 1"/>')
            lines.append('        </body>')
        lines.append('      </body>')
    lines += ['    </body>', '  </worldbody>', '  <equality>', *equality, '  </equality>']
    if tendons:
        lines.append('  <tendon>')
        for k, (coef, stiffness, damping, rest) in enumerate(tendons):
            lines.append(f'    <fixed name="mode{k}" stiffness="{stiffness:.12g}" damping="{damping:.12g}" '
                         f'springlength="{rest:.12g}">')
            lines += [f'      <joint joint="{j}" coef="{c:.12g}"/>'
                      for j, c in zip(FRAME_JOINTS, coef, strict=True)]
            lines.append('    </fixed>')
        lines.append('  </tendon>')
    lines.append('  <actuator>')
    lines += [f'    <general name="servo{i}" joint="shoulder{i}" gainprm="{kp:.9g}" biastype="affine" '
              f'biasprm="0 {-kp:.9g} {-kv:.9g}" forcerange="{-servo.peak_torque_nm:.9g} '
              f'{servo.peak_torque_nm:.9g}"/>' for i in range(3)]
    lines += ['  </actuator>', '  <sensor>',
              '    <accelerometer name="platform_acc" site="platform_imu"/>',
              '    <accelerometer name="frame_acc" site="frame_imu"/>',
              '  </sensor>', '</mujoco>']
    return "\n".join(lines)


def _frame_loads(mj: ModuleType, model: mujoco.MjModel) -> tuple[NDArray, NDArray]:
    """``(M (6, 6), g (6,))`` of the frame coordinates at the reference pose, at rest."""
    data = mj.MjData(model)
    mj.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    if hasattr(data, "qM"):  # mujoco 3: mj_fullM(m, dst, M)
        mj.mj_fullM(model, full, data.qM)
    else:  # mujoco 4: mj_fullM(m, d, dst)
        mj.mj_fullM(model, data, full)
    dofs = [model.jnt_dofadr[model.joint(name).id] for name in FRAME_JOINTS]
    return full[np.ix_(dofs, dofs)], data.qfrc_bias[dofs].copy()


def installed_modes(mj: ModuleType, model: mujoco.MjModel, mode_loads: NDArray,
                    n_modes: int) -> tuple[NDArray, NDArray]:
    """Frequencies and damping ratios of the first ``n_modes`` frame modes of the whole model.

    The step of the full model (frame, robot, drives holding the reference pose with zero
    command) is linearised by centred finite differences (``mjd_transitionFD``); its
    eigenvalues ``z`` give ``λ = ln z / timestep``, ``f = |λ|/2π``, ``ζ = −Re λ/|λ|``. Mode
    ``k`` is the eigenvector (``Im λ > 0``) whose frame part projects most on ``M φ_k``,
    relative to its whole position part.

    Parameters
    ----------
    mj : module
        The imported ``mujoco`` package.
    model : mujoco.MjModel
        The compiled cell (with its frame tendons).
    mode_loads : ndarray of shape (6, 6)
        Column ``k``: ``M φ_k``, mode ``k``'s load pattern on the frame coordinates.
    n_modes : int
        How many modes, from the lowest.

    Returns
    -------
    freq_hz, damping : ndarray of shape (n_modes,)
    """
    data = mj.MjData(model)
    mj.mj_forward(model, data)
    n = 2 * model.nv + model.na
    step = np.zeros((n, n))
    mj.mjd_transitionFD(model, data, LINEARISE_EPS, True, step, None, None, None)
    z, vectors = np.linalg.eig(step)
    lam = np.log(z.astype(complex)) / model.opt.timestep
    dofs = [model.jnt_dofadr[model.joint(name).id] for name in FRAME_JOINTS]
    position = vectors[: model.nv]
    score = np.abs(position[dofs].T @ mode_loads[:, :n_modes]) / np.linalg.norm(position, axis=0)[:, None]
    score[lam.imag <= 0] = 0.0
    picked = lam[np.argmax(score, axis=0)]
    return np.abs(picked) / (2 * math.pi), -picked.real / np.abs(picked)


def _tendons(coefs: NDArray, rest_load: NDArray, freq_hz: NDArray,
             damping: NDArray) -> list[tuple[NDArray, float, float, float]]:
    """The six frame tendons ``(coef, stiffness ω², damping 2ζω, rest length Φᵀg/ω²)``."""
    omega = 2 * math.pi * freq_hz
    return [(coefs[k], omega[k] ** 2, 2 * damping[k] * omega[k], rest_load[k] / omega[k] ** 2)
            for k in range(N_FRAME_MODES)]


def _set_tendons(model: mujoco.MjModel, tendons: list[tuple[NDArray, float, float, float]]) -> None:
    """Write the tendons' stiffness, damping and rest length into a compiled model."""
    for k, (_, stiffness, damping, rest) in enumerate(tendons):
        model.tendon_stiffness[k] = stiffness
        model.tendon_damping[k] = damping
        model.tendon_lengthspring[k] = rest


def build_model(mj: ModuleType, robot: RobotOptions, frame: FrameOptions, servo: ServoOptions,
                home_mm: NDArray, timestep_s: float) -> tuple[mujoco.MjModel, FrameDesign]:
    """Compile the cell with its frame springs calibrated for the configured installed modes.

    The calibration (module docstring, "Installed modes") is cached per set of arguments, so
    cells built again with the same options (one per benchmark seed) compile once more only.

    Parameters
    ----------
    mj : module
        The imported ``mujoco`` package.
    robot, frame, servo : options
    home_mm : ndarray of shape (3,)
        The robot's home (rest) position, mm: the reference pose of the model.
    timestep_s : float
        Physics step, s.

    Returns
    -------
    model : mujoco.MjModel
    design : FrameDesign

    Raises
    ------
    ValueError
        A configured damping ratio below what the drives alone give the mode (one line
        naming the key).
    """
    design, tendons = _calibrated(mj, robot.model_dump_json(), frame.model_dump_json(),
                                  servo.model_dump_json(), tuple(float(x) for x in home_mm), timestep_s)
    model = mj.MjModel.from_xml_string(mjcf(robot, frame, servo, np.asarray(home_mm), timestep_s, tendons))
    return model, design


@functools.lru_cache(maxsize=32)
def _calibrated(mj: ModuleType, robot_json: str, frame_json: str, servo_json: str,
                home_mm: tuple[float, ...], timestep_s: float,
                ) -> tuple[FrameDesign, list[tuple[NDArray, float, float, float]]]:
    """:func:`build_model`'s design and tendons, from the options as JSON (hashable: cached)."""
    robot, frame = RobotOptions.model_validate_json(robot_json), FrameOptions.model_validate_json(frame_json)
    servo, home = ServoOptions.model_validate_json(servo_json), np.asarray(home_mm)
    bare = mj.MjModel.from_xml_string(mjcf(robot, frame, servo, home, timestep_s))
    mass, gravity = _frame_loads(mj, bare)
    omega0_sq = np.diag(mass) * (np.asarray(PORTAL_FREQUENCY_RATIOS) * 2 * math.pi) ** 2
    _, shapes = linalg.eigh(np.diag(omega0_sq), mass)
    target_hz, target_zeta = (np.array(x) for x in zip(*frame.all_modes(), strict=True))
    coefs = (mass @ shapes).T  # row k: u_k = M φ_k
    rest_load = shapes.T @ gravity
    spring_hz, spring_zeta = target_hz.copy(), target_zeta.copy()
    tendons = _tendons(coefs, rest_load, spring_hz, spring_zeta)
    model = mj.MjModel.from_xml_string(mjcf(robot, frame, servo, home, timestep_s, tendons))
    n = len(frame.modes)
    for _ in range(CALIBRATION_MAX_STEPS):
        freq, zeta = installed_modes(mj, model, coefs.T, n)
        if (np.all(np.abs(freq / target_hz[:n] - 1) < CALIBRATION_RTOL)
                and np.all(np.abs(zeta / target_zeta[:n] - 1) < CALIBRATION_RTOL)):
            break
        spring_hz[:n] *= target_hz[:n] / freq
        spring_zeta[:n] += target_zeta[:n] - zeta
        if np.any(spring_zeta[:n] <= 0):
            k = int(np.argmax(spring_zeta[:n] <= 0))
            raise ValueError(
                f"adapter.options.frame.modes[{k}].damping: the robot's drives alone damp this mode to "
                f"ζ ≈ {target_zeta[k] - spring_zeta[k]:.4f}; configure more than that, "
                f"got {float(target_zeta[k])!r}")
        tendons = _tendons(coefs, rest_load, spring_hz, spring_zeta)
        _set_tendons(model, tendons)
    else:
        freq, zeta = installed_modes(mj, model, coefs.T, n)
    design = FrameDesign(target_hz, target_zeta, shapes, mass, spring_hz, spring_zeta, freq, zeta)
    return design, tendons
