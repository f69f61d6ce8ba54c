"""The bounded level set: the zero contour (marching squares), distances to it, the
re-fit of the MQ-RBF coefficients to the signed distance (front kept, |grad phi| = 1
near it) and, in a short optimization, bounded coefficients and a bit-identical resume."""

import copy
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dea_fenicsx.base import distance, levelset, scene

ROOT = Path(__file__).parent.parent
BOX = (-0.02, -0.02, 0.02, 0.02)
H = 0.002  # knot spacing of the 20 x 20 grid


def rbf20():
    return levelset.RBFLevelSet(BOX, (20, 20), H)


def test_segment_distance_closed_form():
    seg = np.array([[[0.0, 0.0], [1.0, 0.0]], [[2.0, -1.0], [2.0, 1.0]]])
    pts = np.array([[0.5, 0.3], [-0.3, -0.4], [1.6, 0.0], [3.0, 2.0], [1.2, 0.05]])
    # perpendicular foot; the end (0,0); both at 0.4; the end (2,1); the end (1,0)
    expected = [0.3, 0.5, 0.4, np.sqrt(2.0), np.hypot(0.2, 0.05)]
    assert np.allclose(distance.segment_distance(pts, seg), expected, rtol=0, atol=1e-15)
    # in blocks: the same numbers
    assert np.array_equal(distance.segment_distance(pts, seg, chunk=2),
                          distance.segment_distance(pts, seg))
    assert np.all(np.isinf(distance.segment_distance(pts, np.zeros((0, 2, 2)))))
    # the k-d tree's candidates against all segments, points near and far
    rng = np.random.default_rng(1)
    seg = rng.random((400, 2, 2))
    seg[:, 1] = seg[:, 0] + 0.05 * rng.standard_normal((400, 2))
    pts = 3.0 * rng.random((2000, 2)) - 1.0
    a, ab = seg[:, 0], seg[:, 1] - seg[:, 0]
    ap = pts[:, None] - a[None]
    t = np.clip((ap * ab).sum(-1) / (ab**2).sum(-1), 0, 1)
    brute = np.sqrt(((ap - t[..., None] * ab) ** 2).sum(-1)).min(axis=1)
    assert np.abs(distance.segment_distance(pts, seg) - brute).max() < 1e-15
    assert np.abs(distance.segment_distance(pts, seg, candidates=1) - brute).max() < 1e-15


def test_marching_squares_linear_and_saddle():
    x = np.linspace(0.0, 1.0, 6)
    y = np.linspace(0.0, 2.0, 9)
    X, Y = np.meshgrid(x, y)
    seg = distance.marching_squares(x, y, 0.3 * X - 0.2 * Y + 0.05)
    pts = seg.reshape(-1, 2)
    assert len(seg) > 0
    assert np.abs(0.3 * pts[:, 0] - 0.2 * pts[:, 1] + 0.05).max() < 1e-15  # on the line
    # one saddle cell: + - + - corners; the centre decides the pairing
    xs, ys = np.array([0.0, 1.0]), np.array([0.0, 1.0])
    for centre_positive in (True, False):
        v = np.array([[1.0, -1.0], [-1.0, 1.0]]) + (0.5 if centre_positive else -0.5)
        v = np.where(np.abs(v) < 1e-12, 1e-3, v)
        s = distance.marching_squares(xs, ys, v)
        assert len(s) == 2
        mids = s.mean(axis=1)
        # positive centre: the segments cut off the negative corners (1,0) and (0,1)
        cut = [[1, 0], [0, 1]] if centre_positive else [[0, 0], [1, 1]]
        near = {tuple(cut[int(np.argmin([np.hypot(*(m - c)) for c in cut]))]) for m in mids}
        assert near == {tuple(c) for c in cut}
    # NaN nodes (not evaluated) and masked cells give no segments
    v = 0.3 * X - 0.2 * Y + 0.05
    assert len(distance.marching_squares(x, y, np.full_like(v, np.nan))) == 0
    assert len(distance.marching_squares(x, y, v, cells=np.zeros((8, 5), bool))) == 0


