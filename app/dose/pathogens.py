"""Pathogens and the dose they need: first-order UV inactivation, S = exp(−k·D), so D = −ln(S)/k.

The library is the maintained table of UV rate constants shipped by ``guv-calcs`` (hundreds of
measurements with their references), plus the seed paper's Ebola Sudan figure.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from app.dose.pathogen_names import resolve_species
from app.exceptions import InputError

if TYPE_CHECKING:
    import pandas

STANDARD_REDUCTIONS_PERCENT = (90.0, 99.0, 99.9, 99.99, 99.999)
"""The disinfection rates offered in the UI (log 1 … log 5)."""
WAVELENGTH_MISMATCH_NM = 10.0
"""A rate constant measured this far from the lamp's wavelength no longer describes that lamp [nm]."""

SEED_PATHOGEN = "Ebola Sudan (seed paper)"
SEED_K_M2_PER_J = 0.0867
"""The seed paper's rate constant for Ebola Sudan [m²/J]."""
SARS_COV_2 = "SARS-CoV-2"
"""The SARS-CoV-2 strains of guv-calcs' "Human coronavirus" rows, as an organism of their own."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Pathogen:
    """A UV rate constant with where it comes from."""

    name: str
    k_m2_per_j: float
    """First-order inactivation rate constant [m²/J]."""
    medium: str
    """surface, liquid or aerosol."""
    wavelength_nm: float
    """Wavelength the constant was measured at [nm]."""
    reference: str
    resistant_percent: float | None = None
    """Two-stage kinetics: the resistant sub-population [%], when the source reports one."""
    measurements: int = 1
    """How many table rows the constant summarises (their median)."""

    def __post_init__(self) -> None:
        check_k(self.k_m2_per_j)

    def warnings_for(self, lamp_wavelength_nm: float) -> list[str]:
        """Caveats when using this constant with a lamp of the given wavelength."""
        out = []
        gap = abs(lamp_wavelength_nm - self.wavelength_nm)
        if gap > WAVELENGTH_MISMATCH_NM:
            out.append(
                f"{self.name}: its k = {self.k_m2_per_j:.4g} m²/J was measured at {self.wavelength_nm:.0f} nm"
                f" but the lamp emits at {lamp_wavelength_nm:.0f} nm ({gap:.0f} nm apart, more than"
                f" {WAVELENGTH_MISMATCH_NM:.0f} nm):"
                " the required dose does not describe this lamp's germicidal effect"
            )
        if self.resistant_percent:
            out.append(
                f"{self.name}: the source reports a resistant fraction of {self.resistant_percent:g} %; first-order"
                " kinetics under-state the dose needed for high reductions"
            )
        return out


K_RANGE_M2_PER_J = (1e-5, 100.0)
"""Rate constants allowed [m²/J]: the library spans 0.001–2.8; outside this range a k is a typo (or a
unit slip) and the dose it gives (0.0 or inf J/m² at the extremes of a float) means nothing."""
REDUCTION_RANGE_PERCENT = (1e-3, 100.0 - 1e-10)
"""Reductions allowed [%]: 0.001 % up to a 10-log (99.99999999 %) and a little beyond; closer to 0 or 100 %
a float cannot tell the survival fraction from 1 or 0."""


def check_k(k_m2_per_j: object) -> float:
    """A rate constant as a float, or InputError naming the bad value and the allowed range."""
    lo, hi = K_RANGE_M2_PER_J
    try:
        k = float(k_m2_per_j)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"k = {k_m2_per_j!r} is not a number: k must be a number in [{lo:g}, {hi:g}] m²/J") from None
    if not (math.isfinite(k) and lo <= k <= hi):
        raise InputError(f"k = {k_m2_per_j} m²/J is not allowed: k must lie in [{lo:g}, {hi:g}] m²/J")
    return k


def survival_fraction(reduction_percent: object) -> float:
    """Reduction [%] in the allowed range → survival fraction S = 1 − percent/100."""
    lo, hi = REDUCTION_RANGE_PERCENT
    try:
        pct = float(reduction_percent)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(
            f"reduction {reduction_percent!r} is not a number: give a percentage in [{lo:g}, {hi:.10f}] %"
        ) from None
    if not (math.isfinite(pct) and lo <= pct <= hi):
        raise InputError(
            f"reduction {reduction_percent} % is not allowed: it must lie in [{lo:g}, {hi:.10f}] % (above 0, below 100)"
        )
    return 1.0 - pct / 100.0


def dose_for_reduction(k_m2_per_j: object, reduction_percent: object) -> float:
    """D = −ln(S)/k [J/m²] for first-order decay S = exp(−k·D); finite and > 0 over the allowed ranges."""
    survival_fraction(reduction_percent)
    pct = float(reduction_percent)  # type: ignore[arg-type]
    return -math.log1p(-pct / 100.0) / check_k(k_m2_per_j)


_TABLE_FILE = ("data", "UVC Inactivation Constants.csv")
"""guv-calcs' table of rate constants, inside its package (what ``InactivationData.get_full()`` reads)."""


