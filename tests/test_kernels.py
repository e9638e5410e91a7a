"""Kernel normalisation, gradient consistency and antisymmetry (Koschier et al. 2019)."""

import numpy as np
import warp as wp

from sphbench.core.kernels_sph import cohesion_c, cubic_grad, cubic_w, spiky_grad

H = 0.2


@wp.kernel
def _eval(
    x: wp.array(dtype=wp.vec3),
    h: float,
    w: wp.array(dtype=float),
    gc: wp.array(dtype=wp.vec3),
    gs: wp.array(dtype=wp.vec3),
    c: wp.array(dtype=float),
):
    i = wp.tid()
    r = wp.length(x[i])
    w[i] = cubic_w(r, h)
    gc[i] = cubic_grad(x[i], h)
    gs[i] = spiky_grad(x[i], h)
    c[i] = cohesion_c(r, h)


def evaluate(points: np.ndarray):
    n = len(points)
    x = wp.array(points.astype(np.float32), dtype=wp.vec3, device="cpu")
    outs = [
        wp.zeros(n, dtype=float, device="cpu"),
        wp.zeros(n, dtype=wp.vec3, device="cpu"),
        wp.zeros(n, dtype=wp.vec3, device="cpu"),
        wp.zeros(n, dtype=float, device="cpu"),
    ]
    wp.launch(_eval, n, inputs=[x, H], outputs=outs, device="cpu")
    return [o.numpy().astype(np.float64) for o in outs]


def grid(spacing: float) -> np.ndarray:
    k = np.arange(-H, H + 1e-9, spacing)
    g = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    return g


def test_cubic_spline_integrates_to_one():
    s = H / 40
    pts = grid(s) + 0.5 * s * 0.0
    w, *_ = evaluate(pts)
    assert abs(w.sum() * s**3 - 1.0) < 2e-3


def test_gradients_reproduce_the_identity():
    # sum_j V_j (x_j - x_i) (x) gradW_ij = I in the continuum limit, for both gradient kernels
    s = H / 40
    pts = grid(s)
    _, gc, gs, _ = evaluate(pts)
    for g in (gc, gs):
        # x_ij = x_i - x_j = -pts (x_i at the origin), grad wrt x_i
        m = np.einsum("ni,nj->ij", pts, g) * s**3  # sum (x_j - x_i)_i gradW(x_i - x_j)_j with x_j = pts
        assert np.allclose(-m, np.eye(3), atol=1e-2)


def test_gradients_are_antisymmetric_and_vanish_at_zero():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-H, H, size=(200, 3))
    _, gc, gs, _ = evaluate(np.concatenate([pts, -pts, np.zeros((1, 3))]))
    n = len(pts)
    assert np.allclose(gc[:n], -gc[n : 2 * n], atol=1e-6 * np.abs(gc).max())
    assert np.allclose(gs[:n], -gs[n : 2 * n], atol=1e-6 * np.abs(gs).max())
    assert np.all(gc[-1] == 0) and np.all(gs[-1] == 0)
    # gradW(x_i - x_j) points from i towards j, i.e. along -x_ij
    inside = np.linalg.norm(pts, axis=1) < H
    assert np.all(np.einsum("ni,ni->n", gc[:n][inside], pts[inside]) <= 0)


def test_kernel_support_and_cohesion_sign():
    pts = np.array([[H * 1.01, 0, 0], [H * 0.1, 0, 0], [H * 0.8, 0, 0]])
    w, gc, gs, c = evaluate(pts)
    assert w[0] == 0 and np.all(gc[0] == 0) and np.all(gs[0] == 0) and c[0] == 0
    assert c[1] < 0 < c[2]  # repulsive at short range, attractive further out (Akinci 2013)