CENTRE, R = np.array([0.001, -0.0015]), 0.007


def circle_phi(kind, p):
    r = np.hypot(p[:, 0] - CENTRE[0], p[:, 1] - CENTRE[1])
    if kind == "steep":
        return 25.0 * (R - r)
    if kind == "quadratic":  # |grad phi| = r / R: flat inside, steep outside
        return (R**2 - r**2) / (2 * R)
    return 0.1 * np.tanh((R - r) / 0.003)  # flat: |grad phi| = 0.1/0.003 at the front


@pytest.mark.parametrize("kind", ["steep", "quadratic", "tanh"])
def test_refit_keeps_a_circle_and_makes_it_a_distance(kind):
    rbf = rbf20()
    alpha = rbf.fit(circle_phi(kind, rbf.knots))
    new, shift = rbf.reinitialize(alpha)
    front = rbf.front(new).reshape(-1, 2)
    radius = np.hypot(front[:, 0] - CENTRE[0], front[:, 1] - CENTRE[1])
    # the exact zero contour is the circle: the new one is within 1 % of the knot spacing
    assert np.abs(radius - R).max() < 0.01 * H
    assert shift["max"] < 0.01 * H and shift["mean"] < shift["max"]
    mean, top = rbf.front_gradient(new)
    assert abs(mean - 1.0) < 0.01 and abs(top - 1.0) < 0.02, (mean, top)
    # and the re-fitted level set is the signed distance near the front (|r - R| < 2 h)
    pts = rbf.knots[np.abs(np.hypot(*(rbf.knots - CENTRE).T) - R) < 2 * H]
    exact = R - np.hypot(*(pts - CENTRE).T)
    assert np.abs(rbf.values(new, pts) - exact).max() < 0.02 * H
    assert np.abs(new).max() < 3.0  # the signed distance's coefficients: O(1)


def test_refit_slope_and_two_circles():
    rbf = rbf20()
    c2 = np.array([-0.01, 0.009])
    k = rbf.knots
    d1 = np.hypot(*(k - CENTRE).T) - 0.004
    d2 = np.hypot(*(k - c2).T) - 0.005
    exact_phi = np.minimum(d1, d2)  # two holes in a full electrode (positive outside)
    alpha = rbf.fit(7.0 * exact_phi)
    new, shift = rbf.reinitialize(alpha, slope=3.0)
    # the kink of min(d1, d2) between the holes costs the RBF fits accuracy: the fit of
    # the exact phi itself is 2.5 % of h off the circles; the re-fit moves it 2.1 % of h
    assert shift["max"] < 0.03 * H and shift["mean"] < 0.01 * H
    mean, top = rbf.front_gradient(new)
    assert abs(mean - 3.0) < 0.06 and abs(top - 3.0) < 0.15, (mean, top)
    seg = rbf.front(new)
    for c, r in ((CENTRE, 0.004), (c2, 0.005)):
        p = seg.reshape(-1, 2)
        rr = np.hypot(*(p - c).T)
        near = np.abs(rr - r) < 0.5 * r
        assert near.any() and np.abs(rr[near] - r).max() < 0.05 * H
    # no front (phi > 0 at every knot): unchanged
    full = rbf.fit(np.ones(len(k)))
    same, s = rbf.reinitialize(full)
    assert same is full and s == {"max": 0.0, "mean": 0.0}


def test_bound_level_set_schedule():
    rbf = rbf20()
    alpha = rbf.fit(circle_phi("steep", rbf.knots))

    def history():
        h = SimpleNamespace(alpha_max=[], front_gradient_mean=[], front_gradient_max=[],
                            reinitialize_shift=[], reinitialize_shift_mean=[])
        levelset.record_front(rbf, alpha, h)
        return h

    h = history()
    assert h.alpha_max[0] == np.abs(alpha).max() and abs(h.front_gradient_mean[0] - 25) < 0.5
    every = SimpleNamespace(reinitialize_every=3, reinitialize_band=(0.0, 0.0),
                            reinitialize_slope=1.0)
    assert levelset.bound_level_set(rbf, alpha, 2, every, h) == (alpha, None)
    assert not levelset.refitted(h)
    new, stats = levelset.bound_level_set(rbf, alpha, 3, every, h)
    assert new is not alpha and stats is None and 0 < h.reinitialize_shift[-1] < 0.01 * H
    assert levelset.refitted(h)
    band = SimpleNamespace(reinitialize_every=0, reinitialize_band=(0.5, 30.0),
                           reinitialize_slope=1.0)
    h = history()
    assert levelset.bound_level_set(rbf, alpha, 1, band, h)[0] is alpha  # 25 in [0.5, 30]
    band.reinitialize_band = (0.5, 20.0)
    assert levelset.bound_level_set(rbf, alpha, 1, band, h)[0] is not alpha


