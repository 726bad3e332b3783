"""URDF text of the virtual MTM, generated from the dVRK MTM's standard DH table.

Kinematics: the published standard Denavit-Hartenberg parameters of the da Vinci Research
Kit MTM (jhu-dvrk/sawIntuitiveResearchKit, ``share/kinematic/mtmr.json``): seven revolute
joints, outer yaw, shoulder pitch, elbow pitch, wrist platform, wrist pitch, wrist yaw,
wrist roll; upper arm 0.2794 m, forearm 0.3645 m, wrist platform offset 0.1506 m; the MTMR
joint limits. At ``q = 0`` the upper arm hangs down (-z), the forearm points along -y and
the handle sits at about (0, -0.364, -0.129) m in the MTM base (z up).

Dynamics are a documented simplification (the dVRK does not publish link inertias): link
masses of a few kg in the proximal links, the centre of mass halfway along each DH
segment, a rod-like isotropic inertia. The handle (the tip, where the hand acts) is the
origin of the last link, which also holds its centre of mass, so that PyBullet's
centre-of-mass-based Jacobian and link velocities refer to the handle point. There are no
collision shapes: the MTM never touches the eye, the robot or the floor.

URDF chain: the joint ``i`` origin is ``Tz(d_{i-1}) Tx(a_{i-1}) Rx(alpha_{i-1}) Rz(offset_i)``
(the constant part of the previous DH transform, then the joint offset), its axis is z, so
the child link frame is the DH frame ``i-1`` rotated by ``q_i + offset_i``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DHLink:
    """One standard-DH row with its joint limits (rad) and the link's mass (kg)."""

    name: str
    alpha_rad: float
    a_m: float
    d_m: float
    offset_rad: float
    q_min_rad: float
    q_max_rad: float
    mass_kg: float
    effort_nm: float


HALF_PI = np.pi / 2

#: The dVRK MTM (right) standard DH table; masses are pcle's simplified model.
MTM_DH: tuple[DHLink, ...] = (
    DHLink("outer_yaw", HALF_PI, 0.0, 0.0, -HALF_PI, -1.13446, 0.698132, 1.20, 10.0),
    DHLink("shoulder_pitch", 0.0, 0.2794, 0.0, -HALF_PI, -0.261799, 0.872665, 0.90, 10.0),
    DHLink("elbow_pitch", -HALF_PI, 0.3645, 0.0, HALF_PI, -0.872665, 0.610865, 0.60, 10.0),
    DHLink("wrist_platform", HALF_PI, 0.0, 0.1506, 0.0, -1.22173, 4.01426, 0.25, 2.0),
    DHLink("wrist_pitch", -HALF_PI, 0.0, 0.0, 0.0, -1.5708, 3.14159, 0.12, 2.0),
    DHLink("wrist_yaw", HALF_PI, 0.0, 0.0, -HALF_PI, -0.785398, 0.785398, 0.06, 2.0),
    DHLink("wrist_roll", 0.0, 0.0, 0.0, HALF_PI, -8.37758, 7.85398, 0.05, 1.0),
)

#: Radius used for the rod-like inertias and the visual cylinders, m.
LINK_RADIUS_M = 0.012
#: Floor on each principal inertia: the wrist gimbal links of a few tens of grams would
#: otherwise have ~1e-5 kg m^2, which with joint damping makes the explicit 600 Hz
#: integration unstable (damping time constant I/b below one step).
MIN_INERTIA_KG_M2 = 1e-4


def _const_part(link: DHLink) -> np.ndarray:
    """``Tz(d) Tx(a) Rx(alpha)`` as a 4x4 matrix."""
    ca, sa = np.cos(link.alpha_rad), np.sin(link.alpha_rad)
    return np.array([[1.0, 0.0, 0.0, link.a_m], [0.0, ca, -sa, 0.0], [0.0, sa, ca, link.d_m], [0.0, 0.0, 0.0, 1.0]])


