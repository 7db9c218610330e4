"""Parametric object surfaces: points s(γ), inward normals m(γ), derivatives, implicit functions.

The object is fixed at the world origin with its axes along the world axes (SPEC §1.1).  A surface
maps parameters γ ∈ R^a to a point s(γ) [m] with *inward* unit normal m(γ) (paper §II, the
``s_c(γ_c)`` and ``m̂_c(γ_c)`` of eqs. 1-3):

* ``ellipse`` (a = 1, planar, z = 0): s(γ) = (a cos γ, b sin γ, 0), γ periodic, wrapped into
  [0, 2π) (the paper's Example 1 region, Table II).
* ``ellipsoid`` (a = 2), semi-axes (a, b, c), γ = (η, ω) with latitude η ∈ [−π/2, π/2] and
  longitude ω periodic in [0, 2π)::

      e(η, ω) = (a cos η cos ω,  b cos η sin ω,  c sin η).

  The paper's Example 2 (Table III) writes it with (γ1, γ2) = (longitude, colatitude); here
  γ = (η, ω) = (π/2 − γ2, γ1).  ``sphere`` is an ellipsoid with a = b = c.
* ``superquadric`` with semi-axes (a, b, c) and exponents (ε1, ε2) ∈ (0, 2]², the surface
  F_in(p) = ((|x|/a)^{2/ε2} + (|y|/b)^{2/ε2})^{ε2/ε1} + (|z|/c)^{2/ε1} = 1 (ε1 shapes the
  latitude, along z; ε2 the cross-section in the xy-plane; (1, 1) is the ellipsoid).  ``cylinder``
  is a *rounded* cylinder: ε = (ε1, 1) with a small ε1 (default :data:`CYLINDER_EXPONENTS`) and
  semi-axes (radius, radius, half length).

Superquadric parametrisation (a deliberate departure from the textbook one).  The point of
parameter γ is the surface point on the ray from the centre through the ellipsoid point e(γ)::

      s(γ) = e(γ) / r(e(γ)),

with r the radial function below.  For ε = (1, 1), r(e) = 1 and s = e exactly: the ellipsoid.  The
textbook parametrisation (a C(η)^ε1 C(ω)^ε2, b C(η)^ε1 S(ω)^ε2, c S(η)^ε1) with signed powers
describes the same surface but is unusable by a gradient-based optimizer for small exponents: with
ε1 = 0.1 a rounded cylinder's whole side |z| < h/2 lies in |η| < 1e−3 and the inner half of each
cap within 1e−3 of the pole, with derivatives ∝ |cos|^{ε−1}, |sin|^{ε−1} unbounded there (in double
precision points within 2.5 % of the cap radius from its centre cannot even be told from the
centre); and its poles can only be moved to another axis when ε1 = ε2.  The radial
parametrisation has bounded derivatives wherever the surface is C² (all exponents ≤ 1, see below),
the ellipsoid's poles, and every chart for every superquadric.  Its γ differ from the textbook
(η, ω) when ε ≠ 1.

Inward normals come from the implicit gradient evaluated analytically in terms of γ: r is
homogeneous of degree 1, so ∇r(s(γ)) = ∇r(e(γ)) and m = −∇r/|∇r| at e(γ); ∂m/∂γ uses the Hessian
∇²r(e) ∂e/∂γ.  This equals the normalised cross product ∂s/∂η × ∂s/∂ω (the tests check both).

Implicit function and its scaling.  :meth:`Surface.implicit` returns F(p) = r(p) − 1, where r is
the *radial* function, positively homogeneous of degree 1 (r(λp) = λ r(p)) and equal to 1 on the
surface: r = F_in^{ε1/2} (ellipsoid: r = sqrt(Σ (x_i/a_i)²)).  Hence F(p) = |p| / |s*| − 1 where
s* is the surface point on the ray from the centre through p: F is dimensionless, the radial
distance to the surface relative to the radius in that direction (for a sphere, exactly the signed
distance over the radius).  Unlike F_in − 1 it stays well scaled for small exponents (F_in grows
like |p|^{2/ε1}) and |∇F| ~ 1/L.  The classical function is F_in − 1 = (1 + F)^{2/ε1} − 1 (same
zero set and sign).

Poles and charts.  At η = ±π/2 the longitude is undefined and ∂s/∂ω = 0 (the parametrisation, not
the surface, is singular).  ``pole_axis`` (0, 1, 2 = x, y, z; default 2) selects the chart whose
poles lie on that world axis: the direction parametrisation e(γ), written in canonical axes
(u0, u1, u2) with the pole along u2, is mapped to the world by the cyclic permutation
``world[(i + pole_axis + 1) % 3] = u_i`` (a rotation, so the normal stays inward), with the
semi-axes permuted alongside.  Every chart describes the same physical surface, whose implicit
function stays in the natural axes (for superquadrics with ε1 ≠ ε2 only the radial
parametrisation makes that possible).

Limitation of exponents > 1.  A superquadric is C² except where an exponent exceeds 1: there its
curvature is unbounded (sharp edges) on the curves x = 0 and y = 0 (ε2 > 1), on z = 0 (ε1 > 1) and
at the tips (0, 0, ±c) (ε1 ≥ 1 with ε2 ≠ 1), and for an exponent equal to 2 the normal itself
jumps.  There ∂m/∂γ (and ∇²F) ∝ |x/a|^{2/ε − 2} blows up; the base |x/a| (|y/b|, |z/c|) is clipped
at :data:`DERIVATIVE_EPS` so every value stays finite, but the derivatives there are huge and not
meaningful.  Points, normals and ∂s/∂γ are exact everywhere.  Exponents ≤ 1 (boxes, cylinders) have
no such set: only the chart's poles are singular.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from .errors import ShapeError
from .settings import DEFAULT_MODEL_SETTINGS, INPUT_RULES
from .specs import OBJECT_TYPES, ObjectSpec

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi

NATURAL_POLE_AXIS = 2
"""The polar axis of the canonical parametrisation (z)."""

DERIVATIVE_EPS = DEFAULT_MODEL_SETTINGS.derivative_eps
"""Clip of the bases |x/a|, |y/b|, |z/c| in second derivatives with a negative exponent (ε > 1)."""

_Q_TINY = DEFAULT_MODEL_SETTINGS.q_tiny

CYLINDER_EXPONENTS = (INPUT_RULES.cylinder_rounding, 1.0)
"""(ε1, ε2) of a rounded cylinder whose exponents are not given (or given as (1, 1))."""

_WEIGHT_GRID = DEFAULT_MODEL_SETTINGS.weight_grid


class SurfacePoint(NamedTuple):
    """One surface point and its first derivatives (shapes for one γ; batched: leading ``...``).

    s: shape (3,) [m], the point s(γ).
    ds: shape (3, a) [m/rad], ∂s/∂γ (column k is ∂s/∂γ_k).
    m: shape (3,), the inward unit normal m(γ).
    dm: shape (3, a) [1/rad], ∂m/∂γ.
    """

    s: np.ndarray
    ds: np.ndarray
    m: np.ndarray
    dm: np.ndarray


class Surface(ABC):
    """A parametric surface (or, when ``planar``, a curve in the xy-plane) around the origin.

    Attributes:
        dim: a, the number of surface parameters (1 planar, 2 spatial).
        planar: the object is a curve in the world xy-plane (z = 0).
        size: L [m], the largest semi-axis (the length unit of SPEC §1.5).
        pole_axis: world axis (0, 1, 2) of this chart's poles; ``None`` for a curve.
        pole_axes: the charts :func:`make_surface` accepts for this object (empty for a curve).
        gamma_lower, gamma_upper: shape (a,), natural bounds of γ (±inf for periodic parameters).
        periodic: shape (a,) bool, the parameter is an angle of period 2π.
    """

    dim: int
    planar: bool
    size: float
    pole_axis: int | None
    pole_axes: tuple[int, ...]
    gamma_lower: np.ndarray
    gamma_upper: np.ndarray
    periodic: np.ndarray

    # -- parametric side -------------------------------------------------------------------

    def evaluate(self, gamma) -> SurfacePoint:
        """s, ∂s/∂γ, m, ∂m/∂γ at one γ, shape (a,) [rad].  Fast path: no shape checks."""
        return _surface_point(np.array(self._values(gamma)), self.dim)

    def evaluate_each(self, gammas) -> SurfacePoint:
        """:meth:`evaluate` at a few points, stacked: gammas (k, a) -> fields (k, 3), (k, 3, a).

        The same numbers as k calls of :meth:`evaluate`, cheaper for small k (the NLP's contacts)
        than both those calls and the array code of :meth:`evaluate_many`.
        """
        return _surface_point(np.array([self._values(g) for g in np.asarray(gammas).tolist()]),
                              self.dim)

    @abstractmethod
    def _values(self, gamma) -> tuple[float, ...]:
        """The fields of :meth:`evaluate` as floats, each field flattened, concatenated:
        s (3), ∂s/∂γ (3 a, row-major), m (3), ∂m/∂γ (3 a)."""

    @abstractmethod
    def evaluate_many(self, gammas) -> SurfacePoint:
        """Batched :meth:`evaluate`: gammas (..., a) -> fields shaped (..., 3), (..., 3, a)."""

    def points(self, gammas) -> np.ndarray:
        """s(γ): gammas shape (..., a) [rad] -> shape (..., 3) [m]."""
        return self.evaluate_many(gammas).s

    def normals(self, gammas) -> np.ndarray:
        """Inward unit normals m(γ): gammas shape (..., a) -> shape (..., 3)."""
        return self.evaluate_many(gammas).m

    @abstractmethod
    def gamma_from_point(self, p) -> np.ndarray:
        """γ of a point: p shape (..., 3) [m] -> shape (..., a), canonical (as :meth:`wrap`).

        Exact inverse of :meth:`points` on the surface (up to the arbitrary longitude at a pole,
        returned as 0); for any other point, the γ of the surface point on the ray from the centre
        through p (radial projection).  The origin maps to γ = 0.
        """

    # -- implicit side ---------------------------------------------------------------------

    @abstractmethod
    def radial(self, p) -> np.ndarray:
        """r(p): p shape (..., 3) [m] -> shape (...), homogeneous of degree 1, 1 on the surface."""

    @abstractmethod
    def implicit_grad(self, p) -> np.ndarray:
        """∇F(p) [1/m]: p shape (..., 3) [m] -> shape (..., 3), outward; 0 at the origin."""

    @abstractmethod
    def implicit_hessian(self, p) -> np.ndarray:
        """∇²F(p) [1/m²]: p shape (..., 3) [m] -> shape (..., 3, 3); 0 at the origin."""

    def implicit(self, p) -> np.ndarray:
        """F(p) = r(p) − 1: p shape (..., 3) [m] -> shape (...); < 0 inside, 0 on, > 0 outside.

        Dimensionless: |p| / |s*| − 1 with s* the surface point on the ray through p (see the
        module docstring for the relation to the classical inside-outside function).
        """
        return self.radial(p) - 1.0

    def radial_projection(self, p) -> np.ndarray:
        """The surface point on the ray from the centre through p: shape (..., 3) -> (..., 3) [m].

        The origin is returned unchanged.
        """
        p = np.asarray(p, dtype=float)
        r = self.radial(p)
        r = np.where(r > 0.0, r, 1.0)
        return p / r[..., None]

    # -- parameter domain ------------------------------------------------------------------

    def wrap(self, gamma, lower=None) -> np.ndarray:
        """Canonical representative of γ: shape (..., a) -> shape (..., a), same points.

        Periodic parameters go into [lo, lo + 2π) with lo = ``lower`` (shape (a,), default 0;
        entries of non-periodic parameters are ignored).  For surfaces, a latitude beyond a pole is
        reflected through it (s(π − η, ω + π) = s(η, ω)) into [−π/2, π/2], and at a pole exactly the
        longitude, which is arbitrary there, is set to lo.
        """
        g = np.array(gamma, dtype=float)  # a copy
        lo = np.zeros(self.dim) if lower is None else np.asarray(lower, dtype=float)
        if self.dim == 1:
            g[..., 0] = _wrap_angle(g[..., 0], lo[0])
            return g
        eta = g[..., 0]
        eta = np.where(np.abs(eta) <= HALF_PI, eta, np.mod(eta + math.pi, TWO_PI) - math.pi)
        flip = np.abs(eta) > HALF_PI
        eta = np.where(flip, np.copysign(math.pi, eta) - eta, eta)
        omega = g[..., 1] + np.where(flip, math.pi, 0.0)
        omega = _wrap_angle(omega, lo[1])
        omega = np.where(np.abs(eta) == HALF_PI, lo[1], omega)
        g[..., 0] = eta
        g[..., 1] = omega
        return g

    def sample_gammas(self, rng: np.random.Generator, n: int,
                      rounds: int = DEFAULT_MODEL_SETTINGS.sample_rounds) -> np.ndarray:
        """n parameter values whose points are roughly uniform over the surface area (arc length).

        Rejection sampling of radially projected uniform directions û, weighted by the area
        element of the radial map, ρ² / (n̂·û) (planar: ρ / (n̂·û)), ρ = 1/r(û).  The weight bound
        is taken on a fixed grid of directions (with a margin), so the result is uniform up to that
        bound's accuracy.  A surface so elongated that ``rounds`` rejection rounds leave samples
        missing gets the rest by weighted resampling of random directions (approximately
        uniform, and always done).  Returns shape (n, a), canonical (as :meth:`wrap`).
        """
        if n <= 0:
            return np.empty((0, self.dim))
        if self._weight_max is None:
            self._weight_max = 1.25 * float(np.max(self._area_weight(self._direction_grid())))
        w_max = self._weight_max
        chosen: list[np.ndarray] = []
        have = 0
        for _ in range(rounds):
            if have >= n:
                break
            u = self._random_directions(rng, max(2 * (n - have), 64))
            w = self._area_weight(u)
            w_max = max(w_max, float(np.max(w)))
            keep = u[rng.random(len(u)) * w_max < w]
            chosen.append(keep)
            have += len(keep)
        if have < n:
            u = self._random_directions(rng, 20 * (n - have))
            w = np.nan_to_num(self._area_weight(u), nan=0.0, posinf=0.0, neginf=0.0)
            w = np.maximum(w, 0.0)
            p = w / w.sum() if w.sum() > 0.0 else None
            chosen.append(u[rng.choice(len(u), size=n - have, p=p)])
        u = np.concatenate(chosen)[:n]
        return self.gamma_from_point(self.radial_projection(u))

    # -- helpers ---------------------------------------------------------------------------

    _weight_max: float | None = None

    def _area_weight(self, u: np.ndarray) -> np.ndarray:
        """Area (length) per unit solid angle (angle) of the radial map at unit directions u."""
        p = self.radial_projection(u)
        rho = np.linalg.norm(p, axis=-1)
        grad = self.implicit_grad(p)
        cos = np.einsum("...i,...i->...", grad, u) / np.linalg.norm(grad, axis=-1)
        return rho ** (1 if self.planar else 2) / cos

    def _random_directions(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.planar:
            t = rng.uniform(0.0, TWO_PI, n)
            return np.stack([np.cos(t), np.sin(t), np.zeros(n)], axis=-1)
        v = rng.standard_normal((n, 3))
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def _direction_grid(self) -> np.ndarray:
        k = np.arange(_WEIGHT_GRID) + 0.5
        if self.planar:
            t = TWO_PI * k / _WEIGHT_GRID
            return np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=-1)
        z = 1.0 - 2.0 * k / _WEIGHT_GRID  # Fibonacci sphere
        phi = math.pi * (3.0 - math.sqrt(5.0)) * k
        rxy = np.sqrt(1.0 - z * z)
        return np.stack([rxy * np.cos(phi), rxy * np.sin(phi), z], axis=-1)


def _surface_point(v: np.ndarray, a: int) -> SurfacePoint:
    """Split rows laid out as :meth:`Surface._values`, shape (..., 6 + 6 a), into the fields."""
    lead = v.shape[:-1]
    k = 3 + 3 * a
    return SurfacePoint(v[..., :3], v[..., 3:k].reshape(lead + (3, a)), v[..., k:k + 3],
                        v[..., k + 3:].reshape(lead + (3, a)))


def _wrap_angle(x, lo: float):
    """x into [lo, lo + 2π); values already there are returned bit for bit (no mod round-off)."""
    x = np.asarray(x, dtype=float)
    y = lo + np.mod(x - lo, TWO_PI)
    y = np.where(y >= lo + TWO_PI, lo, y)  # mod of a tiny negative rounds to 2π
    return np.where((x >= lo) & (x < lo + TWO_PI), x, y)


# ---------------------------------------------------------------------------------------------
# Ellipse (planar)


class Ellipse(Surface):
    """Planar ellipse s(γ) = (a cos γ, b sin γ, 0), γ periodic (paper Example 1, Table II).

    Inward normal m = −(b cos γ, a sin γ, 0) / sqrt(b² cos² γ + a² sin² γ) = ẑ × ∂s/∂γ / |∂s/∂γ|.
    The implicit function ignores z (it is that of the elliptic cylinder through the curve):
    F = sqrt((x/a)² + (y/b)²) − 1.
    """

    dim = 1
    planar = True
    pole_axis = None
    pole_axes = ()

    def __init__(self, a: float, b: float):
        self.a, self.b = float(a), float(b)
        self.semi_axes = np.array([self.a, self.b])
        self.size = max(self.a, self.b)
        self.gamma_lower = np.array([-np.inf])
        self.gamma_upper = np.array([np.inf])
        self.periodic = np.array([True])

    def __repr__(self) -> str:
        return f"Ellipse(a={self.a!r}, b={self.b!r})"

    def _values(self, gamma) -> tuple[float, ...]:
        a, b = self.a, self.b
        c = math.cos(gamma[0])
        s = math.sin(gamma[0])
        vx, vy = b * c, a * s  # outward normal direction, unnormalised
        dvx, dvy = -b * s, a * c
        nrm = math.sqrt(vx * vx + vy * vy)
        nx, ny = vx / nrm, vy / nrm
        proj = nx * dvx + ny * dvy
        return (a * c, b * s, 0.0,
                -a * s, b * c, 0.0,
                -nx, -ny, 0.0,
                -(dvx - nx * proj) / nrm, -(dvy - ny * proj) / nrm, 0.0)

    def evaluate_many(self, gammas) -> SurfacePoint:
        t = np.asarray(gammas, dtype=float)[..., 0]
        a, b = self.a, self.b
        c, s = np.cos(t), np.sin(t)
        zero = np.zeros_like(t)
        v = np.stack([b * c, a * s, zero], axis=-1)
        dv = np.stack([-b * s, a * c, zero], axis=-1)
        nrm = np.linalg.norm(v, axis=-1, keepdims=True)
        n = v / nrm
        dn = (dv - n * np.sum(n * dv, axis=-1, keepdims=True)) / nrm
        return SurfacePoint(
            np.stack([a * c, b * s, zero], axis=-1),
            np.stack([-a * s, b * c, zero], axis=-1)[..., None],
            -n,
            -dn[..., None],
        )

    def radial(self, p) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        return np.hypot(p[..., 0] / self.a, p[..., 1] / self.b)

    def implicit_grad(self, p) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        x, y = p[..., 0] / self.a, p[..., 1] / self.b
        r = np.hypot(x, y)
        r = np.where(r > 0.0, r, np.inf)  # gradient 0 at the origin (undefined there)
        return np.stack([x / (r * self.a), y / (r * self.b), np.zeros_like(r)], axis=-1)

    def implicit_hessian(self, p) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        r = self.radial(p)
        grad = self.implicit_grad(p)
        inv_r = np.where(r > 0.0, 1.0 / np.where(r > 0.0, r, 1.0), 0.0)
        diag = np.diag([1.0 / self.a**2, 1.0 / self.b**2, 0.0])
        return (diag - grad[..., :, None] * grad[..., None, :]) * inv_r[..., None, None]

    def gamma_from_point(self, p) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        t = np.arctan2(p[..., 1] / self.b, p[..., 0] / self.a)
        return _wrap_angle(t, 0.0)[..., None]


# ---------------------------------------------------------------------------------------------
# Superquadric (ellipsoid, sphere, rounded cylinder)


class Superquadric(Surface):
    """Superquadric with semi-axes (a, b, c) [m] and exponents (ε1, ε2) in (0, 2], γ = (η, ω).

    s(γ) = e(γ) / r(e(γ)) with e the ellipsoid point of the same semi-axes in the chart
    ``pole_axis``: see the module docstring for the parametrisation, the implicit function, the
    charts and the singular set of exponents > 1.  Construct through :func:`make_surface`, which
    validates; the constructor trusts its arguments.
    """

    dim = 2
    planar = False
    pole_axes = (0, 1, 2)

    def __init__(self, semi_axes, exponents=(1.0, 1.0), pole_axis: int = NATURAL_POLE_AXIS):
        self.semi_axes = np.array(semi_axes, dtype=float)
        self.exponents = (float(exponents[0]), float(exponents[1]))
        self.size = float(np.max(self.semi_axes))
        self.pole_axis = int(pole_axis)
        k = self.pole_axis
        # world axis j carries canonical axis _idx[j]; canonical axis i is world axis _inv[i]
        self._idx = tuple((j - k - 1) % 3 for j in range(3))
        self._inv = tuple((i + k + 1) % 3 for i in range(3))
        self._A = tuple(float(self.semi_axes[i]) for i in self._inv)  # canonical semi-axes
        self._axes = tuple(float(v) for v in self.semi_axes)
        e1, e2 = self.exponents
        self._p1, self._p2, self._k = 2.0 / e1, 2.0 / e2, e2 / e1
        self.gamma_lower = np.array([-HALF_PI, -np.inf])
        self.gamma_upper = np.array([HALF_PI, np.inf])
        self.periodic = np.array([False, True])

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(semi_axes={self.semi_axes.tolist()!r}, "
                f"exponents={self.exponents!r}, pole_axis={self.pole_axis})")

    # -- the radial function r and its derivatives -----------------------------------------

    def _local(self, x: float, y: float, z: float):
        """r, ∇r (3 floats) and ∇²r (xx, xy, xz, yy, yz, zz) at one point (scalar fast path).

        r = F^{1/p1}, F = Q^k + |Z|^{p1}, Q = |X|^{p2} + |Y|^{p2}, (X, Y, Z) = (x/a, y/b, z/c),
        p1 = 2/ε1, p2 = 2/ε2, k = ε2/ε1.  The point must not be the origin.
        """
        a, b, c = self._axes
        p1, p2, k = self._p1, self._p2, self._k
        X, Y, Z = x / a, y / b, z / c
        ax, ay, az = abs(X), abs(Y), abs(Z)
        u, v, w = ax ** p2, ay ** p2, az ** p1
        up = math.copysign(p2 * ax ** (p2 - 1.0), X) / a
        vp = math.copysign(p2 * ay ** (p2 - 1.0), Y) / b
        wp = math.copysign(p1 * az ** (p1 - 1.0), Z) / c
        upp = p2 * (p2 - 1.0) * max(ax, DERIVATIVE_EPS) ** (p2 - 2.0) / (a * a)
        vpp = p2 * (p2 - 1.0) * max(ay, DERIVATIVE_EPS) ** (p2 - 2.0) / (b * b)
        wpp = p1 * (p1 - 1.0) * max(az, DERIVATIVE_EPS) ** (p1 - 2.0) / (c * c)
        Q = u + v
        Qk = Q ** k
        if Q > _Q_TINY:
            Qk1 = Qk / Q
            Qk2 = Qk1 / Q
        else:  # on the z axis: Q^(k−1) u' and Q^(k−2) u'² → 0 (ε1 < 1)
            Qk1 = Qk2 = 0.0
        F = Qk + w
        Fx, Fy, Fz = k * Qk1 * up, k * Qk1 * vp, wp
        kk = k * (k - 1.0) * Qk2
        Fxx = kk * up * up + k * Qk1 * upp
        Fxy = kk * up * vp
        Fyy = kk * vp * vp + k * Qk1 * vpp
        ip = 1.0 / p1
        r = F ** ip
        c1 = ip * r / F
        c2 = ip * (ip - 1.0) * r / (F * F)
        return (r, (c1 * Fx, c1 * Fy, c1 * Fz),
                (c2 * Fx * Fx + c1 * Fxx, c2 * Fx * Fy + c1 * Fxy, c2 * Fx * Fz,
                 c2 * Fy * Fy + c1 * Fyy, c2 * Fy * Fz, c2 * Fz * Fz + c1 * wpp))

    def _radial_v(self, p, order: int):
        """Batched r (order 0), (r, ∇r) (1) or (r, ∇r, ∇²r) (2) at p, shape (..., 3).

        r is evaluated at p / t with t = max |p_i / a_i| (homogeneity) so that no power overflows.
        """
        p = np.asarray(p, dtype=float)
        A = self.semi_axes
        q = p / A
        t = np.max(np.abs(q), axis=-1)
        origin = t == 0.0
        ts = np.where(origin, 1.0, t)
        q = q / ts[..., None]
        p1, p2, k = self._p1, self._p2, self._k
        ip = 1.0 / p1
        aq = np.abs(q)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            pw = aq ** np.array([p2, p2, p1])
            Q = pw[..., 0] + pw[..., 1]
            Qk = Q ** k
            F = Qk + pw[..., 2]
            rs = F ** ip
            r = t * rs
            if order == 0:
                return r
            expo = np.array([p2, p2, p1])
            dp = np.copysign(expo * aq ** (expo - 1.0), q) / A  # u', v', w'
            big = Q > _Q_TINY
            Qk1 = np.where(big, Qk / np.where(big, Q, 1.0), 0.0)
            gF = dp * np.stack([k * Qk1, k * Qk1, np.ones_like(Q)], axis=-1)
            c1 = np.where(origin, 0.0, ip * rs / np.where(origin, 1.0, F))
            grad = c1[..., None] * gF
            if order == 1:
                return r, grad
            ddp = expo * (expo - 1.0) * np.maximum(aq, DERIVATIVE_EPS) ** (expo - 2.0) / A**2
            Qk2 = np.where(big, Qk1 / np.where(big, Q, 1.0), 0.0)
            kk = k * (k - 1.0) * Qk2
            hF = np.zeros(p.shape + (3,))
            hF[..., 0, 0] = kk * dp[..., 0] ** 2 + k * Qk1 * ddp[..., 0]
            hF[..., 0, 1] = hF[..., 1, 0] = kk * dp[..., 0] * dp[..., 1]
            hF[..., 1, 1] = kk * dp[..., 1] ** 2 + k * Qk1 * ddp[..., 1]
            hF[..., 2, 2] = ddp[..., 2]
            c2 = np.where(origin, 0.0, ip * (ip - 1.0) * rs / np.where(origin, 1.0, F) ** 2)
            hess = (c2[..., None, None] * gF[..., :, None] * gF[..., None, :]
                    + c1[..., None, None] * hF) / ts[..., None, None]
            return r, grad, hess

    def radial(self, p) -> np.ndarray:
        return self._radial_v(p, 0)

    def implicit_grad(self, p) -> np.ndarray:
        return self._radial_v(p, 1)[1]

    def implicit_hessian(self, p) -> np.ndarray:
        return self._radial_v(p, 2)[2]

    # -- parametric side -------------------------------------------------------------------

    def _values(self, gamma) -> tuple[float, ...]:
        ce = math.cos(gamma[0])
        se = math.sin(gamma[0])
        co = math.cos(gamma[1])
        so = math.sin(gamma[1])
        # the ellipsoid point e(γ) in canonical axes, then in the world: d, ∂d/∂η, ∂d/∂ω
        e = (ce * co, ce * so, se)
        ee = (-se * co, -se * so, ce)
        eo = (-ce * so, ce * co, 0.0)
        i0, i1, i2 = self._idx
        a, b, c = self._axes
        x, y, z = a * e[i0], b * e[i1], c * e[i2]
        xe, ye, ze = a * ee[i0], b * ee[i1], c * ee[i2]
        xo, yo, zo = a * eo[i0], b * eo[i1], c * eo[i2]
        r, (gx, gy, gz), (hxx, hxy, hxz, hyy, hyz, hzz) = self._local(x, y, z)
        # s = d / r(d);  ∂s = ∂d / r − d (∇r·∂d) / r²
        ir = 1.0 / r
        ge = (gx * xe + gy * ye + gz * ze) * ir * ir
        go = (gx * xo + gy * yo + gz * zo) * ir * ir
        # m = −∇r/|∇r| (∇r has degree 0: the same at d and s);  ∂m = −(I − n nᵀ) ∇²r ∂d / |∇r|
        nrm = math.sqrt(gx * gx + gy * gy + gz * gz)
        nx, ny, nz = gx / nrm, gy / nrm, gz / nrm
        he = (hxx * xe + hxy * ye + hxz * ze, hxy * xe + hyy * ye + hyz * ze,
              hxz * xe + hyz * ye + hzz * ze)
        ho = (hxx * xo + hxy * yo + hxz * zo, hxy * xo + hyy * yo + hyz * zo,
              hxz * xo + hyz * yo + hzz * zo)
        pe = nx * he[0] + ny * he[1] + nz * he[2]
        po = nx * ho[0] + ny * ho[1] + nz * ho[2]
        return (x * ir, y * ir, z * ir,
                xe * ir - x * ge, xo * ir - x * go,
                ye * ir - y * ge, yo * ir - y * go,
                ze * ir - z * ge, zo * ir - z * go,
                -nx, -ny, -nz,
                (nx * pe - he[0]) / nrm, (nx * po - ho[0]) / nrm,
                (ny * pe - he[1]) / nrm, (ny * po - ho[1]) / nrm,
                (nz * pe - he[2]) / nrm, (nz * po - ho[2]) / nrm)

    def _directions(self, gammas):
        """World ellipsoid points d(γ), shape (..., 3), and ∂d/∂γ, shape (..., 3, 2)."""
        gammas = np.asarray(gammas, dtype=float)
        eta, om = gammas[..., 0], gammas[..., 1]
        ce, se, co, so = np.cos(eta), np.sin(eta), np.cos(om), np.sin(om)
        idx = list(self._idx)
        e = np.stack([ce * co, ce * so, se], axis=-1)[..., idx]
        ee = np.stack([-se * co, -se * so, ce], axis=-1)[..., idx]
        eo = np.stack([-ce * so, ce * co, np.zeros_like(ce)], axis=-1)[..., idx]
        A = self.semi_axes
        return e * A, np.stack([ee * A, eo * A], axis=-1)

    def evaluate_many(self, gammas) -> SurfacePoint:
        d, D = self._directions(gammas)
        r, g, H = self._radial_v(d, 2)
        ir = (1.0 / r)[..., None]
        gD = np.einsum("...i,...ij->...j", g, D)
        ds = D * ir[..., None] - d[..., :, None] * (gD * ir**2)[..., None, :]
        nrm = np.linalg.norm(g, axis=-1, keepdims=True)
        n = g / nrm
        HD = H @ D
        dm = -(HD - n[..., :, None] * np.einsum("...i,...ij->...j", n, HD)[..., None, :]) \
            / nrm[..., None]
        return SurfacePoint(d * ir, ds, -n, dm)

    def gamma_from_point(self, p) -> np.ndarray:
        # s(γ) is parallel to e(γ): γ are the ellipsoid angles of p's direction (no projection)
        q = np.asarray(p, dtype=float)[..., list(self._inv)] / np.array(self._A)
        eta = np.arctan2(q[..., 2], np.hypot(q[..., 0], q[..., 1]))
        return self.wrap(np.stack([eta, np.arctan2(q[..., 1], q[..., 0])], axis=-1))


class Ellipsoid(Superquadric):
    """Ellipsoid: the ε = (1, 1) superquadric, where s = e(γ), with fast closed forms.

    s(η, ω) = (a cos η cos ω, b cos η sin ω, c sin η) (canonical axes); outward normal direction
    g = (s_x / a², s_y / b², s_z / c²); r = sqrt(Σ (x_i / a_i)²).  A sphere is an ellipsoid with
    equal semi-axes.
    """

    def __init__(self, semi_axes, pole_axis: int = NATURAL_POLE_AXIS):
        super().__init__(semi_axes, (1.0, 1.0), pole_axis)

    def __repr__(self) -> str:
        return f"Ellipsoid(semi_axes={self.semi_axes.tolist()!r}, pole_axis={self.pole_axis})"

    def _values(self, gamma) -> tuple[float, ...]:
        ce = math.cos(gamma[0])
        se = math.sin(gamma[0])
        co = math.cos(gamma[1])
        so = math.sin(gamma[1])
        A0, A1, A2 = self._A
        cc, cs, sc, ss = ce * co, ce * so, se * co, se * so
        # canonical s, ∂s/∂η, ∂s/∂ω and outward g ∝ ∇F with ∂g/∂η, ∂g/∂ω
        s = (A0 * cc, A1 * cs, A2 * se)
        de = (-A0 * sc, -A1 * ss, A2 * ce)
        do = (-A0 * cs, A1 * cc, 0.0)
        gx, gy, gz = cc / A0, cs / A1, se / A2
        ge = (-sc / A0, -ss / A1, ce / A2)
        go = (-cs / A0, cc / A1, 0.0)
        nrm = math.sqrt(gx * gx + gy * gy + gz * gz)
        nx, ny, nz = gx / nrm, gy / nrm, gz / nrm
        pe = nx * ge[0] + ny * ge[1] + nz * ge[2]
        po = nx * go[0] + ny * go[1] + nz * go[2]
        me = ((nx * pe - ge[0]) / nrm, (ny * pe - ge[1]) / nrm, (nz * pe - ge[2]) / nrm)
        mo = ((nx * po - go[0]) / nrm, (ny * po - go[1]) / nrm, (nz * po - go[2]) / nrm)
        m = (-nx, -ny, -nz)
        i0, i1, i2 = self._idx
        return (s[i0], s[i1], s[i2],
                de[i0], do[i0], de[i1], do[i1], de[i2], do[i2],
                m[i0], m[i1], m[i2],
                me[i0], mo[i0], me[i1], mo[i1], me[i2], mo[i2])

    def radial(self, p) -> np.ndarray:
        return np.linalg.norm(np.asarray(p, dtype=float) / self.semi_axes, axis=-1)

    def implicit_grad(self, p) -> np.ndarray:
        q = np.asarray(p, dtype=float) / self.semi_axes
        r = np.linalg.norm(q, axis=-1, keepdims=True)
        return np.where(r > 0.0, q / np.where(r > 0.0, r, 1.0), 0.0) / self.semi_axes

    def implicit_hessian(self, p) -> np.ndarray:
        r = self.radial(p)
        g = self.implicit_grad(p)
        inv_r = np.where(r > 0.0, 1.0 / np.where(r > 0.0, r, 1.0), 0.0)
        diag = np.diag(1.0 / self.semi_axes**2)
        return (diag - g[..., :, None] * g[..., None, :]) * inv_r[..., None, None]


# ---------------------------------------------------------------------------------------------
# Factory


def _fmt(values) -> str:
    """A user's value as it should appear after 'got' in an error line."""
    if isinstance(values, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_fmt(v) for v in values) + "]"
    if isinstance(values, (str, bool)):
        return repr(values)
    if isinstance(values, (int, np.integer)):
        return str(int(values))
    try:
        return repr(float(values))
    except (TypeError, ValueError):
        return repr(values)


def _numbers(values) -> list[float] | None:
    """The values as finite floats, or None if any is not a finite number."""
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        return None
    if any(isinstance(v, (bool, str)) for v in values) or not all(math.isfinite(v) for v in out):
        return None
    return out


def make_surface(spec: ObjectSpec, pole_axis: int | None = None) -> Surface:
    """Build the surface of an object spec in the chart whose poles lie on world axis ``pole_axis``.

    pole_axis: 0, 1 or 2 (x, y, z); ``None`` for the natural chart (2).  Every chart of a surface
    describes the same physical surface.  Curves (the ellipse) have no poles and accept only
    ``None`` or 2; ``surface.pole_axes`` lists the charts an object allows.

    A cylinder whose exponents are (1, 1), the :class:`ObjectSpec` default (so: not given), gets
    :data:`CYLINDER_EXPONENTS`; a superquadric with exponents (1, 1) is built as an
    :class:`Ellipsoid` (the same surface and γ, faster).

    Raises:
        ShapeError: one line per problem with the spec (``object.<key>: expected X, got Y``).
    """
    kind = spec.type
    if kind not in OBJECT_TYPES:
        raise ShapeError(f"object.type: expected one of {', '.join(OBJECT_TYPES)}, "
                         f"got {_fmt(kind)}")
    problems: list[str] = []

    raw_axes = spec.semi_axes
    n_axes = 2 if kind == "ellipse" else 3
    axes = _numbers(raw_axes) if isinstance(raw_axes, (list, tuple, np.ndarray)) else None
    article = "an" if kind[0] in "aeiou" else "a"
    if axes is None or len(axes) != n_axes or any(v <= 0.0 for v in axes):
        what = {"cylinder": " (radius, radius, half length)"}.get(kind, "")
        problems.append(f"object.semi_axes: expected {n_axes} positive finite numbers{what} for "
                        f"{article} {kind}, got {_fmt(raw_axes)}")
        axes = None
    elif kind == "sphere" and not axes[0] == axes[1] == axes[2]:
        problems.append("object.semi_axes: expected 3 equal positive finite numbers (the radius "
                        f"three times) for a sphere, got {_fmt(raw_axes)}")
    elif kind == "cylinder" and axes[0] != axes[1]:
        problems.append("object.semi_axes: expected (radius, radius, half length) with equal first "
                        f"two for a cylinder, got {_fmt(raw_axes)}")

    raw_exp = spec.exponents
    exps = _numbers(raw_exp) if isinstance(raw_exp, (list, tuple, np.ndarray)) else None
    if exps is not None and len(exps) != 2:
        exps = None
    if kind == "superquadric":
        if exps is None or not all(0.0 < e <= 2.0 for e in exps):
            problems.append("object.exponents: expected 2 numbers (ε1, ε2) in (0, 2] for a "
                            f"superquadric, got {_fmt(raw_exp)}")
    elif kind == "cylinder":
        if exps == [1.0, 1.0]:
            exps = list(CYLINDER_EXPONENTS)
        if exps is None or not (0.0 < exps[0] < 1.0 and exps[1] == 1.0):
            problems.append("object.exponents: expected (ε1, 1) with ε1 in (0, 1) for a rounded "
                            f"cylinder (ε1 sets the edge rounding), got {_fmt(raw_exp)}")
    elif exps != [1.0, 1.0]:
        problems.append(f"object.exponents: expected (1, 1) or none for {article} {kind}, got "
                        f"{_fmt(raw_exp)} (use type: superquadric for other exponents)")

    if pole_axis is not None and (isinstance(pole_axis, bool) or pole_axis not in (0, 1, 2)):
        problems.append(f"pole_axis: expected None, 0, 1 or 2, got {_fmt(pole_axis)}")
    elif kind == "ellipse" and pole_axis not in (None, NATURAL_POLE_AXIS):
        problems.append(f"pole_axis: an ellipse is a curve without poles; expected None (or 2), "
                        f"got {pole_axis}")
    if problems:
        raise ShapeError(problems)

    if kind == "ellipse":
        return Ellipse(*axes)
    k = NATURAL_POLE_AXIS if pole_axis is None else int(pole_axis)
    if kind in ("ellipsoid", "sphere"):
        return Ellipsoid(axes, k)
    if exps == [1.0, 1.0]:
        return Ellipsoid(axes, k)
    return Superquadric(axes, exps, k)
