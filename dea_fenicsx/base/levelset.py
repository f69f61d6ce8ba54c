"""The electrode's level set in NumPy: shapes, expressions, the MQ-RBF parameterization and
the smoothed Heaviside (the UFL twin of :func:`heaviside_np` is ``physics.forms.heaviside``).

The electrode is :math:`\\Omega_e = \\{\\varphi > 0\\}` on the plate's mid-plane.  The
level set :math:`\\varphi` is carried by the vertex values of a degree-1 Lagrange field
(bilinear on quadrilaterals), and enters the forms through the smoothed Heaviside

.. math::  H_s(\\varphi) = \\begin{cases} \\alpha_H & \\varphi < -\\Delta \\\\
   \\frac{3(1-\\alpha_H)}{4}\\left(\\frac{\\varphi}{\\Delta}
   - \\frac{\\varphi^3}{3\\Delta^3}\\right)
   + \\frac{1+\\alpha_H}{2} & |\\varphi| \\le \\Delta \\\\ 1 & \\varphi > \\Delta \\end{cases}

whose derivative, the smoothed Dirac :math:`\\delta_s = H_s'`, is the sensitivity band.

A scene gives :math:`\\varphi` as a list of shapes (signed distances, positive inside,
combined in order by union "add" and difference "remove") or as an expression in x, y.
"""

from __future__ import annotations

import ast
import operator

import numpy as np

from dea_fenicsx.base import distance as _distance

SHAPES = ("full", "circle", "rectangle")


def heaviside_np(phi: np.ndarray, width: float, floor: float = 0.0) -> np.ndarray:
    """NumPy twin of :func:`heaviside` (for figures and checks)."""
    s = np.clip(np.asarray(phi) / width, -1.0, 1.0)
    return 3 * (1 - floor) / 4 * (s - s**3 / 3) + (1 + floor) / 2


def _shape_distance(shape: dict, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance, positive inside, of one shape at points (x, y)."""
    kind = shape["type"]
    if kind == "full":
        return np.full_like(x, np.inf)
    if kind == "circle":
        cx, cy = shape["center"]
        return shape["radius"] - np.hypot(x - cx, y - cy)
    if kind == "rectangle":
        (x0, y0), (x1, y1) = shape["lower"], shape["upper"]
        dx = np.maximum(x0 - x, x - x1)
        dy = np.maximum(y0 - y, y - y1)
        outside = np.hypot(np.maximum(dx, 0), np.maximum(dy, 0))
        inside = np.minimum(np.maximum(dx, dy), 0)
        return -(outside + inside)
    raise ValueError(f"unknown electrode shape '{kind}' (expected one of {SHAPES})")


def shape_bounds(shape: dict) -> tuple[float, float, float, float] | None:
    """Bounding box (xmin, ymin, xmax, ymax) of a shape, None for 'full'."""
    if shape["type"] == "circle":
        (cx, cy), r = shape["center"], shape["radius"]
        return cx - r, cy - r, cx + r, cy + r
    if shape["type"] == "rectangle":
        (x0, y0), (x1, y1) = shape["lower"], shape["upper"]
        return x0, y0, x1, y1
    return None


def level_set_from_shapes(shapes: list[dict], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:math:`\\varphi` at points from shapes applied in order (add: max, remove: min with -d).

    Infinite values ("full") are clipped to a large finite number so that the field is
    finite everywhere.
    """
    phi = np.full_like(np.asarray(x, dtype=float), -np.inf)
    for shape in shapes:
        dist = _shape_distance(shape, x, y)
        phi = np.maximum(phi, dist) if shape.get("mode", "add") == "add" else np.minimum(phi, -dist)
    span = np.ptp(x) + np.ptp(y) + 1.0
    return np.clip(phi, -10 * span, 10 * span)


_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.Pow: operator.pow, ast.USub: operator.neg,
        ast.UAdd: operator.pos}
_FUNCS = {"sqrt": np.sqrt, "abs": np.abs, "sin": np.sin, "cos": np.cos, "exp": np.exp,
          "tanh": np.tanh, "min": np.minimum, "max": np.maximum, "hypot": np.hypot}
_CONSTS = {"pi": np.pi}