def test_scene_keys_checked():
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea_optimize.toml").read_text())
    for key, bad in (("reinitialize_every", -1), ("reinitialize_band", [-1.0, 2.0]),
                     ("reinitialize_band", [1.0]), ("reinitialize_slope", 0.0),
                     ("rescale_band", [-1.0, 2.0]), ("rescale_band", [1.0, 2.0, 3.0])):
        r = copy.deepcopy(raw)
        r["levelset"][key] = bad
        with pytest.raises(scene.SceneError, match=key):
            scene.validate(r)


# -- in the optimizer (the coarse 10 x 10 scene of test_optimize) --------------------------
def _coarse(**ls):
    """The coarse scene of test_optimize (10 x 10, 2 x 2 holes), the stopping test off."""
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea_optimize.toml").read_text())
    raw["geometry"]["divisions"] = [10, 10]
    raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3, **ls)
    raw["voltage"]["steps"] = 4
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["optimization"].update(max_iterations=12, tolerance=1e-12, window=100)
    raw["output"] = {"figures": [], "fields": False}
    return raw


def make(raw):
    from dea_fenicsx.design import optimizer
    from dea_fenicsx.solve import problem

    return optimizer.Optimizer(problem.build(scene.validate(raw)))


@pytest.fixture(scope="module")
def free_run():
    """The coarse scene, 12 iterations, neither re-fit nor rescale."""
    free = make(_coarse(rescale_band=[0.0, 0.0]))
    free.run()
    return free


def test_rescale_keeps_the_coefficients_and_the_front_gradient_bounded(free_run):
    raw = _coarse(rescale_band=[0.0, 2.0])
    raw["optimization"]["max_iterations"] = 30
    capped = make(raw)
    capped.run()
    hf, hc = free_run.history, capped.history
    print("free:", hf.alpha_max, hf.front_gradient_mean, "\ncapped:", hc.alpha_max,
          hc.front_gradient_mean, hc.rescale_factor)
    assert len(hc.rescale_factor) == len(hc.objective) == 30
    n = sum(c != 1.0 for c in hc.rescale_factor)
    assert n >= 20 and all(0 < c < 1 for c in hc.rescale_factor if c != 1.0)
    # every design evaluated has its mean front gradient at or below the cap ...
    assert max(hc.front_gradient_mean) <= 2.0 * (1 + 1e-9)
    assert hc.front_gradient_mean[-1] == pytest.approx(2.0, rel=1e-9)
    # ... and this is the level set's own statistic, not just the bound's bookkeeping
    assert capped.rbf.front_gradient(capped.alpha_evaluated, refine=2)[0] == pytest.approx(
        hc.front_gradient_mean[-1], rel=1e-9)
    # the free run steepens geometrically (measured: x1.4 per iteration at the end) ...
    assert hf.front_gradient_mean[-1] > 5 and hf.alpha_max[-1] > 2.5 * hf.alpha_max[-4]
    # ... the capped one saturates: max |alpha| (measured 2.5 -> 46 in 12 iterations,
    # 54 after 40) and the largest gradient on the front stay put over the last 15
    assert max(hc.alpha_max[-15:]) < 1.3 * hc.alpha_max[-15], hc.alpha_max
    assert max(hc.front_gradient_max) < 25.0, hc.front_gradient_max
    # identical to the free run until the first rescale
    first = hc.rescale_factor.index(next(c for c in hc.rescale_factor if c != 1.0))
    assert hc.objective[: first + 1] == hf.objective[: first + 1]


