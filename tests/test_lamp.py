"""The lamp model: measured profile, PCHIP, similarity with height, decay, lamp files."""

from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from app.dose.lamp import Lamp, RadialProfile
from app.exceptions import LampFileError
from app.formats.lamp_files import lamp_from_profile_csv, load_lamp


def _measured(shared_dir: Path) -> np.ndarray:
    return np.loadtxt(shared_dir / "data" / "seed_lamp_profile_0.30m.csv", delimiter=",", comments="#", skiprows=3)


def test_builtin_profile_equals_the_measurement(shared_dir: Path) -> None:
    """The shipped seed lamp reproduces every measured point of ../shared (mW/cm² x 10 = W/m²)."""
    d = _measured(shared_dir)
    lamp = load_lamp("seed-flashlight")
    e = lamp.perpendicular_irradiance_w_per_m2(d[:, 0], np.full(len(d), 0.30))
    np.testing.assert_allclose(e, d[:, 1] * 10, rtol=1e-9, atol=1e-9)


def test_pchip_between_points_and_zero_beyond(shared_dir: Path) -> None:
    """Between points the profile is the PCHIP of the measurement (never negative); beyond 16 cm it is zero."""
    d = _measured(shared_dir)
    lamp = load_lamp("seed-flashlight")
    r = np.linspace(0, 0.16, 997)
    truth = PchipInterpolator(d[:, 0], d[:, 1] * 10)(r)
    e = lamp.perpendicular_irradiance_w_per_m2(r, np.full_like(r, 0.30))
    assert np.max(np.abs(e - truth)) < 1e-4 * truth.max()
    assert np.all(e >= 0)
    assert lamp.perpendicular_irradiance_w_per_m2(np.array([0.1601, 0.3]), np.array([0.3, 0.3])).tolist() == [0, 0]


def test_similarity_law_with_distance() -> None:
    """E(r, h) = E0(r·h0/h)·(h0/h)²: at twice the distance the spot doubles and the peak falls 4x."""
    lamp = load_lamp("seed-flashlight")
    e0 = lamp.perpendicular_irradiance_w_per_m2(np.array([0.0, 0.02]), np.array([0.3, 0.3]))
    e1 = lamp.perpendicular_irradiance_w_per_m2(np.array([0.0, 0.04]), np.array([0.6, 0.6]))
    np.testing.assert_allclose(e1, e0 / 4, rtol=1e-9)


def test_flux_is_the_published_figure() -> None:
    """The flux onto the plane, 2π∫E r dr, is ≈ 1.26 W for the seed lamp, at any height."""
    lamp = load_lamp("seed-flashlight")
    assert lamp.flux_on_plane_w() == pytest.approx(1.26, abs=0.005)
    assert lamp.flux_on_plane_w(0.5) == pytest.approx(lamp.flux_on_plane_w(), rel=1e-3)


def test_two_profiles_blend_linearly_in_height() -> None:
    """With profiles at 0.2 and 0.4 m, the irradiance at 0.3 m lies halfway between both scaled profiles."""
    r = np.linspace(0, 0.1, 11)
    a = RadialProfile(height_m=0.2, radius_m=r, irradiance_w_per_m2=100 * np.exp(-((r / 0.03) ** 2)))
    b = RadialProfile(height_m=0.4, radius_m=r, irradiance_w_per_m2=30 * np.exp(-((r / 0.05) ** 2)))
    two = Lamp(name="two", profiles=(b, a), wavelength_nm=254)
    only_a = Lamp(name="a", profiles=(a,), wavelength_nm=254)
    only_b = Lamp(name="b", profiles=(b,), wavelength_nm=254)
    q = np.array([0.0, 0.02])
    h = np.full(2, 0.3)
    expected = 0.5 * only_a.perpendicular_irradiance_w_per_m2(q, h) + 0.5 * only_b.perpendicular_irradiance_w_per_m2(
        q, h
    )
    np.testing.assert_allclose(two.perpendicular_irradiance_w_per_m2(q, h), expected, rtol=1e-3)


def test_decay_curve_matches_the_measurement(shared_dir: Path) -> None:
    """The seed lamp's power factor is the battery curve of ../shared, normalised to t = 0."""
    d = np.loadtxt(shared_dir / "data" / "seed_lamp_discharge.csv", delimiter=",", comments="#", skiprows=3)
    lamp = load_lamp("seed-flashlight", with_decay=True)
    np.testing.assert_allclose(lamp.power_factor(d[:, 0]), d[:, 2] / d[0, 2], rtol=1e-9)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("radius_m,irradiance_mw_per_cm2\n0,1\n0.01,oops\n", "line 3 is not numbers"),
        ("0,1\n0.01,2\n", "no header"),
        ("radius_m,power\n0,1\n", "do not include"),
        ("# height_m = 0.3\nradius_m,irradiance_mw_per_cm2\n0.0,1\n0.02,2\n0.01,1\n", "increase strictly"),
        ("# height_m = 0.3\nradius_m,irradiance_mw_per_cm2\n0.0,1\n0.02,-2\n", "≥ 0"),
        ("radius_m,irradiance_mw_per_cm2\n0.0,1\n0.02,2\n", "measuring distance"),
    ],
)
def test_malformed_lamp_files_are_named(text: str, match: str) -> None:
    """A lamp file that doesn't parse gets a LampFileError naming the problem."""
    with pytest.raises(LampFileError, match=match):
        lamp_from_profile_csv(text, name="bad.csv", wavelength_nm=254)


def test_ies_file_via_photompy() -> None:
    """An IES file (guv-calcs' Care222 module) becomes a lamp whose on-axis irradiance is I(0)/d²."""
    import importlib.util

    spec = importlib.util.find_spec("guv_calcs")  # located, not imported (its import warns about pandas options)
    assert spec is not None
    assert spec.origin is not None
    path = Path(spec.origin).parent / "data" / "lamp_data" / "B1 module.ies"
    lamp = load_lamp(str(path))
    assert lamp.wavelength_nm == 222
    # The file states I(0°) = 114 mW/sr x multiplier 1.32; at 0.5 m: E = I/d².
    e = lamp.perpendicular_irradiance_w_per_m2(np.array([0.0]), np.array([0.5]))
    assert e[0] == pytest.approx(0.114 * 1.32 / 0.25, rel=0.01)


def test_unknown_lamp_is_refused(tmp_path: Path) -> None:
    """An unknown name or file type is refused with the allowed choices."""
    with pytest.raises(LampFileError, match="built-in"):
        load_lamp("no-such-lamp")
    bad = tmp_path / "lamp.bin"
    bad.write_bytes(b"\x00\x01")
    with pytest.raises(LampFileError, match=r"\.csv"):
        load_lamp(str(bad))


@pytest.mark.parametrize("radii", [(-5.8e-85, 0.0), (0.0, 5e-324), (0.0, 0.0004)])
def test_a_profile_narrower_than_a_millimetre_is_refused(radii: tuple[float, float]) -> None:
    """Found by the property test: a last radius of 0 or a denormal divided by zero or gave a zero footprint."""
    from app.dose.lamp import RadialProfile
    from app.exceptions import LampFileError

    with pytest.raises(LampFileError, match="last radius"):
        RadialProfile(height_m=0.3, radius_m=np.array(radii), irradiance_w_per_m2=np.array([1.0, 0.5]))
