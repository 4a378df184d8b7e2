"""Lamp files at the edge: measured radial-profile CSVs (mW/cm²), IES photometry, the built-in lamps."""

from __future__ import annotations

import re
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from app.dose.lamp import MAX_PROFILE_SPREAD, Lamp, RadialProfile
from app.exceptions import LampFileError

MW_PER_CM2_TO_W_PER_M2 = 10.0
SEED_LAMP = "seed-flashlight"
BUILTIN_LAMPS = (SEED_LAMP,)
_SEED_WAVELENGTH_NM = 365.0


def _read_csv_rows(text: str, source: str) -> tuple[list[str], np.ndarray, list[str]]:
    """(header columns, numeric rows, comment lines) of a CSV with '#' comments."""
    comments, rows, header = [], [], None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            comments.append(line.lstrip("#").strip())
            continue
        cells = [c.strip() for c in line.split(",")]
        if header is None and any(re.search(r"[a-zA-Z]", c) for c in cells):
            header = [c.lower() for c in cells]
            continue
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            raise LampFileError(f"{source}: line {lineno} is not numbers: {line[:60]!r}") from None
    if header is None:
        raise LampFileError(
            f"{source}: no header line; expected columns 'radius_m,irradiance_mw_per_cm2' (optionally 'height_m' first)"
        )
    if not rows:
        raise LampFileError(f"{source}: no data rows under the header {header}")
    widths = {len(r) for r in rows}
    if widths != {len(header)}:
        raise LampFileError(f"{source}: rows have {sorted(widths)} values but the header names {len(header)} columns")
    return header, np.asarray(rows, dtype=np.float64), comments


def _height_from_context(comments: list[str], source: str) -> float:
    for c in comments:
        m = re.search(r"height_m\s*[:=]\s*([0-9.]+)", c)
        if m:
            return float(m.group(1))
    for c in comments:
        m = re.search(r"([0-9]*\.[0-9]+)\s*m\b", c)
        if m:
            return float(m.group(1))
    m = re.search(r"_([0-9]*\.[0-9]+)m", source)
    if m:
        return float(m.group(1))
    raise LampFileError(
        f"{source}: the measuring distance is unknown: add a 'height_m' column or a comment '# height_m = 0.30'"
    )


def lamp_from_profile_csv(text: str, *, name: str, wavelength_nm: float | None = None) -> Lamp:
    """Parse a measured profile CSV: ``radius_m, irradiance_mw_per_cm2`` (+ optional ``height_m``).

    Several heights in one file give a lamp with one profile per height. The wavelength comes from
    the argument, a comment ``# wavelength_nm = 254``, or a "365 nm" in the comments.
    """
    header, rows, comments = _read_csv_rows(text, name)
    try:
        ir = header.index("radius_m")
        ie = header.index("irradiance_mw_per_cm2")
    except ValueError:
        raise LampFileError(f"{name}: columns {header} do not include 'radius_m' and 'irradiance_mw_per_cm2'") from None
    if "height_m" in header:
        heights = rows[:, header.index("height_m")]
    else:
        heights = np.full(rows.shape[0], _height_from_context(comments, name))
    profiles = []
    for h in np.unique(heights):
        sel = rows[heights == h]
        try:
            profiles.append(
                RadialProfile(
                    height_m=float(h),
                    radius_m=sel[:, ir],
                    irradiance_w_per_m2=np.multiply(
                        sel[:, ie],
                        MW_PER_CM2_TO_W_PER_M2,
                        where=np.isfinite(sel[:, ie]) & (np.abs(sel[:, ie]) < 1e300),
                        out=np.full(len(sel), np.inf),
                    ),
                )
            )
        except LampFileError as exc:
            raise LampFileError(f"{name}: {exc}") from None
    if wavelength_nm is None:
        for c in comments:
            m = re.search(r"wavelength_nm\s*[:=]\s*([0-9.]+)", c) or re.search(r"\b([0-9]{3})\s*nm\b", c)
            if m:
                wavelength_nm = float(m.group(1))
                break
    if wavelength_nm is None:
        raise LampFileError(f"{name}: the wavelength is unknown: add a comment '# wavelength_nm = 254'")
    return Lamp(name=name, profiles=tuple(profiles), wavelength_nm=wavelength_nm)


def decay_from_csv(
    text: str, *, source: str, column: str = "irradiance_battery_mw_per_cm2"
) -> tuple[np.ndarray, np.ndarray]:
    """(times [s], relative output) from a discharge CSV, normalised to its first reading."""
    header, rows, _ = _read_csv_rows(text, source)
    if "time_s" not in header or column not in header:
        raise LampFileError(f"{source}: needs columns 'time_s' and {column!r}; has {header}")
    t = rows[:, header.index("time_s")]
    e = rows[:, header.index(column)]
    if not e[0] > 0:
        raise LampFileError(f"{source}: the first reading must be > 0 to normalise the decay; got {e[0]}")
    return t, e / e[0]