@pytest.mark.slow
def test_a_capped_run_stops_by_itself():
    """The coarse scene with its own stopping test (tolerance 1e-4, window 5) and the
    rescale acting from the third iteration: it converges (measured: 23 iterations)."""
    raw = _coarse(rescale_band=[0.0, 2.0])
    raw["optimization"].update(max_iterations=60, tolerance=1e-4, window=5)
    o = make(raw)
    assert o.run() == "converged" and len(o.history.objective) < 60
    assert max(o.history.front_gradient_mean) <= 2.0 * (1 + 1e-9)


def test_refits_keep_the_coefficients_bounded(free_run):
    free = free_run
    bounded = make(_coarse(reinitialize_every=3, rescale_band=[0.0, 0.0]))
    bounded.run()
    hf, hb = free.history, bounded.history
    assert len(hb.alpha_max) == len(hb.objective) == 12
    print("free:", hf.alpha_max, hf.front_gradient_mean, "\nbounded:", hb.alpha_max,
          hb.front_gradient_mean, hb.objective[-1] / hf.objective[-1])
    # without re-fits the level set steepens without bound (measured: x40 in 12 iterations)
    assert hf.alpha_max[-1] > 20 * hf.alpha_max[0] and hf.front_gradient_mean[-1] > 5
    assert max(hb.alpha_max) < 8 * hb.alpha_max[0], hb.alpha_max
    assert max(hb.front_gradient_mean) < 3.0 and min(hb.front_gradient_mean) > 0.5
    assert sum(s > 0 for s in hb.reinitialize_shift) == 4  # after iterations 3, 6, 9, 12
    # the optimization still works: u_X(O) grows from the symmetric design
    assert hb.objective[-1] > 0.8 * hf.objective[-1] > 0


def test_resume_with_refits_is_bit_identical(tmp_path):
    ck = tmp_path / "checkpoint.npz"
    raw = _coarse(reinitialize_every=2, rescale_band=[0.0, 1.1])
    raw["optimization"]["max_iterations"] = 6
    straight = make(raw)
    straight.run()
    short = copy.deepcopy(raw)
    short["optimization"]["max_iterations"] = 3
    first = make(short)
    first.run(ck)  # "killed" after 3 iterations (a re-fit after iteration 2)
    resumed = make(raw)
    assert resumed.load(ck) and resumed.iteration == 3
    resumed.run(ck)
    assert resumed.history.objective == straight.history.objective
    assert resumed.history.reinitialize_shift == straight.history.reinitialize_shift
    assert resumed.history.rescale_factor == straight.history.rescale_factor
    assert any(c != 1.0 for c in straight.history.rescale_factor)
    assert np.array_equal(resumed.alpha, straight.alpha)


def test_front_of_a_hole_between_the_knots():
    """A hole that contains no knot (no knot value changes sign) is still found."""
    rbf = rbf20()
    centre = np.array([0.001, 0.001])  # the middle of a knot cell
    k = rbf.knots
    alpha = rbf.fit(np.hypot(*(k - centre).T) - 0.0011)  # radius 0.55 h: no knot inside
    assert np.all(rbf.G @ alpha > 0)
    seg = rbf.front(alpha)
    assert len(seg) > 0
    r = np.hypot(*(seg.reshape(-1, 2) - centre).T)
    assert np.abs(r - 0.0011).max() < 0.25 * H  # an RBF hole below the knot resolution
    flat = rbf.fit(np.ones(len(k)))
    assert len(rbf.front(flat)) == 0 and rbf.front_gradient(flat) == (0.0, 0.0)


# -- the rescale phi -> c phi ---------------------------------------------------------------
def _two_holes(rbf, steep=7.0):
    k = rbf.knots
    d1 = np.hypot(*(k - CENTRE).T) - 0.004
    d2 = np.hypot(*(k - np.array([-0.01, 0.009])).T) - 0.005
    return rbf.fit(steep * np.minimum(d1, d2))


