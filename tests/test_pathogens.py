"""Required dose, the pathogen library and wavelength warnings."""

import math

import pytest

from app.dose.pathogens import (
    SEED_PATHOGEN,
    dose_for_reduction,
    find_pathogen,
    pathogen_library,
    survival_fraction,
)
from app.exceptions import InputError


@pytest.mark.parametrize(("percent", "expected"), [(90, 26.6), (99.9, 79.7), (99.999, 132.8)])
def test_seed_paper_ebola_doses(percent: float, expected: float) -> None:
    """Ebola Sudan (k = 0.0867 m²/J) needs the seed paper's 26.6 / 79.7 / 132.8 J/m²."""
    assert dose_for_reduction(0.0867, percent) == pytest.approx(expected, abs=0.05)


def test_first_order_decay_inverts() -> None:
    """exp(−k·D) gives back the survival fraction for any rate in (0, 100)."""
    for pct in (12.5, 50.0, 99.0, 99.99):
        d = dose_for_reduction(0.2, pct)
        assert math.exp(-0.2 * d) == pytest.approx(survival_fraction(pct), rel=1e-12)


@pytest.mark.parametrize("bad", [0, -0.1, "abc", float("nan"), float("inf"), 1e308, 5e-324])
def test_bad_k_names_the_value(bad: object) -> None:
    """K ≤ 0, outside [1e-5, 100] m²/J or not a number is refused with a message naming it and the allowed range."""
    with pytest.raises(InputError, match=r"k = .*\[1e-05, 100\] m²/J"):
        dose_for_reduction(bad, 90)


@pytest.mark.parametrize("bad", [0, 100, -5, 120, "x", 1e-320, 99.99999999999999])
def test_bad_reduction(bad: object) -> None:
    """A reduction outside (0, 100) % is refused."""
    with pytest.raises(InputError, match="reduction"):
        dose_for_reduction(0.1, bad)


def test_library_comes_from_guv_calcs_with_references() -> None:
    """The library holds guv-calcs' measured constants (hundreds) with medium, wavelength and reference."""
    lib = pathogen_library()
    assert len(lib) > 100
    media = {p.medium for p in lib.values()}
    assert {"surface", "liquid", "aerosol"} <= media
    assert all(p.reference for p in lib.values())
    assert lib[SEED_PATHOGEN].k_m2_per_j == 0.0867


def test_staph_aureus_surface_254_is_a_published_order_of_magnitude() -> None:
    """S. aureus on surfaces at 254 nm: k of order 0.01–0.5 m²/J (a few J/m² to tens per log)."""
    p = find_pathogen("Staphylococcus aureus")
    assert p.medium == "surface"
    assert p.wavelength_nm == pytest.approx(254, abs=2)
    assert 0.01 < p.k_m2_per_j < 0.5


def test_unknown_pathogen_suggests_close_names() -> None:
    """A misspelt name is refused with close suggestions."""
    with pytest.raises(InputError, match=r"'Ebloa'.*did you mean 'Ebola Sudan \(seed paper\)'"):
        find_pathogen("Ebloa")


@pytest.mark.parametrize(
    ("name", "species"),
    [
        ("SARS-CoV-2", "SARS-CoV-2"),
        ("covid", "SARS-CoV-2"),
        ("E. coli", "Escherichia coli"),
        ("ecoli", "Escherichia coli"),
        ("MRSA", "Staphylococcus aureus"),
        ("C. diff", "Clostridioides difficile spores"),
        ("staphylococcus AUREUS", "Staphylococcus aureus"),
    ],
)
def test_common_names_find_their_organism(name: str, species: str) -> None:
    """Common names and abbreviations resolve to the organism they stand for."""
    assert find_pathogen(name).name.split(" · ")[0] == species


@pytest.mark.parametrize(("name", "listed"), [("virus", "Vaccinia virus"), ("staph", "Staphylococcus epidermis")])
def test_ambiguous_names_list_the_candidates(name: str, listed: str) -> None:
    """A name that fits several organisms is refused with the candidates, never taken as one of them."""
    with pytest.raises(InputError, match=rf"{name!r} is ambiguous.*{listed}"):
        find_pathogen(name)


def test_sars_cov_2_entries_hold_only_its_strains() -> None:
    """The SARS-CoV-2 entries are built from the SARS-CoV-2 rows of guv-calcs' Human coronavirus."""
    lib = pathogen_library()
    sars = [p for n, p in lib.items() if n.startswith("SARS-CoV-2 · ")]
    assert sars
    assert all(p.measurements >= 1 for p in sars)


def test_wavelength_mismatch_warns() -> None:
    """A 254 nm constant used with the 365 nm flashlight is warned about; at 254 nm it is not."""
    p = find_pathogen(SEED_PATHOGEN)
    assert any("365 nm" in w for w in p.warnings_for(365.0))
    assert not [w for w in p.warnings_for(254.0) if "nm apart" in w]
