import numpy as np
import pytest

from radiomap.scene.materials import EPS0, ITU_MATERIALS, Material, get_material


def test_itu_values_at_28ghz():
    # ITU-R P.2040-2 Table 3: concrete a=5.24, c=0.0462, d=0.7822
    c = ITU_MATERIALS["concrete"]
    f = 28e9
    assert c.relative_permittivity(f) == pytest.approx(5.24)
    assert c.conductivity(f) == pytest.approx(0.0462 * 28 ** 0.7822)
    eta = c.complex_permittivity(f)
    assert eta.imag == pytest.approx(-0.0462 * 28 ** 0.7822 / (EPS0 * 2 * np.pi * f))
    # the 17.98 sigma / f_GHz rule of thumb
    assert -eta.imag == pytest.approx(17.98 * c.conductivity(f) / 28, rel=1e-3)


def test_required_materials_present_and_lookup():
    for name in ("concrete", "brick", "glass", "wood", "metal"):
        assert get_material(name).name == name
        assert get_material("itu_" + name).name == name
    custom = {"mine": Material("mine", 4.0, 0.0, 0.1, 0.0)}
    assert get_material("mine", custom).a == 4.0
    with pytest.raises(ValueError, match="unknown material 'unobtainium'"):
        get_material("unobtainium")


def test_bad_material_values():
    with pytest.raises(ValueError, match="must be > 0"):
        Material("x", a=-1.0)
    with pytest.raises(ValueError, match="finite"):
        Material("x", a=float("nan"))
    with pytest.raises(ValueError, match="freq_hz"):
        ITU_MATERIALS["brick"].complex_permittivity(0.0)


def test_dict_round_trip():
    m = ITU_MATERIALS["glass"]
    assert Material.from_dict(m.to_dict()) == m
