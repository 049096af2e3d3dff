"""Energy of diffuse scattering: a plane wave (a far BS) on a large tiled plate. The power scattered diffusely
(summed over a hemisphere of receivers) is S^2 Gamma^2 times the power incident on the plate, the power reflected
specularly (summed over a plane the reflected beam crosses) (1 - S^2) Gamma^2 times it: together Gamma^2, the
Fresnel share, as the model says (radiomap.tracing.diffuse, Sionna RT's EM primer)."""
import numpy as np
import pytest

import radiomap as rm
from radiomap.constants import SPEED_OF_LIGHT
from radiomap.scene.materials import Material

F = 28e9
LAM = SPEED_OF_LIGHT / F
HALF = 10.0  # the plate is 20 m x 20 m at z = 0
D_BS = 3000.0
THETA_I = np.deg2rad(40.0)
S = 0.5


def _scene(mat: Material, ues: np.ndarray) -> rm.Scene:
    sc = rm.Scene(name="plate", frequency_hz=F)
    sc.add_material(mat)
    v = np.array([[-HALF, -HALF, 0], [HALF, -HALF, 0], [HALF, HALF, 0], [-HALF, HALF, 0]], float)
    sc.add_mesh("plate", (v, np.array([[0, 1, 2], [0, 2, 3]])), mat.name)
    sc.add_base_station((-D_BS * np.sin(THETA_I), 0.0, D_BS * np.cos(THETA_I)))
    sc.add_trajectory(ues)
    return sc


def _density(gain: np.ndarray) -> np.ndarray:
    """Power density [1/m^2 per unit transmit power] of a path of gain g: |g|^2 = density * lambda^2 / (4 pi)."""
    return np.abs(gain) ** 2 * 4 * np.pi / LAM ** 2


def _incident_and_gamma2(mat: Material, bs: np.ndarray) -> tuple[float, float]:
    """Power incident on the plate (exact sum over the plate, 0.1 m cells) and Gamma^2 for vertical polarisation."""
    g = (np.arange(200) + 0.5) * 0.1 - HALF
    x, y = np.meshgrid(g, g)
    p = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    d = np.linalg.norm(p - bs, axis=1)
    inc = float(np.sum(bs[2] / d / (4 * np.pi * d ** 2)) * 0.01)
    eta = mat.complex_permittivity(F)
    c = np.cos(THETA_I)
    root = np.sqrt(eta - (1 - c * c))
    r_tm = (eta * c - root) / (eta * c + root)  # vertical polarisation in the x-z plane of incidence is TM
    return inc, float(abs(r_tm) ** 2)


@pytest.mark.parametrize("pattern,alpha", [("lambertian", 1), ("directive", 3)])
def test_diffuse_plus_specular_power_of_a_plane_wave_on_a_tiled_plate(pattern, alpha):
    mat = Material("rough", 5.24, 0.0, 0.0462, 0.7822, scattering_coefficient=S, scattering_pattern=pattern,
                   scattering_alpha_r=alpha)
    # diffuse: equal-area (Fibonacci) receivers on a hemisphere of radius r around the plate
    n, r = 2000, 2000.0
    z = (np.arange(n) + 0.5) / n
    phi = np.arange(n) * np.pi * (3 - np.sqrt(5))
    ues = r * np.column_stack([np.sqrt(1 - z ** 2) * np.cos(phi), np.sqrt(1 - z ** 2) * np.sin(phi), z])
    sc = _scene(mat, ues)
    p = rm.tracing.trace(sc, max_order=1, include_los=False, diffuse_tile_m=2.0, progress=False)
    dif = np.any(p.kinds == 1, axis=1)
    assert dif.sum() == 100 * n  # every tile seen from every receiver
    p_diffuse = float(np.sum(_density(p.gain[dif]))) * 2 * np.pi * r ** 2 / n
    inc, g2 = _incident_and_gamma2(mat, sc.bs_positions[0])
    assert p_diffuse == pytest.approx(S ** 2 * g2 * inc, rel=0.005)  # measured: 1.0000 (Lambertian), 1.0002
    # specular: the reflected beam crossing the plane z = h, sampled on 0.2 m cells
    h = 30.0
    k = 1 + h / (D_BS * np.cos(THETA_I))  # the beam from the BS's image widens by this factor up to z = h
    cx = D_BS * np.sin(THETA_I) * (k - 1)
    cell = 0.2
    gx = np.arange(cx - HALF * k - 1, cx + HALF * k + 1, cell) + cell / 2
    gy = np.arange(-HALF * k - 1, HALF * k + 1, cell) + cell / 2
    x, y = np.meshgrid(gx, gy)
    rx = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, h)])
    q = rm.tracing.trace(_scene(mat, rx), max_order=1, include_los=False, diffuse=False, progress=False)
    assert np.all(q.order == 1) and len(q) > 0.9 * (2 * HALF * k / cell) ** 2
    up = np.abs(np.sin(q.aoa[:, 1]))  # the beam's angle to the plane's normal
    p_specular = float(np.sum(_density(q.gain) * up)) * cell ** 2
    assert p_specular == pytest.approx((1 - S ** 2) * g2 * inc, rel=0.02)  # measured: 0.994 (the grid's edges)
    assert p_diffuse + p_specular == pytest.approx(g2 * inc, rel=0.01)
