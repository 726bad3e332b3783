"""The eye phantom: a spherical shell with an opening at the top, in PyBullet and analytically.

Frames: the eye frame is the robot base frame translated to the eye centre, which sits at
:data:`EYE_CENTER_M` plus the patient-motion offset (translation only). The retina
(:class:`~pcle_cli.sim.tissue.RetinaSurface`) is the inner bottom of the shell; its
posterior pole lies right under the robot's home tip position.

The PyBullet body (a generated triangle mesh: outer sphere, inner sphere and the rim of a
cylindrical opening) is for looks and coarse collision only. Clearance comes from the
analytic surface (:meth:`EyePhantom.clearance_m`), never from PyBullet contacts.
"""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path

import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike, NDArray

from pcle_cli.profile import EyeConfig
from pcle_cli.sim.tissue import RetinaSurface
from pcle_cli.sim.tissue_kernels import signed_ray_base

Vec = NDArray[np.float64]

#: Eye centre in the robot base frame with no patient motion (metres). The robot's home pose
#: (:func:`pcle_cli.sim.world.home_q`) puts the lens straight above the posterior pole
#: ``EYE_CENTER_M + (0, 0, height(0, 0))`` at the task's start clearance.
EYE_CENTER_M: Vec = np.zeros(3)
EYE_CENTER_M.setflags(write=False)


def inner_radius_m(cfg: EyeConfig) -> float:
    """Inner radius of the shell: half the outer diameter less the wall."""
    return 0.5e-3 * cfg.outer_diameter_mm - 1e-3 * cfg.wall_mm