def _rz(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out


def _origin(T: np.ndarray) -> str:
    # scipy's extrinsic "xyz" angles are URDF's fixed-axis roll, pitch, yaw. At pitch
    # +-90 deg scipy warns about gimbal lock; the angles it returns still rebuild R exactly.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        from scipy.spatial.transform import Rotation  # here: only a URDF cache miss pays its import

        r, p, y = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    x, yy, z = T[:3, 3]
    return f'<origin xyz="{x:.17g} {yy:.17g} {z:.17g}" rpy="{r:.17g} {p:.17g} {y:.17g}"/>'


def link_com_m(link: DHLink, is_tip: bool) -> np.ndarray:
    """The centre of mass (3,) of a link in its URDF frame (the DH frame ``i-1`` turned by the joint), m.

    Halfway to the next joint, ``(a/2, 0, d/2)``; the tip's is at its origin (the handle). The
    URDF writes these values with 9 significant digits, which keeps them exact (halves of
    4-digit table entries).
    """
    seg = np.array([link.a_m, 0.0, link.d_m])
    return np.zeros(3) if is_tip else seg / 2.0


def gravity_table(links: tuple[DHLink, ...] = MTM_DH) -> np.ndarray:
    """The ``(n, 4)`` table ``[mass (kg), com_x, com_y, com_z (m)]`` of the URDF's links (read-only).

    The inputs of the gravity torque kernel (:func:`pcle_cli.sim.mtm_kernels.mtm_state`): the
    same masses and centres of mass as the URDF text of :func:`mtm_urdf`.
    """
    n = len(links)
    out = np.array([[lk.mass_kg, *link_com_m(lk, i == n - 1)] for i, lk in enumerate(links)], dtype=float).reshape(n, 4)
    out.flags.writeable = False
    return out


def _link_xml(name: str, link: DHLink, is_tip: bool) -> str:
    seg = np.array([link.a_m, 0.0, link.d_m])  # the next joint, in this link's frame
    length = float(np.linalg.norm(seg))
    com = link_com_m(link, is_tip)
    inertia = max(link.mass_kg * (length**2 / 12.0 + LINK_RADIUS_M**2 / 4.0), MIN_INERTIA_KG_M2)
    parts = [
        f'  <link name="{name}">',
        "    <inertial>",
        f'      <origin xyz="{com[0]:.9g} {com[1]:.9g} {com[2]:.9g}" rpy="0 0 0"/>',
        f'      <mass value="{link.mass_kg:.9g}"/>',
        f'      <inertia ixx="{inertia:.9g}" ixy="0" ixz="0" iyy="{inertia:.9g}" iyz="0" izz="{inertia:.9g}"/>',
        "    </inertial>",
    ]
    if length > 1e-9:
        # a cylinder from the joint to the next joint (visual only)
        direction = seg / length
        from scipy.spatial.transform import Rotation

        rot, _ = Rotation.align_vectors([direction], [[0.0, 0.0, 1.0]])
        T = np.eye(4)
        T[:3, :3] = rot.as_matrix()
        T[:3, 3] = seg / 2.0
        parts += [
            "    <visual>",
            f"      {_origin(T)}",
            f'      <geometry><cylinder radius="{LINK_RADIUS_M / 2:.6g}" length="{length:.9g}"/></geometry>',
            "    </visual>",
        ]
    else:
        parts += [
            "    <visual>",
            '      <origin xyz="0 0 0" rpy="0 0 0"/>',
            f'      <geometry><sphere radius="{LINK_RADIUS_M:.6g}"/></geometry>',
            "    </visual>",
        ]
    parts.append("  </link>")
    return "\n".join(parts)


def mtm_urdf_cached(links: tuple[DHLink, ...] = MTM_DH, joint_damping_nms_per_rad: float = 0.002) -> str:
    """:func:`mtm_urdf`, kept in the on-disk cache (``pcle_cli.sim.disk_cache``) by its inputs: the same text."""
    from pcle_cli.sim.disk_cache import cache_key, cached_text

    key = cache_key(version="mtm-urdf-1", links=[repr(link) for link in links], damping=repr(float(joint_damping_nms_per_rad)))
    return cached_text("mtm_urdf", key, lambda: mtm_urdf(links, joint_damping_nms_per_rad))


def mtm_urdf(links: tuple[DHLink, ...] = MTM_DH, joint_damping_nms_per_rad: float = 0.002) -> str:
    """The URDF text of the MTM built from ``links`` (standard DH)."""
    out = ['<?xml version="1.0"?>', '<robot name="pcle_virtual_mtm">']
    out.append('  <link name="mtm_base">\n    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>\n  </link>')
    parent = "mtm_base"
    prev: DHLink | None = None
    for i, link in enumerate(links):
        child = f"mtm_{link.name}"
        T = (np.eye(4) if prev is None else _const_part(prev)) @ _rz(link.offset_rad)
        out.append(_link_xml(child, link, is_tip=i == len(links) - 1))
        out.append(
            f'  <joint name="{link.name}" type="revolute">\n'
            f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
            f"    {_origin(T)}\n"
            '    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{link.q_min_rad:.9g}" upper="{link.q_max_rad:.9g}" effort="{link.effort_nm:.6g}" velocity="10"/>\n'
            f'    <dynamics damping="{joint_damping_nms_per_rad:.6g}" friction="0"/>\n'
            "  </joint>"
        )
        parent = child
        prev = link
    out.append("</robot>")
    return "\n".join(out) + "\n"


def _dh_chain(links: tuple[DHLink, ...]) -> tuple[np.ndarray, tuple[np.ndarray | None, ...]]:
    """The joint offsets (n,) and the constant parts ``Tz(d) Tx(a) Rx(alpha)`` of ``links``.

    A constant part that equals the identity is ``None``: multiplying by it is skipped.
    Cached per table object (hashing the table on every call would cost more than the cache saves).
    """
    cached = _DH_CHAINS.get(id(links))
    if cached is None or cached[0] is not links:
        offsets = np.array([link.offset_rad for link in links], dtype=float)
        consts = tuple(None if np.array_equal(C, _I4) else C for C in map(_const_part, links))
        cached = _DH_CHAINS[id(links)] = (links, offsets, consts)
    return cached[1], cached[2]


def _rz_template(n: int) -> np.ndarray:
    """``n`` stacked 4x4 ``Rz`` with the rotation block still zero (read-only; copy it)."""
    out = _RZ_TEMPLATES.get(n)
    if out is None:
        out = np.zeros((n, 4, 4))
        out[:, 2, 2] = out[:, 3, 3] = 1.0
        out.flags.writeable = False
        _RZ_TEMPLATES[n] = out
    return out


_I4 = np.eye(4)
_RZ_TEMPLATES: dict[int, np.ndarray] = {}
_DH_CHAINS: dict[int, tuple[tuple[DHLink, ...], np.ndarray, tuple[np.ndarray | None, ...]]] = {}


def dh_forward_kinematics(q: np.ndarray, links: tuple[DHLink, ...] = MTM_DH) -> np.ndarray:
    """The 4x4 pose of the last DH frame (the handle) in the MTM base.

    ``prod_i Rz(q_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, evaluated left to right
    with the same matrix products as the literal ``M = I; M = M @ Rz @ C`` loop, so the
    result is bit-identical to it; only the work around the products is cut: the constant
    parts are cached, the ``Rz`` of all joints are filled at once, and the products by an
    identity (the leading ``I``, a constant part without offsets) are replaced by
    ``+ 0.0`` (exactly what BLAS returns for ``X @ I``: ``X`` with ``-0.0`` turned into
    ``+0.0``).
    """
    offsets, consts = _dh_chain(links)
    qv = np.asarray(q, dtype=float).ravel()
    if qv.shape != offsets.shape:
        raise ValueError(f"dh_forward_kinematics: expected {offsets.size} joint values, got {qv.size}")
    theta = qv + offsets
    c, s = np.cos(theta), np.sin(theta)
    rz = _rz_template(qv.size).copy()
    rz[:, 0, 0] = c
    rz[:, 0, 1] = -s
    rz[:, 1, 0] = s
    rz[:, 1, 1] = c
    M: np.ndarray | None = None
    for Rz, C in zip(rz, consts):
        M = Rz + 0.0 if M is None else M.dot(Rz)
        M = M + 0.0 if C is None else M.dot(C)
    return _I4.copy() if M is None else M