def lamp_from_ies(path: Path, *, reference_height_m: float = 0.25, wavelength_nm: float | None = None) -> Lamp:
    """An IES file (read by photompy) as an axially symmetric lamp pointing along its nadir (θ = 0).

    The intensity I(θ) (averaged over the horizontal angles) gives, on a plane perpendicular to the
    axis at distance h, E(r) = I(θ)·cos θ / (h² + r²) with tan θ = r/h — exactly similar in h, so one
    profile at ``reference_height_m`` describes every distance. Intensities are taken in the units
    the file's [_INTENSITYUNITS] states (mW/sr by default for UV files).
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        import photompy

    try:
        ies = photompy.IESFile.read(str(path))
    except Exception as exc:
        raise LampFileError(f"{path}: not a readable IES file ({exc})") from None
    thetas = np.asarray(ies.photometry.thetas, dtype=np.float64)
    values = np.asarray(ies.photometry.values, dtype=np.float64)
    if values.ndim == 1:
        values = values[None, :]
    intensity = values.mean(axis=0)
    kw = {k.upper(): str(v) for k, v in getattr(ies.header, "keywords", {}).items()}
    units = kw.get("_INTENSITYUNITS", "mW/sr").lower()
    to_w = {"mw/sr": 1e-3, "w/sr": 1.0, "uw/sr": 1e-6}.get(units.replace(" ", ""))
    if to_w is None:
        raise LampFileError(f"{path}: intensity units {units!r} unknown; allowed: mW/sr, W/sr, uW/sr")
    if wavelength_nm is None:
        m = re.search(r"([0-9]{3})", kw.get("_RADIATIONTYPE", "") + " " + kw.get("LAMP", ""))
        wavelength_nm = float(m.group(1)) if m else 254.0
    # The profile's radius at the reference height is h·tan θ: keep the cone the profile may describe
    # (MAX_PROFILE_SPREAD, 76°: beyond it a perpendicular plane gets < 1.5 % of the axis' cos³θ share).
    front = np.deg2rad(thetas) <= np.arctan(MAX_PROFILE_SPREAD) + 1e-9
    th = np.deg2rad(thetas[front])
    if th.size < 2:
        raise LampFileError(f"{path}: needs ≥ 2 vertical angles below 90°; has {th.size}")
    radius = reference_height_m * np.tan(th)
    e = intensity[front] * to_w * np.cos(th) ** 3 / reference_height_m**2
    return Lamp(
        name=Path(path).stem,
        profiles=(RadialProfile(height_m=reference_height_m, radius_m=radius, irradiance_w_per_m2=np.maximum(e, 0)),),
        wavelength_nm=wavelength_nm,
    )


def load_lamp(spec: str, *, with_decay: bool = False) -> Lamp:
    """A built-in lamp by name (``seed-flashlight``) or a lamp file (.csv profile or .ies).

    Raises:
        LampFileError: unknown name, missing file, or a file that does not parse.
    """
    if spec == SEED_LAMP:
        data = resources.files("app") / "data"
        lamp = lamp_from_profile_csv(
            (data / "seed_lamp_profile_0.30m.csv").read_text(), name=SEED_LAMP, wavelength_nm=_SEED_WAVELENGTH_NM
        )
        if with_decay:
            t, f = decay_from_csv((data / "seed_lamp_discharge.csv").read_text(), source="seed_lamp_discharge.csv")
            lamp = Lamp(
                name=lamp.name, profiles=lamp.profiles, wavelength_nm=lamp.wavelength_nm, decay_time_s=t, decay_factor=f
            )
        return lamp
    path = Path(spec)
    if not path.is_file():
        raise LampFileError(f"lamp {spec!r} is neither a built-in lamp {list(BUILTIN_LAMPS)} nor an existing file")
    suffix = path.suffix.lower()
    if suffix == ".ies":
        return lamp_from_ies(path)
    if suffix in (".csv", ".txt"):
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise LampFileError(f"{path}: not a text file") from None
        return lamp_from_profile_csv(text, name=path.stem)
    raise LampFileError(f"{path}: unknown lamp file type {suffix!r}; allowed: .csv (radial profile), .ies")


def lamp_to_dict(lamp: Lamp) -> dict[str, object]:
    """A JSON-ready summary of a lamp for reports."""
    return {
        "name": lamp.name,
        "wavelength_nm": lamp.wavelength_nm,
        "profile_heights_m": [p.height_m for p in lamp.profiles],
        "peak_irradiance_w_per_m2": [float(p.irradiance_w_per_m2.max()) for p in lamp.profiles],
        "flux_on_plane_w": lamp.flux_on_plane_w(),
        "decay_curve": lamp.decay_time_s is not None,
    }
