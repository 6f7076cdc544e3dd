"""The motion of the physics-engine cell: Ruckig along the door path, then the arm references.

The path position is a rest-to-rest, time-optimal jerk-limited profile along the arc length
of the ``[cell]`` door path (:class:`objectives.path.DoorPath`, with its blends), computed by
Ruckig under the limits ``(v, a, j)``; ``n_cycles`` cycles go/dwell/return/dwell are sampled at
the controller's rate and turned into arm angles by closed-form inverse kinematics
(:mod:`adapters.delta_kinematics`), with their rates and accelerations for the drives'
feed-forward. Ruckig (the mujoco extra) is passed in as a module, so this file imports
without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adapters.contract import AdapterError, MotionParams
from adapters.delta_kinematics import DeltaGeometry, inverse_kinematics
from objectives.path import DoorPath


@dataclass(frozen=True)
class Reference:
    """The drives' references of one trial on the control clock, from the motion start.

    Attributes
    ----------
    t_s : ndarray of shape (n,)
        Control sample times, s.
    pos_mm : ndarray of shape (n, 3)
        Platform centre, mm.
    theta_rad, omega_rad_s, alpha_rad_s2 : ndarray of shape (n, 3)
        Arm angles (rad), rates (rad/s) and angular accelerations (rad/s²).
    params : MotionParams
        The limits ``(v, a, j)`` along the path.
    move_s : float
        Duration of one move (Ruckig), s.
    period_s : float
        Cycle time ``2·(move + dwell)``, s.
    """

    t_s: NDArray[np.float64]
    pos_mm: NDArray[np.float64]
    theta_rad: NDArray[np.float64]
    omega_rad_s: NDArray[np.float64]
    alpha_rad_s2: NDArray[np.float64]
    params: MotionParams
    move_s: float
    period_s: float


def ruckig_move(ruckig: ModuleType, stroke_mm: float, params: MotionParams) -> Any:
    """The rest-to-rest, time-optimal jerk-limited move ``0 → stroke_mm`` (a ``ruckig.Trajectory``).

    Planned in metres (positions in m, limits in m/s, m/s², m/s³): in millimetres Ruckig's
    root finding fails on about 2.5 % of the search box (ruckig 0.19, e.g. ``v = 2500``,
    ``a = 30000``, ``j = 2.25e6`` on the 457 mm door path); in metres on none of ~7000 points.

    Raises
    ------
    AdapterError
        Ruckig finds no trajectory (its message says why).
    """
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [float(stroke_mm) * 1e-3]
    inp.current_velocity = inp.current_acceleration = inp.target_velocity = inp.target_acceleration = [0.0]
    inp.max_velocity, inp.max_acceleration = [params.v * 1e-3], [params.a * 1e-3]
    inp.max_jerk = [params.j * 1e-3]
    traj = ruckig.Trajectory(1)
    try:
        result = ruckig.Ruckig(1).calculate(inp, traj)
    except ruckig.RuckigError as exc:
        raise AdapterError(f"Ruckig found no trajectory for {params.as_dict()}: "
                           f"{str(exc).strip().splitlines()[0]}") from None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise AdapterError(f"Ruckig found no trajectory for {params.as_dict()}: {result}")
    return traj


def cycle_period_s(move_s: float, dwell_s: float) -> float:
    """Cycle time of go, dwell, return, dwell: ``2·(move + dwell)``, s."""
    return 2.0 * (move_s + dwell_s)


def arc_positions_mm(traj: Any, stroke_mm: float, period_s: float, t_s: NDArray) -> NDArray[np.float64]:
    """Arc length along the path at times ``t_s`` (shape (n,)) of go, dwell, return, dwell, mm.

    ``traj`` is :func:`ruckig_move`'s trajectory (in metres).
    """
    move = traj.duration
    phase = np.mod(t_s, period_s)
    back = phase >= period_s / 2
    tau = np.minimum(np.where(back, phase - period_s / 2, phase), move)
    s = 1e3 * np.array([traj.at_time(float(x))[0][0] for x in tau])
    return np.where(back, stroke_mm - s, s)


def plan_reference(ruckig: ModuleType, path: DoorPath, geometry: DeltaGeometry, params: MotionParams,
                   *, dwell_s: float, n_cycles: int, control_rate_hz: float) -> Reference:
    """The drives' references of one trial: ``n_cycles`` cycles from ``t = 0`` at the control rate.

    Parameters
    ----------
    ruckig : module
        The imported ``ruckig`` package.
    path : DoorPath
        The door path; its start is the robot's home.
    geometry : DeltaGeometry
    params : MotionParams
        ``(v, a, j)`` along the path, mm/s, mm/s², mm/s³.
    dwell_s : float
        Rest at each end of the path, s.
    n_cycles : int
        Cycles go/dwell/return/dwell.
    control_rate_hz : float
        Sampling rate of the references, Hz.

    Returns
    -------
    Reference
        Rates and accelerations by central differences on the control clock.
    """
    stroke = path.length_mm
    traj = ruckig_move(ruckig, stroke, params)
    period = cycle_period_s(traj.duration, dwell_s)
    dt = 1.0 / control_rate_hz
    t = np.arange(math.ceil(n_cycles * period / dt)) * dt
    pos = path.geometry(arc_positions_mm(traj, stroke, period, t))[0]
    theta = inverse_kinematics(geometry, pos)
    omega = np.gradient(theta, dt, axis=0)
    alpha = np.gradient(omega, dt, axis=0)
    return Reference(t, pos, theta, omega, alpha, params, traj.duration, period)