@pytest.mark.parametrize("c", [1e-3, 0.37, 8.0, 1e6])
def test_rescale_keeps_the_zero_contour_and_commutes_with_the_hj_update(c):
    rbf = rbf20()
    alpha = _two_holes(rbf)
    seg, seg_c = rbf.front(alpha), rbf.front(c * alpha)
    # the same contour: the crossings t = v_a / (v_a - v_b) are invariant (to round-off;
    # a crossing at a node may be cut into one segment more or less)
    assert len(seg) > 20 and abs(len(seg_c) - len(seg)) <= 4
    assert distance.contour_distance(seg, seg_c) < 1e-12 * H
    phi_k = rbf.G @ alpha
    clear = np.abs(phi_k) > 1e-12 * np.abs(phi_k).max()  # knots not on the front itself
    assert np.array_equal((rbf.G @ (c * alpha) > 0)[clear], (phi_k > 0)[clear])
    mean, top = rbf.front_gradient(alpha)
    mean_c, top_c = rbf.front_gradient(c * alpha)
    assert abs(mean_c / (c * mean) - 1) < 1e-12 and abs(top_c / (c * top) - 1) < 1e-12
    # B_i = V_n |grad phi(x_i)| is homogeneous of degree 1 in alpha: the HJ step of the
    # rescaled level set is the rescaled HJ step (the same front after it)
    vn = np.cos(rbf.knots[:, 0] / 0.006) * np.sin(rbf.knots[:, 1] / 0.009)
    rate, rate_c = rbf.hamilton_jacobi_rate(alpha, vn), rbf.hamilton_jacobi_rate(c * alpha, vn)
    assert np.abs(rate_c - c * rate).max() < 1e-10 * c * np.abs(rate).max()
    dt = 0.5 * H
    after, after_c = rbf.front(alpha + dt * rate), rbf.front(c * alpha + dt * rate_c)
    assert distance.contour_distance(after, after_c) < 1e-9 * H
    assert distance.contour_distance(after, seg) > 0.05 * H  # and the step did move it


def test_rescale_factor_and_bound():
    assert levelset.rescale_factor(5.0, (0.0, 2.0)) == 0.4
    assert levelset.rescale_factor(0.5, (1.0, 2.0)) == 2.0
    assert levelset.rescale_factor(1.5, (1.0, 2.0)) == 1.0
    assert levelset.rescale_factor(5.0, (0.0, 0.0)) == 1.0  # off
    assert levelset.rescale_factor(0.0, (1.0, 2.0)) == 1.0  # no front
    rbf = rbf20()
    alpha = _two_holes(rbf, steep=25.0)
    h = SimpleNamespace(alpha_max=[], front_gradient_mean=[], front_gradient_max=[],
                        reinitialize_shift=[], reinitialize_shift_mean=[], rescale_factor=[])
    levelset.record_front(rbf, alpha, h)
    settings = SimpleNamespace(reinitialize_every=0, reinitialize_band=(0.0, 0.0),
                               reinitialize_slope=1.0, rescale_band=(0.0, 4.0))
    new, stats = levelset.bound_level_set(rbf, alpha, 1, settings, h)
    c = h.rescale_factor[-1]
    assert 0.1 < c < 0.25 and np.array_equal(new, c * alpha)
    assert abs(stats[0] - 4.0) < 1e-12  # the mean front gradient is put at the cap
    mean, top = rbf.front_gradient(new, refine=2)  # what record_front would find itself
    assert abs(mean / stats[0] - 1) < 1e-12 and abs(top / stats[1] - 1) < 1e-12
    levelset.record_front(rbf, new, h, stats)
    assert h.front_gradient_mean[-1] == stats[0] and h.rescale_factor[-1] == 1.0
    # inside the band: unchanged, the statistics still returned
    same, stats = levelset.bound_level_set(rbf, new, 2, settings, h)
    assert same is new and abs(stats[0] - 4.0) < 1e-12 and h.rescale_factor[-1] == 1.0


