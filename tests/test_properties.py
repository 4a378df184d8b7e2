"""Property-based tests of the parsers (issue 16): any input gives valid values or the project's own error.

Never another exception, never a hang (hypothesis' deadline), never a partial cloud.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli import _parse_base, parse_corners
from app.dose.pathogens import find_pathogen, pathogen_library
from app.exceptions import CloudError, UvAppError
from app.formats.lamp_files import lamp_from_profile_csv
from app.planning.region import make_region
from app.sensors.stream import SensorStreamDecoder, StreamSettings, parse_numbers
from app.world.cloud_io import load_cloud

FAST = settings(max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.too_slow])

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-5, max_value=5),
    st.sampled_from(["nan", "inf", "-inf", "1e308", "5e-324", "0", "-0", "", "x", "1,2"]),
)
tokens = numbers.map(str)


@FAST
@given(st.lists(st.tuples(tokens, tokens, tokens), max_size=7), st.sampled_from([" ", ";", "  "]))
def test_corners_parse_to_a_region_or_an_app_error(corners: list[tuple[str, str, str]], sep: str) -> None:
    """Corner text gives finite (P ≥ 3, 3) corners and a region, or a UvAppError."""
    text = sep.join(",".join(c) for c in corners)
    try:
        c = parse_corners(text)
        assert c.ndim == 2
        assert c.shape[1] == 3
        assert c.shape[0] >= 3
        assert np.all(np.isfinite(c))
        region = make_region(c)
        assert math.isfinite(region.area_m2)
        assert region.area_m2 > 0
    except UvAppError:
        pass


@FAST
@given(st.lists(tokens, max_size=5), st.sampled_from([" ", ",", ", "]))
def test_base_pose_parses_to_finite_values_or_an_app_error(values: list[str], sep: str) -> None:
    """`--base` text gives three finite numbers or a UvAppError (NaN and inf included: they hung the arm solver)."""
    try:
        pose = _parse_base(sep.join(values))
        assert pose is not None
        assert len(pose) == 3
        assert all(math.isfinite(v) for v in pose)
    except UvAppError:
        pass


@FAST
@given(
    st.lists(st.tuples(numbers, numbers), min_size=0, max_size=12),
    st.sampled_from(["# height_m = 0.30\n", "", "# height_m = 0\n", "# height_m = 1e9\n"]),
)
def test_lamp_csv_gives_a_usable_lamp_or_an_app_error(rows: list[tuple[object, object]], head: str) -> None:
    """A profile CSV gives a lamp whose footprint is finite and ≤ 4 m, or a UvAppError (never a memory error)."""
    text = head + "radius_m,irradiance_mw_per_cm2\n" + "".join(f"{r},{e}\n" for r, e in rows)
    try:
        lamp = lamp_from_profile_csv(text, name="fuzz.csv", wavelength_nm=254.0)
    except UvAppError:
        return
    r = lamp.footprint_radius_m(0.3)
    assert math.isfinite(r)
    assert 0 < r <= 4.0
    e = lamp.perpendicular_irradiance_w_per_m2(np.linspace(0, r, 5), np.full(5, 0.3))
    assert np.all(np.isfinite(e))
    assert np.all(e >= 0)


_CLOUD_POINTS = 300
_CLOUD_DIR = Path(tempfile.mkdtemp(prefix="uvbot-cloud-props-"))


def _valid_cloud_bytes() -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.uniform(-1, 1, (_CLOUD_POINTS, 3))))
    out = {}
    for name, ascii_ in (("bin.ply", False), ("ascii.ply", True), ("bin.pcd", False), ("ascii.pcd", True)):
        path = _CLOUD_DIR / name
        assert o3d.io.write_point_cloud(path, pc, write_ascii=ascii_)
        out[name] = path.read_bytes()
    return out


VALID_CLOUDS = _valid_cloud_bytes()


def _load(name: str, data: bytes) -> int | None:
    """Points loaded from ``data`` written as a ``name`` file; None for a CloudError."""
    path = Path(tempfile.mkdtemp(dir=_CLOUD_DIR)) / name
    path.write_bytes(data)
    try:
        cloud = load_cloud(path)
    except CloudError:
        return None
    assert np.all(np.isfinite(cloud.points_m))
    return len(cloud)


@FAST
@given(st.sampled_from(sorted(VALID_CLOUDS)), st.data())
def test_truncated_cloud_files_are_refused(name: str, data: st.DataObject) -> None:
    """A PCD or PLY cut anywhere (even one byte short) is refused: never a partial cloud."""
    full = VALID_CLOUDS[name]
    cut = data.draw(st.integers(min_value=0, max_value=len(full) - 1))
    assert _load(name, full[:cut]) is None


@FAST
@given(st.sampled_from(sorted(VALID_CLOUDS)), st.data())
def test_byte_flips_give_the_whole_cloud_or_an_error(name: str, data: st.DataObject) -> None:
    """A PCD or PLY with one byte changed loads whole (one point may become a dropped NaN) or is refused."""
    full = bytearray(VALID_CLOUDS[name])
    at = data.draw(st.integers(min_value=0, max_value=len(full) - 1))
    full[at] = data.draw(st.integers(min_value=0, max_value=255))
    n = _load(name, bytes(full))
    assert n is None or _CLOUD_POINTS - 1 <= n <= _CLOUD_POINTS


def test_the_valid_clouds_load_whole() -> None:
    """The unmodified files load every point (the baseline of the two properties above)."""
    for name, data in VALID_CLOUDS.items():
        assert _load(name, data) == _CLOUD_POINTS


serial_bytes = st.one_of(
    st.binary(max_size=300),
    st.lists(st.lists(numbers, max_size=17).map(lambda v: ", ".join(map(str, v))), max_size=8).map(
        lambda lines: ("\r\n".join(lines) + "\r\n").encode()
    ),
)


@FAST
@given(st.lists(serial_bytes, max_size=6), st.sampled_from(["dose", "irradiance"]))
def test_serial_lines_give_finite_doses(chunks: list[bytes], mode: str) -> None:
    """Any byte stream decodes to finite, non-negative doses and counts, never an exception."""
    for chunk in chunks:
        for line in chunk.splitlines():
            values = parse_numbers(line)
            assert values is None or all(math.isfinite(v) and v >= 0 for v in values)
    dec = SensorStreamDecoder(StreamSettings(count=15, mode=mode))
    for i, chunk in enumerate(chunks):
        dec.feed(chunk, 0.015 * i)
    assert np.all(np.isfinite(dec.dose_j_per_m2))
    assert np.all(dec.dose_j_per_m2 >= 0)
    assert dec.lines_ok >= 0
    assert dec.lines_bad >= 0


names = st.one_of(
    st.text(max_size=30),
    st.sampled_from(sorted(pathogen_library())),
    st.sampled_from(["covid", "SARS-CoV-2", "E. coli", "ecoli", "MRSA", "C. diff", "Ebloa", "virus", "staph", "a"]),
)


@settings(max_examples=300, deadline=2000)
@given(names)
def test_pathogen_names_resolve_or_are_refused(name: str) -> None:
    """A name gives one library entry whose words it names, or an InputError: never a silent substring."""
    try:
        p = find_pathogen(name)
    except UvAppError:
        return
    assert p.name in pathogen_library()
    assert math.isfinite(p.k_m2_per_j)
    assert p.k_m2_per_j > 0


@pytest.mark.parametrize("name", ["virus", "a", "staph", "aureus", "coronavirus"])
def test_names_fitting_several_organisms_are_refused(name: str) -> None:
    """The issue's substrings never pick one organism silently."""
    with pytest.raises(UvAppError, match=r"ambiguous|did you mean|unknown"):
        find_pathogen(name)