def shell_mesh(cfg: EyeConfig, n_lat: int = 40, n_lon: int = 64) -> tuple[Vec, NDArray[np.int64]]:
    """Vertices (m, eye frame) and outward-facing triangles of the phantom shell.

    The opening is the cut of a vertical cylinder of ``opening_mm`` diameter through the
    top of the shell; a band of triangles closes the wall around it.
    """
    r_out = 0.5e-3 * cfg.outer_diameter_mm
    r_in = inner_radius_m(cfg)
    a = 0.5e-3 * cfg.opening_mm
    if not 0.0 < r_in < r_out or a >= r_in:
        raise ValueError("eye: need 0 < inner radius < outer radius and an opening narrower than the inner sphere")
    lon = np.linspace(0.0, 2.0 * math.pi, n_lon, endpoint=False)
    verts: list[Vec] = []
    rings: list[list[int]] = []
    poles: list[int] = []
    for r in (r_out, r_in):
        poles.append(sum(len(v) for v in verts))
        verts.append(np.array([[0.0, 0.0, -r]]))
        theta_top = math.pi - math.asin(a / r)  # polar angle from the bottom pole
        ring_ids = []
        for th in np.linspace(0.0, theta_top, n_lat + 1)[1:]:
            start = sum(len(v) for v in verts)
            rho, z = r * math.sin(th), -r * math.cos(th)
            verts.append(np.column_stack([rho * np.cos(lon), rho * np.sin(lon), np.full(n_lon, z)]))
            ring_ids.append(start)
        rings.append(ring_ids)
    V = np.vstack(verts)
    faces: list[tuple[int, int, int]] = []
    kind: list[float] = []  # +1 outer sphere, -1 inner sphere, 0 rim band
    for shell, sign in ((0, 1.0), (1, -1.0)):
        pole, ring_ids = poles[shell], rings[shell]
        for j in range(n_lon):
            faces.append((pole, ring_ids[0] + j, ring_ids[0] + (j + 1) % n_lon))
        for i in range(len(ring_ids) - 1):
            a0, a1 = ring_ids[i], ring_ids[i + 1]
            for j in range(n_lon):
                k = (j + 1) % n_lon
                faces += [(a0 + j, a0 + k, a1 + k), (a0 + j, a1 + k, a1 + j)]
        kind += [sign] * (len(faces) - len(kind))
    top_out, top_in = rings[0][-1], rings[1][-1]
    for j in range(n_lon):
        k = (j + 1) % n_lon
        faces += [(top_out + j, top_out + k, top_in + k), (top_out + j, top_in + k, top_in + j)]
    kind += [0.0] * (len(faces) - len(kind))
    F = np.asarray(faces, dtype=np.int64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    centroid = V[F].mean(axis=1)
    k_arr = np.asarray(kind)[:, None]
    rim_dir = -centroid * np.array([1.0, 1.0, 0.0])  # the rim band faces the opening's axis
    want = np.where(k_arr == 0.0, rim_dir, k_arr * centroid)  # outer faces out, inner faces the centre
    flip = np.einsum("ij,ij->i", n, want) < 0.0
    F[flip] = F[flip][:, ::-1]
    return V, F


def obj_text(vertices: Vec, faces: NDArray[np.int64]) -> str:
    """A triangle mesh as Wavefront OBJ text (1-based indices)."""
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


@functools.lru_cache(maxsize=8)
def _shell_obj(cfg: EyeConfig) -> str:
    """The shell's OBJ text, made once per phantom geometry in a process (a study's jobs share it:
    about 40 ms of mesh and text a trial)."""
    return obj_text(*shell_mesh(cfg))


class EyePhantom:
    """The phantom body in a PyBullet client and the moved analytic retina.

    Parameters
    ----------
    client
        PyBullet physics client id.
    cfg
        Phantom dimensions.
    surface
        The retina in the eye frame.
    """

    def __init__(self, client: int, cfg: EyeConfig, surface: RetinaSurface) -> None:
        self.client = client
        self.cfg = cfg
        self.surface = surface
        self.offset_m: Vec = np.zeros(3)
        #: The eye centre now (base frame), kept with the offset for the clearance kernel.
        self._center: Vec = EYE_CENTER_M + self.offset_m
        self._offset_l: list[float] = self.offset_m.tolist()
        text = _shell_obj(cfg)
        with tempfile.TemporaryDirectory(prefix="pcle_eye_") as tmp:
            obj = Path(tmp) / "eye_shell.obj"
            obj.write_text(text, encoding="utf-8")
            col = pb.createCollisionShape(pb.GEOM_MESH, fileName=str(obj), flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
            vis = pb.createVisualShape(pb.GEOM_MESH, fileName=str(obj), rgbaColor=[0.95, 0.85, 0.8, 0.45], physicsClientId=client)
        self.body = pb.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
            basePosition=EYE_CENTER_M.tolist(), physicsClientId=client,
        )

    # ------------------------------------------------------------------ pose

    def center_m(self) -> Vec:
        """Current eye centre in the base frame."""
        return EYE_CENTER_M + self.offset_m

    def set_offset(self, offset_m: ArrayLike) -> None:
        """Translate the eye (body and analytic surface) by ``offset_m`` from :data:`EYE_CENTER_M`."""
        off = np.asarray(offset_m, dtype=float).reshape(3)
        if np.array_equal(off, self.offset_m):
            return
        self.offset_m = off.copy()
        self._center = EYE_CENTER_M + self.offset_m
        self._offset_l = self.offset_m.tolist()
        pb.resetBasePositionAndOrientation(self.body, self.center_m().tolist(), [0.0, 0.0, 0.0, 1.0], physicsClientId=self.client)

    def set_offset_xyz(self, x: float, y: float, z: float) -> None:
        """:meth:`set_offset` from three floats (the physics tick's path: an unchanged offset costs
        three comparisons)."""
        ox, oy, oz = self._offset_l
        if x == ox and y == oy and z == oz:  # np.array_equal's test, element by element
            return
        self.set_offset((x, y, z))

    def to_eye(self, point_base: ArrayLike) -> Vec:
        """A base-frame point in the eye frame."""
        return np.asarray(point_base, dtype=float).reshape(3) - self.center_m()

    def pole_m(self) -> Vec:
        """The posterior pole (retina point under the eye centre) in the base frame."""
        return self.center_m() + np.array([0.0, 0.0, float(self.surface.height(0.0, 0.0))])

    # ------------------------------------------------------------------ clearance

    def clearance_m(self, origin_base: ArrayLike, direction_base: ArrayLike) -> float:
        """Signed distance along the unit ``direction_base`` from ``origin_base`` to the retina.

        Positive in free space, negative when the origin lies inside the tissue (minus the
        distance back along the ray to the surface), ``inf`` when the ray misses. Compiled
        (:func:`~pcle_cli.sim.tissue_kernels.signed_ray_base`) for a ray that needs one bracket.
        """
        o, d = origin_base, direction_base
        if not (type(o) is np.ndarray and o.shape == (3,) and o.dtype == np.float64):
            o = np.asarray(o, dtype=float).reshape(3)
        if not (type(d) is np.ndarray and d.shape == (3,) and d.dtype == np.float64):
            d = np.asarray(d, dtype=float).reshape(3)
        surface = self.surface
        t = signed_ray_base(surface._modes, surface._params, o, self._center, d)
        if t == t:  # nan: the sampled path
            return t
        return surface.signed_ray_distance(o - self._center, d)

    def surface_point_under(self, origin_base: ArrayLike, direction_base: ArrayLike) -> Vec:
        """Base-frame retina point hit by the ray (``nan`` when it misses)."""
        d = np.asarray(direction_base, dtype=float).reshape(3)
        d = d / np.linalg.norm(d)
        t = self.clearance_m(origin_base, d)
        if not math.isfinite(t):
            return np.full(3, np.nan)
        return np.asarray(origin_base, dtype=float).reshape(3) + t * d

    def normal_at(self, point_base: ArrayLike) -> Vec:
        """Unit tissue normal (out of the tissue) under a base-frame point."""
        p = self.to_eye(point_base)
        return np.asarray(self.surface.normal(p[0], p[1]), dtype=float)
