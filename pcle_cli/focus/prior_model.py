"""The prior model of the retina (paper §II "Axial Direction - Prior Model", DESIGN §5.9).

A quadric ``z = a x² + b y² + c xy + d x + e y + f`` over the lateral base-frame
coordinates gives the axial (z) position of the *in-focus probe tip* at (x, y), all in
metres, frame ``sher_base``. It is fitted by least squares to in-focus probe positions
recorded during the registration scan, gives the tissue normal used by the hybrid law
inside the registration region (DESIGN §3), and is stored as YAML or JSON.
"""

from __future__ import annotations

import math

import json
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pcle_cli.atomic import write_text_atomic
from pcle_cli.errors import ModelError
from pcle_cli.focus.region import Region
from pcle_cli.profile.yaml_numbers import load_yaml

#: Coefficient names in the order of the design matrix columns.
COEFFICIENT_NAMES: tuple[str, ...] = ("a", "b", "c", "d", "e", "f")
FORM = "z = a*x^2 + b*y^2 + c*x*y + d*x + e*y + f"
FRAME = "sher_base"
FILE_KIND = "pcle-prior-model"
#: Above this condition number of the centred, scaled design matrix the layout is refused as near-degenerate.
MAX_CONDITION = 1e6
#: Relative singular-value tolerance for the rank test.
RANK_RTOL = 1e-9


