"""Pathogens and the dose they need: first-order UV inactivation, S = exp(−k·D), so D = −ln(S)/k.

The library is the maintained table of UV rate constants shipped by ``guv-calcs`` (hundreds of
measurements with their references), plus the seed paper's Ebola Sudan figure.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import warnings

import numpy as np

from app.exceptions import InputError

STANDARD_REDUCTIONS_PERCENT = (90.0, 99.0, 99.9, 99.99, 99.999)
"""The disinfection rates offered in the UI (log 1 … log 5)."""
WAVELENGTH_MISMATCH_NM = 10.0
"""A rate constant measured this far from the lamp's wavelength no longer describes that lamp [nm]."""

SEED_PATHOGEN = "Ebola Sudan (seed paper)"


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


def check_k(k_m2_per_j: object) -> float:
    """A rate constant as a float, or InputError naming the bad value."""
    try:
        k = float(k_m2_per_j)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"k = {k_m2_per_j!r} is not a number: k must be a number > 0 m²/J") from None
    if not (math.isfinite(k) and k > 0):
        raise InputError(f"k = {k_m2_per_j} m²/J is not allowed: k must be a finite number > 0 m²/J")
    return k


def survival_fraction(reduction_percent: object) -> float:
    """Reduction [%] in (0, 100) → survival fraction S = 1 − percent/100."""
    try:
        pct = float(reduction_percent)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"reduction {reduction_percent!r} is not a number: give a percentage in (0, 100)") from None
    if not (math.isfinite(pct) and 0.0 < pct < 100.0):
        raise InputError(f"reduction {reduction_percent} % is not allowed: it must lie strictly between 0 and 100 %")
    return 1.0 - pct / 100.0


def dose_for_reduction(k_m2_per_j: object, reduction_percent: object) -> float:
    """D = −ln(S)/k [J/m²] for first-order decay S = exp(−k·D)."""
    return -math.log(survival_fraction(reduction_percent)) / check_k(k_m2_per_j)


@functools.cache
def pathogen_library() -> dict[str, Pathogen]:
    """All entries by name: one per (species, medium, wavelength) of guv-calcs' table, plus the seed's.

    Each entry is the median k1 of that group's rows (k1 [cm²/mJ] x 0.1 = k [m²/J]), with the
    reference of the row nearest the median.
    """
    with warnings.catch_warnings():
        # guv-calcs sets a pandas option that pandas 3 deprecates; nothing for our users to act on.
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        from guv_calcs.efficacy.data import InactivationData  # pandas-heavy: imported on first use

        df = InactivationData.get_full()
    df = df[np.isfinite(df["k1 [cm2/mJ]"].astype(float)) & (df["k1 [cm2/mJ]"].astype(float) > 0)]
    lib: dict[str, Pathogen] = {
        SEED_PATHOGEN: Pathogen(
            name=SEED_PATHOGEN,
            k_m2_per_j=0.0867,
            medium="surface",
            wavelength_nm=254.0,
            reference="Seed paper (UV disinfection with a mobile manipulator): Ebola Sudan, k = 0.0867 m²/J",
        )
    }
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
    """An entry by exact name, or by species (preferring surface data at the lamp's wavelength).

    Raises:
        InputError: no entry matches; the message suggests close names.
    """
    lib = pathogen_library()
    key = name.strip().lower()
    for entry_name, entry in lib.items():
        if entry_name.lower() == key:
            return entry
    matches = [p for p in lib.values() if key and key in p.name.lower()]
    if matches:
        target_wl = 254.0 if lamp_wavelength_nm is None else lamp_wavelength_nm
        return min(matches, key=lambda p: (p.medium != "surface", abs(p.wavelength_nm - target_wl), p.name))
    close = difflib.get_close_matches(name, list(lib), n=3, cutoff=0.4)
    species = sorted({n.split(" · ")[0] for n in lib})
    close += [s for s in difflib.get_close_matches(name, species, n=3, cutoff=0.5) if s not in close]
    hint = f"; did you mean {', '.join(repr(c) for c in close[:4])}?" if close else "; use --k for a custom constant"
    raise InputError(f"unknown pathogen {name!r} (the library has {len(lib)} entries){hint}")