def test_stopping_test_ignores_the_jumps_of_refits():
    from dea_fenicsx.design import optimizer

    # HJ steps that no longer change the objective, and re-fits (after iterations 4, 9,
    # 14, ...) that each raise it by 0.5 % (a re-fit that steepens a smeared level set)
    n = 30
    J = [1.0 + 0.005 * (i // 5) for i in range(n)]
    shifts = [1e-4 if i % 5 == 4 else 0.0 for i in range(n)]
    fake = SimpleNamespace(
        settings=SimpleNamespace(window=5, tolerance=1e-4, volume_fraction=0.5,
                                 volume_tolerance=1e-3, maximize=True),
        history=SimpleNamespace(objective=J, reinitialize_shift=shifts,
                                volume_fraction=[0.4] * n),
        connectivity=None)
    fake.stepped_objective = lambda: optimizer.Optimizer.stepped_objective(fake)
    assert np.allclose(fake.stepped_objective(), 1.0, rtol=0, atol=1e-14)
    assert optimizer.Optimizer.converged(fake)
    # the same history without the re-fit marks: every jump is a change and a new best
    fake.history.reinitialize_shift = [0.0] * n
    assert np.array_equal(fake.stepped_objective(), J)
    assert not optimizer.Optimizer.converged(fake)
    # HJ steps that still improve it between the re-fits: no stop either
    fake.history.objective = [1.0 + 0.001 * i for i in range(n)]
    fake.history.reinitialize_shift = shifts
    assert not optimizer.Optimizer.converged(fake)
    # a sawtooth of re-fit drops and HJ recoveries whose peaks no longer rise: stop
    fake.history.objective = [1.0 - 0.01 + 0.0025 * (i % 5) for i in range(n)]
    assert optimizer.Optimizer.converged(fake)


def test_fast_front_statistics_match_the_direct_formulas():
    """The matrix-vector |grad phi| and the FFT-convolution values on the refined grid
    (:meth:`RBFLevelSet.fine_values`) against the (n, N, 2) basis gradient and the
    direct sum at every refined node, on a square and on an anisotropic knot grid."""
    rbf = rbf20()
    alpha = _two_holes(rbf, steep=3.0)
    pts = np.random.default_rng(3).uniform(-0.02, 0.02, (500, 2))
    direct = np.linalg.norm(np.einsum("kjd,j->kd", rbf.gradient_basis(pts), alpha), axis=1)
    assert np.abs(rbf.gradient_norm(alpha, pts) - direct).max() < 1e-11 * direct.max()
    assert np.abs(rbf.gradient_norm(alpha, pts, chunk=1000) - direct).max() < 1e-11 * direct.max()
    slope = np.linalg.norm(np.einsum("kjd,j->kd", rbf.gradient_basis(rbf.knots), alpha), axis=1)
    assert np.abs(rbf.knot_slope(alpha) - slope).max() < 1e-12 * slope.max()
    skew = levelset.RBFLevelSet((-0.02, -0.01, 0.02, 0.01), (16, 6), 2.1e-3)
    beta = np.random.default_rng(5).normal(size=len(skew.knots)) * 1e6
    for ls, coef in ((rbf, alpha), (skew, beta)):
        scale = np.abs(ls.basis(ls.knots) * coef).sum(1).max()  # the sum's magnitude
        for r in (1, 2, 4):
            fx, fy = ls._fine_grid(r)[:2]
            X, Y = np.meshgrid(fx, fy)
            exact = ls.basis(np.column_stack([X.ravel(), Y.ravel()])) @ coef
            fast = ls.fine_values(coef, r)
            assert fast.shape == (len(fy), len(fx))
            assert np.abs(fast.ravel() - exact).max() < 1e-14 * scale
    # the front from the FFT values against marching squares of the direct sums
    for r in (2, 4):
        fx, fy = rbf._fine_grid(r)[:2]
        X, Y = np.meshgrid(fx, fy)
        vals = (rbf.basis(np.column_stack([X.ravel(), Y.ravel()])) @ alpha).reshape(X.shape)
        direct_front = distance.marching_squares(fx, fy, vals)
        fast_front = rbf.front(alpha, r)
        assert len(fast_front) > 20 and abs(len(fast_front) - len(direct_front)) <= 4
        assert distance.contour_distance(fast_front, direct_front) < 1e-12 * H