def _design(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.column_stack([u * u, v * v, u * v, u, v, np.ones_like(u)])


class QuadricModel:
    """A fitted (or loaded) quadric prior model.

    Parameters
    ----------
    coefficients
        ``(a, b, c, d, e, f)`` in SI (a, b, c in 1/m; d, e dimensionless; f in m).
    region
        The registration polygon, if known.
    samples_m
        (K, 3) sample points the model was fitted to.
    rms_residual_m, condition_number
        Fit diagnostics (NaN when unknown).
    meta
        Provenance written with the model (registration time, seed, framework).
    """

    def __init__(
        self,
        coefficients: np.ndarray | tuple[float, ...],
        region: Region | None = None,
        samples_m: np.ndarray | None = None,
        rms_residual_m: float = float("nan"),
        condition_number: float = float("nan"),
        meta: dict[str, Any] | None = None,
    ) -> None:
        c = np.asarray(coefficients, dtype=np.float64)
        if c.shape != (6,) or not np.all(np.isfinite(c)):
            raise ModelError(f"prior model: need 6 finite coefficients (a, b, c, d, e, f), got {c.tolist()}")
        c.flags.writeable = False  # read-only: the float copy below stays theirs
        self.coefficients = c
        #: The coefficients as Python floats, for the evaluations at one point (every control tick).
        self._coef_l: tuple[float, ...] = tuple(c.tolist())
        self.region = region
        self.samples_m = np.zeros((0, 3)) if samples_m is None else np.asarray(samples_m, dtype=np.float64).reshape(-1, 3)
        self.rms_residual_m = float(rms_residual_m)
        self.condition_number = float(condition_number)
        self.meta: dict[str, Any] = dict(meta or {})

    @property
    def registration_time_s(self) -> float | None:
        """Duration of the registration scan that produced the model, if recorded."""
        v = self.meta.get("registration_time_s")
        return None if v is None else float(v)

    # ------------------------------------------------------------------ fitting

    @classmethod
    def fit(cls, points_m: np.ndarray, region: Region | None = None) -> QuadricModel:
        """Least-squares fit to (N, 3) points (x, y, z) in metres.

        The design matrix is built on coordinates centred on the points' centroid and
        scaled by their RMS radius, so its condition number measures the layout, not
        the units. Raises :class:`ModelError` for fewer than 6 points, non-finite values,
        or a degenerate layout (points on a line, or on one conic such as two lines or
        a circle, where the 6 coefficients are not determined).
        """
        p = np.asarray(points_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ModelError(f"prior model: points must be an (N, 3) array of x, y, z in metres, got shape {p.shape}")
        n = len(p)
        if n < 6:
            raise ModelError(f"prior model: need at least 6 points to fit the 6 coefficients of {FORM}, got {n}")
        if not np.all(np.isfinite(p)):
            raise ModelError("prior model: points contain NaN or infinite values")
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        cx, cy = float(x.mean()), float(y.mean())
        scale = float(np.sqrt(np.mean((x - cx) ** 2 + (y - cy) ** 2)))
        if scale <= 1e-12:
            raise ModelError(f"prior model: all {n} points share one lateral position; spread the samples over the region")
        u, v = (x - cx) / scale, (y - cy) / scale
        design = _design(u, v)
        sv = np.linalg.svd(design, compute_uv=False)
        rank = int(np.sum(sv > sv[0] * RANK_RTOL))
        if rank < 6:
            lat = np.column_stack([u, v])
            lat_rank = np.linalg.matrix_rank(lat - lat.mean(axis=0), tol=1e-9)
            shape = "on one line" if lat_rank < 2 else "on one conic (two lines, a circle or an ellipse)"
            raise ModelError(
                f"prior model: degenerate layout, the {n} points lie {shape} (rank {rank} of 6); "
                "sample all sides of the region's perimeter"
            )
        cond = float(sv[0] / sv[-1])
        if cond > MAX_CONDITION:
            raise ModelError(
                f"prior model: near-degenerate layout (condition number {cond:.3g} > {MAX_CONDITION:.0e}); "
                "sample all sides of the region's perimeter"
            )
        z0 = float(z.mean())
        sol, *_ = np.linalg.lstsq(design, z - z0, rcond=None)
        A, B, C, D, E, F = (float(s) for s in sol)
        s2 = scale * scale
        coeffs = np.array(
            [
                A / s2,
                B / s2,
                C / s2,
                -2 * A * cx / s2 - C * cy / s2 + D / scale,
                -2 * B * cy / s2 - C * cx / s2 + E / scale,
                (A * cx * cx + B * cy * cy + C * cx * cy) / s2 - (D * cx + E * cy) / scale + F + z0,
            ]
        )
        model = cls(coeffs, region=region, samples_m=p, condition_number=cond)
        model.rms_residual_m = float(np.sqrt(np.mean((model(x, y) - z) ** 2)))
        return model

    # ------------------------------------------------------------------ evaluation

    def __call__(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray | float:
        """In-focus axial position z = M(x, y), vectorised (scalars in, float out).

        Two Python floats take the float path: the same operations in the same order, so the
        same value (``tests/test_prior_model.py``).
        """
        if type(x_m) is float and type(y_m) is float:
            a, b, c, d, e, f = self._coef_l
            return a * x_m * x_m + b * y_m * y_m + c * x_m * y_m + d * x_m + e * y_m + f
        a, b, c, d, e, f = self.coefficients
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        z = a * x * x + b * y * y + c * x * y + d * x + e * y + f
        return float(z) if np.ndim(z) == 0 else z

    def gradient(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(∂M/∂x, ∂M/∂y), vectorised (two Python floats in: two floats out, the same values)."""
        if type(x_m) is float and type(y_m) is float:
            return self._gradient_floats(x_m, y_m)
        a, b, c, d, e, _ = self.coefficients
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        return 2 * a * x + c * y + d, 2 * b * y + c * x + e

    def normal(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Unit normal of the surface z - M(x, y) = 0 on its +z side (towards the probe).

        Shape ``(..., 3)`` of the broadcast inputs; ``(3,)`` for scalars (two Python floats: on
        floats, the same operations in the same order).
        """
        if type(x_m) is float and type(y_m) is float:
            gxf, gyf = self._gradient_floats(x_m, y_m)
            norm = math.sqrt(gxf * gxf + gyf * gyf + 1.0)
            return np.array([-gxf / norm, -gyf / norm, 1.0 / norm])
        gx, gy = self.gradient(x_m, y_m)
        gx, gy = np.broadcast_arrays(gx, gy)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def height_above_m(self, p_m: np.ndarray) -> float:
        """Signed distance of the tip ``p_m`` (3,) above the model surface along its normal.

        First order: ``(z - M(x, y)) / sqrt(1 + |∇M|²)``; positive = farther from the
        tissue than the in-focus position. ``-height_above_m`` is Algorithm 2's
        ``M(K_c X) - K_a X``.
        """
        x, y, z = np.asarray(p_m, dtype=np.float64).reshape(3).tolist()
        gx, gy = self._gradient_floats(x, y)
        return (z - self(x, y)) / math.sqrt(1.0 + gx * gx + gy * gy)

    def _gradient_floats(self, x: float, y: float) -> tuple[float, float]:
        """:meth:`gradient` at one point on Python floats: the same operations in the same order.

        NumPy's float64 scalars and 0-d arrays round each product and sum as a Python float
        does (IEEE double, one operation at a time), so the values are the same bits as the
        array path's (``tests/test_prior_model.py``), at a tenth of the cost.
        """
        a, b, c, d, e, _ = self._coef_l
        return 2 * a * x + c * y + d, 2 * b * y + c * x + e

    # ------------------------------------------------------------------ storage

    def to_dict(self) -> dict[str, Any]:
        """The file content as a plain mapping."""
        return {
            "kind": FILE_KIND,
            "version": 1,
            "frame": FRAME,
            "units": "m",
            "form": FORM,
            "coefficients": {k: float(v) for k, v in zip(COEFFICIENT_NAMES, self.coefficients)},
            "region": None if self.region is None else self.region.to_list(),
            "samples": self.samples_m.tolist(),
            "rms_residual_m": None if np.isnan(self.rms_residual_m) else self.rms_residual_m,
            "condition_number": None if np.isnan(self.condition_number) else self.condition_number,
            "meta": dict(self.meta),
        }

    def save(self, path: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
        """Write the model to ``path`` (.yaml/.yml or .json) atomically; return the path.

        ``extra`` is merged into the model's ``meta`` (provenance) before writing.
        """
        out = Path(path)
        suffix = out.suffix.lower()
        if extra:
            self.meta.update(extra)
        data = self.to_dict()
        if suffix in (".yaml", ".yml"):
            text = "# pcle prior model (paper §II): in-focus probe-tip height over the lateral base-frame position\n"
            text += yaml.safe_dump(data, sort_keys=False)
        elif suffix == ".json":
            text = json.dumps(data, indent=2) + "\n"
        else:
            raise ModelError(f"prior model {out}: unknown file type {suffix!r}; use .yaml, .yml or .json")
        parent = out.parent if str(out.parent) else Path(".")
        if not parent.is_dir():
            raise ModelError(f"prior model {out}: folder {parent} does not exist")
        try:
            write_text_atomic(out, text)
        except OSError as exc:
            raise ModelError(f"prior model {out}: cannot write ({exc.strerror})") from None
        return out

    @classmethod
    def from_dict(cls, data: Any, source: str = "prior model") -> QuadricModel:
        """Validate a mapping (as written by :meth:`to_dict`) into a model."""
        if not isinstance(data, dict):
            raise ModelError(f"{source}: top level must be a mapping, got {type(data).__name__}")
        try:
            doc = _ModelFile.model_validate(data)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"]) or "(top level)"
            msg = str(err["msg"]).replace("Input should be", "must be")
            raise ModelError(f"{source}: {where}: {msg}") from None
        region = None
        if doc.region is not None:
            try:
                region = Region(np.asarray(doc.region, dtype=np.float64))
            except ModelError as exc:
                raise ModelError(f"{source}: {exc}") from None
        c = doc.coefficients
        return cls(
            (c.a, c.b, c.c, c.d, c.e, c.f),
            region=region,
            samples_m=np.asarray(doc.samples, dtype=np.float64).reshape(-1, 3),
            rms_residual_m=float("nan") if doc.rms_residual_m is None else doc.rms_residual_m,
            condition_number=float("nan") if doc.condition_number is None else doc.condition_number,
            meta=dict(doc.meta or {}),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> QuadricModel:
        """Read a model file written by :meth:`save`; malformed files raise :class:`ModelError`."""
        p = Path(path)
        if not p.is_file():
            raise ModelError(f"prior model {p} not found; make one with `pcle register --out {p}`")
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelError(f"prior model {p}: cannot read ({exc})") from None
        try:
            data = json.loads(text) if p.suffix.lower() == ".json" else load_yaml(text)
        except json.JSONDecodeError as exc:
            raise ModelError(f"prior model {p}: malformed JSON at line {exc.lineno}") from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise ModelError(f"prior model {p}: malformed YAML{where}") from None
        return cls.from_dict(data, source=f"prior model {p}")

    def __repr__(self) -> str:
        coeffs = ", ".join(f"{k}={v:.6g}" for k, v in zip(COEFFICIENT_NAMES, self.coefficients))
        return f"QuadricModel({coeffs}, rms={self.rms_residual_m * 1e6:.2f} um)"


class _Coefficients(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    a: float
    b: float
    c: float
    d: float
    e: float
    f: float


class _ModelFile(BaseModel):
    """Schema of a prior-model file."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    kind: Literal["pcle-prior-model"]
    version: Literal[1]
    frame: Literal["sher_base"]
    units: Literal["m"]
    form: Literal["z = a*x^2 + b*y^2 + c*x*y + d*x + e*y + f"] = FORM
    coefficients: _Coefficients
    region: list[tuple[float, float]] | None = None
    samples: list[tuple[float, float, float]] = []
    rms_residual_m: float | None = Field(default=None, ge=0)
    condition_number: float | None = Field(default=None, ge=1)
    meta: dict[str, Any] | None = None