def level_set_from_expression(expr: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Evaluate an arithmetic expression in x, y [m] (no other names; a safe subset of Python).

    Allowed: numbers, x, y, pi, + - * / **, and sqrt, abs, sin, cos, exp, tanh, min, max, hypot.
    Raises ValueError naming the offending part otherwise.
    """
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError as err:
        raise ValueError(f"cannot parse level-set expression '{expr}': {err.msg}") from None
    names = {"x": np.asarray(x, float), "y": np.asarray(y, float), **_CONSTS}

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id in names:
            return names[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in _FUNCS and not node.keywords):
            return _FUNCS[node.func.id](*[ev(a) for a in node.args])
        raise ValueError(f"level-set expression '{expr}': '{ast.unparse(node)}' is not allowed")

    return np.broadcast_to(ev(tree), np.shape(x)).astype(float)


def sample_expression(expr: str, box, n: int = 41) -> np.ndarray:
    """The level-set expression ``expr`` on an ``n`` x ``n`` grid of the box
    ``(xmin, ymin, xmax, ymax)`` [m] (the scene checks of ``electrode.expression``).
    Raises ValueError if it cannot be evaluated or is not finite everywhere there."""
    xmin, ymin, xmax, ymax = box
    xs, ys = np.meshgrid(np.linspace(xmin, xmax, n), np.linspace(ymin, ymax, n))
    try:
        vals = level_set_from_expression(expr, xs, ys)
    except (ZeroDivisionError, FloatingPointError) as err:
        raise ValueError(str(err)) from None
    if not np.isfinite(vals).all():
        raise ValueError("not finite everywhere on the domain")
    return vals


class RBFLevelSet:
    """MultiQuadric RBF parameterization :math:`\\varphi(x) = \\sum_i \\alpha_i g_i(x)`.

    :math:`g_i(x) = \\sqrt{|x - x_i|^2 + c^2}` with knots :math:`x_i` on a regular grid of
    the design domain and shape parameter :math:`c` [m].  ``G`` is the collocation matrix
    :math:`G_{ij} = g_j(x_i)`; the coefficients of a level set given at the knots are
    :math:`\\alpha = G^{-1}\\varphi(x_k)`.  Evaluation anywhere is a dense matrix product
    (the knot grid is kept coarse enough for that: a few thousand knots at most).
    """

    def __init__(self, box, divisions, c: float):
        xmin, ymin, xmax, ymax = box
        nx, ny = divisions
        gx, gy = np.meshgrid(np.linspace(xmin, xmax, nx + 1), np.linspace(ymin, ymax, ny + 1))
        self.knots = np.column_stack([gx.ravel(), gy.ravel()])
        self.grid = (gx[0].copy(), gy[:, 0].copy())  # the knot grid lines (x, y)
        self.c = float(c)
        self.spacing = min((xmax - xmin) / nx, (ymax - ymin) / ny)
        self.G = self.basis(self.knots)
        self._lu = None
        # an MPI communicator (anything with size, rank and allgather) over which
        # gradient_norm shares its points, or None: every process evaluates all of them
        self.comm = None

    def basis(self, points: np.ndarray) -> np.ndarray:
        """:math:`g_j(p_k)` for points ``(n, 2)``: an (n, N) matrix."""
        d2 = ((points[:, None, :] - self.knots[None, :, :]) ** 2).sum(-1)
        return np.sqrt(d2 + self.c**2)

    def gradient_basis(self, points: np.ndarray) -> np.ndarray:
        """:math:`\\nabla g_j(p_k) = (p_k - x_j)/g_j(p_k)`: an (n, N, 2) array."""
        diff = points[:, None, :] - self.knots[None, :, :]
        return diff / np.sqrt((diff**2).sum(-1) + self.c**2)[..., None]

    def solve_collocation(self, rhs: np.ndarray) -> np.ndarray:
        """:math:`G^{-1} b` (LU of G kept)."""
        import scipy.linalg as sla

        if self._lu is None:
            self._lu = sla.lu_factor(self.G)
        return sla.lu_solve(self._lu, rhs)

    def solve_collocation_transpose(self, rhs: np.ndarray) -> np.ndarray:
        """:math:`G^{-T} b` (the same LU)."""
        import scipy.linalg as sla

        self.solve_collocation(np.zeros(len(self.knots)))  # factorize if needed
        return sla.lu_solve(self._lu, rhs, trans=1)

    def fit(self, values_at_knots: np.ndarray) -> np.ndarray:
        """Coefficients interpolating the given knot values."""
        return self.solve_collocation(values_at_knots)

    def hamilton_jacobi_rate(self, alpha: np.ndarray, vn_at_knots: np.ndarray) -> np.ndarray:
        """:math:`\\dot\\alpha = G^{-1} B`, :math:`B_i = V_n(x_i)\\,|\\nabla\\varphi(x_i)|`.

        The Hamilton-Jacobi equation :math:`\\partial_t\\varphi = V_n|\\nabla\\varphi|`
        (:math:`\\varphi > 0` on the electrode; :math:`V_n > 0` grows it) collocated at the
        knots (method of lines).
        """
        return self.solve_collocation(vn_at_knots * self.knot_slope(alpha))

    # -- the front and the re-initialization (a bounded level set) ---------------------
    def values(self, alpha: np.ndarray, points: np.ndarray, chunk: int = 4_000_000) -> np.ndarray:
        """:math:`\\varphi(p_k) = \\sum_j \\alpha_j g_j(p_k)` in blocks (no stored matrix)."""
        out = np.empty(len(points))
        step = max(1, chunk // len(self.knots))
        xk = self.knots
        for s in range(0, len(points), step):
            p = points[s:s + step]  # |p - x|^2 by one matrix product (round-off ~1e-16 |x|^2)
            d2 = (p**2).sum(1)[:, None] + (xk**2).sum(1)[None, :] - 2.0 * (p @ xk.T)
            out[s:s + step] = np.sqrt(np.maximum(d2, 0.0) + self.c**2) @ alpha
        return out

    def gradient_norm(self, alpha: np.ndarray, points: np.ndarray,
                      chunk: int = 4_000_000) -> np.ndarray:
        """:math:`|\\nabla\\varphi(p_k)|` in blocks: with :math:`w_j = 1/g_j(p)`,
        :math:`\\nabla\\varphi(p) = p\\sum_j \\alpha_j w_j - \\sum_j \\alpha_j w_j x_j`
        (two matrix-vector products with one (n, N) matrix instead of an (n, N, 2) array).
        With :attr:`comm` of several processes each evaluates a share of the points and
        all receive the whole result."""
        comm = self.comm
        if comm is not None and comm.size > 1 and len(points) >= comm.size:
            part = np.array_split(np.arange(len(points)), comm.size)[comm.rank]
            mine = self._gradient_norm(alpha, points[part], chunk)
            return np.concatenate(comm.allgather(mine))
        return self._gradient_norm(alpha, points, chunk)

    def _gradient_norm(self, alpha: np.ndarray, points: np.ndarray,
                       chunk: int = 4_000_000) -> np.ndarray:
        out = np.empty(len(points))
        step = max(1, chunk // len(self.knots))
        xk = self.knots
        rhs = np.column_stack([alpha, alpha[:, None] * xk])  # (N, 3): alpha, alpha x_j
        xk2 = (xk**2).sum(1)[None, :]
        for s in range(0, len(points), step):
            p = points[s:s + step]
            w = p @ (-2.0 * xk.T)  # |p - x|^2, then 1/g in place (one (n, N) array)
            w += xk2
            w += (p**2).sum(1)[:, None]
            np.maximum(w, 0.0, out=w)
            w += self.c**2
            np.sqrt(w, out=w)
            np.divide(1.0, w, out=w)
            sw = w @ rhs
            g = p * sw[:, :1] - sw[:, 1:]
            out[s:s + step] = np.hypot(g[:, 0], g[:, 1])
        return out

    def knot_slope(self, alpha: np.ndarray) -> np.ndarray:
        """:math:`|\\nabla\\varphi(x_k)|` at the knots (two stored (N, N) matrices: the
        x and y derivatives of the basis at the knots)."""
        if getattr(self, "_Gxy", None) is None:
            dG = self.gradient_basis(self.knots)
            self._Gxy = (np.ascontiguousarray(dG[..., 0]), np.ascontiguousarray(dG[..., 1]))
        last = getattr(self, "_slope_last", None)  # (the update asks 2-3 times per alpha)
        if last is not None and np.array_equal(last[0], alpha):
            return last[1].copy()
        gx, gy = self._Gxy
        slope = np.hypot(gx @ alpha, gy @ alpha)
        self._slope_last = (np.array(alpha, dtype=float, copy=True), slope)
        return slope.copy()

    def _fine_grid(self, refine: int):
        """The knot grid refined ``refine`` times: its lines (fx, fy), the FFT size and
        the real FFT of the kernel table of :meth:`fine_values` (kept per ``refine``)."""
        import scipy.fft as sfft

        cache = self.__dict__.setdefault("_fine", {})
        if refine not in cache:
            gx, gy = self.grid
            r = int(refine)
            fx = np.concatenate([np.linspace(gx[i], gx[i + 1], r + 1)[:-1]
                                 for i in range(len(gx) - 1)] + [gx[-1:]])
            fy = np.concatenate([np.linspace(gy[j], gy[j + 1], r + 1)[:-1]
                                 for j in range(len(gy) - 1)] + [gy[-1:]])
            mx, my = len(fx), len(fy)
            hx = (gx[-1] - gx[0]) / ((len(gx) - 1) * r)
            hy = (gy[-1] - gy[0]) / ((len(gy) - 1) * r)
            ox = np.arange(-(mx - 1), mx) * hx
            oy = np.arange(-(my - 1), my) * hy
            kernel = np.sqrt(oy[:, None] ** 2 + ox[None, :] ** 2 + self.c**2)
            shape = (sfft.next_fast_len(3 * my - 2, real=True),
                     sfft.next_fast_len(3 * mx - 2, real=True))
            cache[refine] = (fx, fy, shape, sfft.rfft2(kernel, shape))
        return cache[refine]

    def fine_values(self, alpha: np.ndarray, refine: int) -> np.ndarray:
        """:math:`\\varphi` at every node of the knot grid refined ``refine`` times, an
        ``(ny r + 1, nx r + 1)`` array (rows along y), by one FFT convolution.

        The knots and the refined nodes are uniform grids of spacings :math:`(h_x, h_y)`
        and :math:`(h_x, h_y)/r`, so :math:`g_j` at a node depends only on the node's
        offset :math:`(o_x, o_y)` from the knot in refined spacings:
        :math:`\\varphi_{ab} = \\sum_{cd} A_{cd}\\,k(a - c, b - d)` with
        :math:`k(o_y, o_x) = \\sqrt{(o_x h_x/r)^2 + (o_y h_y/r)^2 + c^2}` and :math:`A`
        the coefficients placed on every r-th node (zero elsewhere): a linear
        convolution, exact up to the FFT's round-off (a few 1e-16 of
        :math:`\\sum_j|\\alpha_j|\\,g_j`, as the direct sum's; tested against it).  It
        costs :math:`O(M\\log M)` for the M refined nodes instead of :math:`M N`."""
        import scipy.fft as sfft

        fx, fy, shape, kf = self._fine_grid(refine)
        r = int(refine)
        gx, gy = self.grid
        a = np.zeros((len(fy), len(fx)))
        a[::r, ::r] = np.asarray(alpha).reshape(len(gy), len(gx))
        full = sfft.irfft2(sfft.rfft2(a, shape) * kf, shape)
        my, mx = a.shape
        return full[my - 1:2 * my - 1, mx - 1:2 * mx - 1]

    def front(self, alpha: np.ndarray, refine: int = 4) -> np.ndarray:
        """The zero contour of :math:`\\varphi` as segments ``(M, 2, 2)``.

        Marching squares (:func:`base.distance.marching_squares`) on the knot grid refined
        ``refine`` times (its values by :meth:`fine_values`), searched only in the knot
        cells whose corner values change
        sign or that have a corner within about one knot spacing of a zero
        (:math:`|\\varphi| < h|\\nabla\\varphi|`), and their neighbours (one cell around).
        The linear interpolation of the crossings is accurate to
        :math:`O((h/r)^2\\kappa)` for a front of curvature :math:`\\kappa`.
        """
        from scipy.ndimage import binary_dilation

        gx, gy = self.grid
        nx, ny = len(gx) - 1, len(gy) - 1
        phi_k = self.G @ alpha
        pk = phi_k.reshape(ny + 1, nx + 1) > 0
        corners = np.stack([pk[:-1, :-1], pk[:-1, 1:], pk[1:, 1:], pk[1:, :-1]])
        active = corners.any(axis=0) & ~corners.all(axis=0)
        # and the cells with a knot within about one spacing of a zero (|phi| < h |grad phi|):
        # a small hole between the knots changes no knot's sign
        slope = self.knot_slope(alpha)
        nk = (np.abs(phi_k) < self.spacing * slope).reshape(ny + 1, nx + 1)
        active |= nk[:-1, :-1] | nk[:-1, 1:] | nk[1:, 1:] | nk[1:, :-1]
        if not active.any():
            return np.zeros((0, 2, 2))
        active = binary_dilation(active, structure=np.ones((3, 3), dtype=bool))
        r = int(refine)
        fx, fy = self._fine_grid(r)[:2]
        fine_cells = np.repeat(np.repeat(active, r, axis=0), r, axis=1)
        # all the fine nodes at once (the mask keeps the cells)
        return _distance.marching_squares(fx, fy, self.fine_values(alpha, r), cells=fine_cells)

    def front_gradient(self, alpha: np.ndarray, segments: np.ndarray | None = None,
                       refine: int = 4) -> tuple[float, float]:
        """(mean, max) of :math:`|\\nabla\\varphi|` over the zero contour (at the segments'
        midpoints, the mean weighted by the segment lengths; the contour of
        :meth:`front` with ``refine`` unless ``segments`` are given); (0, 0) without a
        front."""
        seg = self.front(alpha, refine) if segments is None else segments
        if len(seg) == 0:
            return 0.0, 0.0
        g = self.gradient_norm(alpha, seg.mean(axis=1))
        w = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
        mean = float((g * w).sum() / w.sum()) if w.sum() > 0 else float(g.mean())
        return mean, float(g.max())

    def reinitialize(self, alpha: np.ndarray, refine: int = 4, slope: float = 1.0
                     ) -> tuple[np.ndarray, dict]:
        """Re-fit the coefficients to the signed distance to the current zero contour.

        :math:`d_k = s\\,\\mathrm{sign}(\\varphi(x_k))\\,\\min_\\sigma \\mathrm{dist}(x_k,
        \\sigma)` at the knots (the segments :math:`\\sigma` of :meth:`front`, the distance
        exact to the polyline: :func:`base.distance.segment_distance`; :math:`s` =
        ``slope``, 1 for the signed distance itself), then :math:`\\alpha' = G^{-1} d`:
        :math:`|\\nabla\\varphi'| \\approx s` near the front.  The zero contour of
        :math:`\\varphi'` differs from the old one by the interpolation error of
        :math:`d` between the knots (and loses features that no knot resolves).  Returns
        the new coefficients and the measured displacement of the front in m:
        ``{"max": ...}`` (:func:`base.distance.contour_distance`, a Hausdorff distance:
        dominated by any vanished sub-knot island) and ``{"mean": ...}`` (the mean
        distance of the old front's points to the new front).  Without a front, or if
        the re-fit would leave none, the coefficients are returned unchanged (shifts 0).
        """
        seg = self.front(alpha, refine)
        if len(seg) == 0:
            return alpha, {"max": 0.0, "mean": 0.0}
        phi_k = self.G @ alpha
        d = slope * np.where(phi_k > 0, 1.0, -1.0) * _distance.segment_distance(self.knots, seg)
        new = self.fit(d)
        seg_new = self.front(new, refine)
        if len(seg_new) == 0:  # every knot cell of one sign: a re-fit that erases the
            return alpha, {"max": 0.0, "mean": 0.0}  # whole front is not taken
        mean = float(_distance.segment_distance(_distance.contour_points(seg), seg_new).mean())
        return new, {"max": _distance.contour_distance(seg, seg_new), "mean": mean}


def hole_array(box, counts, radius: float) -> list[dict]:
    """Shapes of a full electrode with a symmetric array of circular holes.

    ``counts`` = (nx, ny) holes centred in a regular grid of the box; ``radius`` [m].
    """
    xmin, ymin, xmax, ymax = box
    nx, ny = counts
    shapes = [{"type": "full", "mode": "add"}]
    for i in range(nx):
        for j in range(ny):
            cx = xmin + (i + 0.5) * (xmax - xmin) / nx
            cy = ymin + (j + 0.5) * (ymax - ymin) / ny
            shapes.append({"type": "circle", "center": [cx, cy], "radius": radius,
                           "mode": "remove"})
    return shapes


def record_front(rbf: RBFLevelSet, alpha: np.ndarray, history, stats=None) -> None:
    """Append the level set's scale of the design ``alpha`` to an optimization history:
    ``alpha_max`` = max |alpha|, ``front_gradient_mean`` / ``front_gradient_max`` = the
    mean (length-weighted) and largest |grad phi| over the zero contour
    (:meth:`RBFLevelSet.front_gradient`, the contour on the knot grid refined twice: a
    statistic, the re-fit itself refines 4 times), ``reinitialize_shift`` /
    ``reinitialize_shift_mean`` = 0 and ``rescale_factor`` = 1 (set by
    :func:`bound_level_set` if the design is re-fitted or rescaled after this
    iteration).  ``stats`` = (mean, max) of ``alpha`` if already known (returned by
    :func:`bound_level_set` for the design it returned): the front is then not sought
    again."""
    mean, top = rbf.front_gradient(alpha, refine=2) if stats is None else stats
    history.alpha_max.append(float(np.abs(alpha).max()))
    history.front_gradient_mean.append(float(mean))
    history.front_gradient_max.append(float(top))
    history.reinitialize_shift.append(0.0)
    history.reinitialize_shift_mean.append(0.0)
    if hasattr(history, "rescale_factor"):
        history.rescale_factor.append(1.0)


def rescale_factor(mean: float, band) -> float:
    """The factor :math:`c > 0` of the rescale :math:`\\varphi \\to c\\varphi` that puts
    the mean front gradient ``mean`` into ``band`` = [a, b]: b/mean above it, a/mean
    below it, 1 inside it (to a relative 1e-9), without a front (``mean`` = 0) or with
    the band off (b <= a).

    The zero contour of :math:`c\\varphi` is that of :math:`\\varphi` exactly (the knot
    values' signs, the bilinear interpolant's zeros and the RBF's zeros are all
    invariant), and the HJ update commutes with it: :math:`B_i = V_n|\\nabla\\varphi|`
    is homogeneous of degree 1 in :math:`\\alpha`, the normalised work velocity
    :math:`V_n` and the volume multiplier :math:`\\ell` (a root of the area in
    :math:`\\varphi_a - \\ell\\varphi_b`) do not depend on :math:`c` except through the
    state.  The state sees :math:`c` only through the smoothed Heaviside, whose band
    :math:`|\\varphi| < \\Delta` is :math:`\\Delta/(c|\\nabla\\varphi|)` wide in metres."""
    lo, hi = band
    if not hi > lo or mean <= 0:
        return 1.0
    if mean > hi * (1 + 1e-9):  # (a design put at an end is inside it, to round-off)
        return hi / mean
    if mean < lo * (1 - 1e-9):
        return lo / mean
    return 1.0


def bound_level_set(rbf: RBFLevelSet, alpha: np.ndarray, iteration: int, settings,
                    history) -> tuple[np.ndarray, tuple[float, float] | None]:
    """Bound the HJ update ``alpha`` of the optimizer's iteration ``iteration`` (1, 2, ...).

    1. The re-fit: to ``settings.reinitialize_slope`` times the signed distance to its
       zero contour (:meth:`RBFLevelSet.reinitialize`) when
       ``settings.reinitialize_every`` = N > 0 divides ``iteration``, or when the mean
       |grad phi| over the front of the design just evaluated
       (``history.front_gradient_mean[-1]``) lies outside ``settings.reinitialize_band``
       = [a, b] (b > a).  The measured displacement of the front goes to
       ``history.reinitialize_shift[-1]`` (max) and ``reinitialize_shift_mean[-1]``.
    2. The rescale: if ``settings.rescale_band`` = [a, b] is on (b > a), the mean
       |grad phi| over the front of the (re-fitted) update is measured and, outside
       [a, b], the coefficients are multiplied by :func:`rescale_factor`, which goes
       to ``history.rescale_factor[-1]``: the front does not move.

    Returns the bounded coefficients and, if step 2 measured them, the (mean, max)
    front gradient of the returned design (for :func:`record_front`), else None.
    Deterministic in its arguments (a resumed run re-fits and rescales at the same
    iterations: nothing to checkpoint beyond the history)."""
    every = settings.reinitialize_every
    lo, hi = settings.reinitialize_band
    due = every > 0 and iteration % every == 0
    if hi > lo and history.front_gradient_mean:
        g = history.front_gradient_mean[-1]  # 0: no front
        due = due or bool(g > 0 and not lo <= g <= hi)
    if due:
        alpha, shift = rbf.reinitialize(alpha, slope=settings.reinitialize_slope)
        if history.reinitialize_shift:
            history.reinitialize_shift[-1] = shift["max"]
            history.reinitialize_shift_mean[-1] = shift["mean"]
    band = getattr(settings, "rescale_band", (0.0, 0.0))
    if not band[1] > band[0]:
        return alpha, None
    mean, top = rbf.front_gradient(alpha, refine=2)
    c = rescale_factor(mean, band)
    if c != 1.0:
        alpha, mean, top = c * alpha, c * mean, c * top
        if getattr(history, "rescale_factor", None):
            history.rescale_factor[-1] = c
    return alpha, (mean, top)


def refitted(history) -> bool:
    """Whether the design evaluated last was re-fitted after the iteration before it (its
    objective change is then not the HJ step's alone: the step control skips it)."""
    shifts = getattr(history, "reinitialize_shift", None)
    return bool(shifts) and shifts[-1] > 0
