"""Closed-form kinematics of a three-arm Delta robot (Clavel's parallel robot).

Geometry, in the robot base frame (z up, the platform hangs below, z < 0): arm ``i`` sits at
azimuth ``φ_i = 0°, 120°, 240°`` with its radial unit vector ``u_i = (cos φ_i, sin φ_i, 0)``
and its hinge axis along the tangent ``t_i = (−sin φ_i, cos φ_i, 0)``. The shoulder hinge is
at ``R·u_i``; the upper arm of length ``L`` points to the elbow
``E_i = R·u_i + L·(cos θ_i·u_i − sin θ_i·z)`` (``θ_i > 0`` lowers the arm, positive about
``t_i``). A parallelogram forearm of length ``l`` joins the elbow to the platform point
``p + r·u_i``, so the platform translates without turning::

    |E_i(θ_i) − (p + r·u_i)| = l                                     (one per arm)

Inverse kinematics solves each arm's equation for ``θ_i`` in closed form
(``A cos θ + B sin θ = C``, the elbow-out branch); forward kinematics intersects the three
spheres of radius ``l`` around ``E_i − r·u_i`` (the lower intersection). Units: mm and rad.

Examples
--------
>>> geo = DeltaGeometry()
>>> theta = inverse_kinematics(geo, [[0.0, 100.0, -910.0]])
>>> [round(float(x), 1) + 0.0 for x in forward_kinematics(geo, theta)[0]]   # + 0.0: no -0.0
[0.0, 100.0, -910.0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Physics: the three arms of a Delta robot, 120° apart.
ARM_AZIMUTHS_RAD = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)


@dataclass(frozen=True)
class DeltaGeometry:
    """The four lengths of a Delta robot, mm.

    Ours: defaults near a mid-size industrial Delta (1.1–1.3 m working diameter) that reaches
    the paper's door path (z from −960 to −860 mm, y ±150 mm) with upper-arm angles of 1–35°,
    far from the singular stretched and folded poses.

    Attributes
    ----------
    base_radius_mm : float
        ``R``: centre of the base to a shoulder hinge, mm.
    upper_arm_mm : float
        ``L``: shoulder hinge to elbow, mm.
    forearm_mm : float
        ``l``: elbow to platform joint (each parallelogram rod), mm.
    platform_radius_mm : float
        ``r``: centre of the platform to a forearm's platform joint, mm.
    """

    base_radius_mm: float = 200.0
    upper_arm_mm: float = 400.0
    forearm_mm: float = 950.0
    platform_radius_mm: float = 60.0

    def radial(self) -> NDArray[np.float64]:
        """Unit vectors ``u_i`` of the three arms, shape (3, 3) (arm, xyz)."""
        phi = np.asarray(ARM_AZIMUTHS_RAD)
        return np.stack([np.cos(phi), np.sin(phi), np.zeros(3)], axis=1)

    def tangent(self) -> NDArray[np.float64]:
        """Hinge axes ``t_i`` of the three arms, shape (3, 3) (arm, xyz)."""
        phi = np.asarray(ARM_AZIMUTHS_RAD)
        return np.stack([-np.sin(phi), np.cos(phi), np.zeros(3)], axis=1)

    def elbows_mm(self, theta_rad: ArrayLike) -> NDArray[np.float64]:
        """Elbow positions ``E_i`` for arm angles ``theta_rad`` (shape (n, 3)), mm, shape (n, 3, 3)."""
        theta = np.atleast_2d(np.asarray(theta_rad, dtype=float))
        u, down = self.radial(), np.array([0.0, 0.0, -1.0])
        reach = np.cos(theta)[..., None] * u + np.sin(theta)[..., None] * down
        return self.base_radius_mm * u + self.upper_arm_mm * reach


def inverse_kinematics(geometry: DeltaGeometry, pos_mm: ArrayLike) -> NDArray[np.float64]:
    """Upper-arm angles that put the platform centre at ``pos_mm``.

    Parameters
    ----------
    geometry : DeltaGeometry
    pos_mm : array_like of shape (n, 3)
        Platform centre in the base frame, mm.

    Returns
    -------
    theta_rad : ndarray of shape (n, 3)
        Angle of each upper arm below the base plane, rad (elbow-out branch).

    Raises
    ------
    ValueError
        A position the arms cannot reach; the message names the first one.
    """
    p = np.atleast_2d(np.asarray(pos_mm, dtype=float))
    big_l, small_l = geometry.upper_arm_mm, geometry.forearm_mm
    theta = np.empty((len(p), 3))
    for i, (u, t) in enumerate(zip(geometry.radial(), geometry.tangent(), strict=True)):
        # Arm i's plane coordinates of the platform joint, relative to the shoulder.
        dx = p @ u + geometry.platform_radius_mm - geometry.base_radius_mm
        dy, z = p @ t, p[:, 2]
        # (L cos θ − dx)² + dy² + (L sin θ + z)² = l²  <=>  −dx cos θ + z sin θ = c
        c = (small_l**2 - big_l**2 - dx**2 - dy**2 - z**2) / (2.0 * big_l)
        rho = np.hypot(dx, z)
        ratio = c / rho
        if np.any(np.abs(ratio) > 1.0):
            bad = p[np.argmax(np.abs(ratio) > 1.0)]
            raise ValueError(f"platform position {bad.tolist()} mm is out of the Delta robot's reach")
        theta[:, i] = np.arctan2(z, -dx) + np.arccos(ratio)
    return theta


def forward_kinematics(geometry: DeltaGeometry, theta_rad: ArrayLike) -> NDArray[np.float64]:
    """Platform centre for upper-arm angles ``theta_rad``.

    Parameters
    ----------
    geometry : DeltaGeometry
    theta_rad : array_like of shape (n, 3)
        Arm angles, rad.

    Returns
    -------
    pos_mm : ndarray of shape (n, 3)
        Platform centre, mm (the lower of the two assembly modes).
    """
    centres = geometry.elbows_mm(theta_rad) - geometry.platform_radius_mm * geometry.radial()
    c1, c2, c3 = centres[:, 0], centres[:, 1], centres[:, 2]
    # |p − c_k|² = l² for k = 1, 2, 3; subtracting the first gives two planes n_k · p = d_k.
    n2, n3 = 2.0 * (c2 - c1), 2.0 * (c3 - c1)
    sq = np.sum(centres**2, axis=2)
    d2, d3 = sq[:, 1] - sq[:, 0], sq[:, 2] - sq[:, 0]
    direction = np.cross(n2, n3)
    # A point on both planes: the combination of n2, n3 that satisfies both equations.
    g = np.stack([np.stack([np.sum(n2 * n2, 1), np.sum(n2 * n3, 1)], 1),
                  np.stack([np.sum(n3 * n2, 1), np.sum(n3 * n3, 1)], 1)], 1)
    w = np.linalg.solve(g, np.stack([d2, d3], 1)[..., None])[..., 0]
    base = w[:, :1] * n2 + w[:, 1:] * n3
    # Sphere 1 along the line base + s·direction: a s² + b s + c = 0.
    rel = base - c1
    a = np.sum(direction**2, 1)
    b = 2.0 * np.sum(direction * rel, 1)
    c = np.sum(rel**2, 1) - geometry.forearm_mm**2
    root = np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))
    candidates = base[:, None, :] + ((-b[:, None] + np.stack([root, -root], 1)) / (2 * a[:, None]))[
        ..., None] * direction[:, None, :]
    lower = np.argmin(candidates[..., 2], axis=1)
    return candidates[np.arange(len(candidates)), lower]