def _inactivation_table(pd: ModuleType) -> pandas.DataFrame:
    """guv-calcs' full inactivation table, as ``InactivationData.get_full()`` returns it.

    Read straight from the package's CSV: importing ``guv_calcs`` loads its room model, plotting and
    seaborn (3–5 s of CPU on this machine, the slowest load of a first plan); its loader is the same
    ``read_csv`` and drop of the two index columns. Falls back to the import if the file is not there.
    """
    import importlib.util
    import os

    spec = importlib.util.find_spec("guv_calcs")  # finds the package without importing it
    roots = list(spec.submodule_search_locations or []) if spec is not None else []
    for root in roots:
        path = os.path.join(root, *_TABLE_FILE)
        if os.path.isfile(path):
            return pd.read_csv(path).drop(columns=["Unnamed: 0", "Index"])
    with warnings.catch_warnings():
        # guv-calcs sets a pandas option that pandas 3 deprecates; nothing for our users to act on.
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        from guv_calcs.efficacy.data import InactivationData

        return InactivationData.get_full()


@functools.cache
def pathogen_library() -> dict[str, Pathogen]:
    """All entries by name: one per (species, medium, wavelength) of guv-calcs' table, plus the seed's.

    Each entry is the median k1 of that group's rows (k1 [cm²/mJ] x 0.1 = k [m²/J]), with the
    reference of the row nearest the median.
    """
    import pandas as pd  # imported on first use

    df = _inactivation_table(pd)
    df = df[np.isfinite(df["k1 [cm2/mJ]"].astype(float)) & (df["k1 [cm2/mJ]"].astype(float) > 0)]
    lib: dict[str, Pathogen] = {
        SEED_PATHOGEN: Pathogen(
            name=SEED_PATHOGEN,
            k_m2_per_j=SEED_K_M2_PER_J,
            medium="surface",
            wavelength_nm=254.0,
            reference="Seed paper (UV disinfection with a mobile manipulator): Ebola Sudan, k = 0.0867 m²/J",
        )
    }
    # guv-calcs files SARS-CoV-2 under "Human coronavirus" (with 229E, OC43, NL63): its strains get their own entries.
    strain = pd.Series(df["Strain"]).astype(str)
    sars = pd.DataFrame(df[(df["Species"] == "Human coronavirus") & strain.str.contains("SARS-CoV-2", regex=False)])
    df = pd.concat([df, sars.assign(Species=SARS_COV_2)])
    for (species, medium, wl), group in df.groupby(["Species", "Medium", "wavelength [nm]"]):  # pyright: ignore[reportGeneralTypeIssues]
        k = group["k1 [cm2/mJ]"].astype(float).to_numpy() * 0.1  # pyright: ignore[reportAttributeAccessIssue]
        k_med = float(np.median(k))
        row = group.iloc[int(np.argmin(np.abs(k - k_med)))]
        resistant = row.get("% resistant")
        try:
            resistant_pct = float(resistant) if resistant is not None and str(resistant).strip() else None
        except ValueError:
            resistant_pct = None
        if resistant_pct is not None and not math.isfinite(resistant_pct):
            resistant_pct = None
        name = f"{species} · {str(medium).lower()} · {float(wl):.0f} nm"
        lib[name] = Pathogen(
            name=name,
            k_m2_per_j=k_med,
            medium=str(medium).lower(),
            wavelength_nm=float(wl),
            reference=str(row["Reference"]).strip(),
            resistant_percent=resistant_pct,
            measurements=len(group),
        )
    return lib


def find_pathogen(name: str, *, lamp_wavelength_nm: float | None = None) -> Pathogen:
    """An entry by its exact name, or by organism (preferring surface data at the lamp's wavelength).

    The organism is the species' own name, a common name (``covid``, ``E. coli``, ``MRSA``, ``C. diff``)
    or the words of exactly one species' name; see :func:`app.dose.pathogen_names.resolve_species`.

    Raises:
        InputError: no organism or several fit the name; the message lists them or suggests close names.
    """
    lib = pathogen_library()
    key = name.strip().lower()
    for entry_name, entry in lib.items():
        if entry_name.lower() == key:
            return entry
    species = resolve_species(name, {species_of(n) for n in lib})
    matches = [p for n, p in lib.items() if species_of(n) == species]
    target_wl = 254.0 if lamp_wavelength_nm is None else lamp_wavelength_nm
    return min(matches, key=lambda p: (p.medium != "surface", abs(p.wavelength_nm - target_wl), p.name))


def species_of(entry_name: str) -> str:
    """The organism of a library entry's name ("Escherichia coli · surface · 254 nm" → "Escherichia coli")."""
    return entry_name.split(" · ", maxsplit=1)[0]
