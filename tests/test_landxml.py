"""LandXML 1.2 alignments: exact round trip of the built-ins, another tool's file in US survey feet
with azimuths in decimal degrees, refused DTDs, errors that name the line."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import fresnel

from core.interfaces import ConfigError
from core.trajectory.alignment import Alignment
from core.trajectory.landxml import US_SURVEY_FOOT_M, LandXMLError, read_landxml, write_landxml
from core.trajectory.shapes import _eight, _kidney, _oval

BUILTINS = {"oval": _oval, "eight": _eight, "kidney": _kidney}


def _pieces(name):
    pieces = BUILTINS[name]()
    start = (pieces[0].x0, pieces[0].y0, pieces[0].th0)
    return start, tuple((p.kind, p.length, p.k0, p.k1) for p in pieces)


@pytest.mark.parametrize("origin", [(0.0, 0.0), (512345.678, 5212345.432)])
@pytest.mark.parametrize("name", list(BUILTINS))
def test_round_trip_is_exact(tmp_path, name, origin):
    start, specs = _pieces(name)
    path = tmp_path / f"{name}.xml"
    write_landxml(path, name, start, specs, origin=origin)
    got = read_landxml(path)
    assert got.name == name and got.metres_per_unit == 1.0 and got.direction_convention == "ccw-from-north"
    assert [s[0] for s in got.specs] == [s[0] for s in specs]
    for (_k, L, k0, k1), (_kt, Lt, k0t, k1t) in zip(got.specs, specs):
        assert L == Lt and abs(k0 - k0t) < 1e-12 and abs(k1 - k1t) < 1e-12
    assert got.alignment.closed
    # Every coordinate along the path, absolute, to 1e-9 m.
    want = Alignment(start, specs, origin_e_m=origin[0], origin_n_m=origin[1])
    s = np.linspace(0.0, want.length_m, 997)
    x0, y0, th0, _ = want.evaluate(s)
    x1, y1, th1, _ = got.alignment.evaluate(s)
    de = (got.origin[0] - origin[0]) + (x1 - x0)
    dn = (got.origin[1] - origin[1]) + (y1 - y0)
    assert np.max(np.abs(de)) < 1e-9 and np.max(np.abs(dn)) < 1e-9
    dth = (th1 - th0 + np.pi) % (2.0 * np.pi) - np.pi  # the closed path wraps at its end
    assert np.max(np.abs(dth)) < 1e-12


FT = US_SURVEY_FOOT_M
R_CURVE_FT, L_SPIRAL_FT, R_SPIRAL_FT = 50.0, 50.0, 100.0


def _spiral_end_ft():
    """End of a right-turning clothoid from INF to 100 ft over 50 ft, starting at N 1150, E 2150
    heading east (Fresnel integrals; scipy returns S first)."""
    a = math.sqrt(R_SPIRAL_FT * L_SPIRAL_FT)
    S, C = fresnel(L_SPIRAL_FT / (a * math.sqrt(math.pi)))
    x, y = a * math.sqrt(math.pi) * C, a * math.sqrt(math.pi) * S
    tau = L_SPIRAL_FT / (2.0 * R_SPIRAL_FT)
    pi_x = x - y / math.tan(tau)  # the end tangent meets the start tangent here
    return (1150.0 - y, 2150.0 + x), (1150.0, 2150.0 + pi_x), tau


def _other_tool_file(curve_radius=True) -> str:
    (n_end, e_end), (n_pi, e_pi), tau = _spiral_end_ft()
    quarter = math.pi * R_CURVE_FT / 2.0
    radius = f' radius="{R_CURVE_FT:.6f}"' if curve_radius else ""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2" date="2024-05-02">
  <Units>
    <Imperial areaUnit="squareFoot" linearUnit="USSurveyFoot" volumeUnit="cubicYard"
      temperatureUnit="fahrenheit" pressureUnit="inHG" angularUnit="decimal degrees"
      directionUnit="decimal degrees"/>
  </Units>
  <Project name="lab"/>
  <Alignments name="site">
    <Alignment name="Haul road" length="{228.5398 + L_SPIRAL_FT:.4f}" staStart="1000.000000">
      <CoordGeom>
        <Line dir="0.000000" length="100.000000" staStart="1000.000000">
          <Start>1000.000000 2000.000000</Start>
          <End>1100.000000 2000.000000</End>
        </Line>
        <Curve rot="cw" crvType="arc"{radius} length="{quarter:.6f}" dirStart="0.000000" dirEnd="90.000000"
          staStart="1100.000000">
          <Start>1100.000000 2000.000000</Start>
          <Center>1100.000000 2050.000000</Center>
          <End>1150.000000 2050.000000</End>
        </Curve>
        <Line dir="90.000000" length="100.000000" staStart="{1100.0 + quarter:.6f}">
          <Start>1150.000000 2050.000000</Start>
          <End>1150.000000 2150.000000</End>
        </Line>
        <Spiral rot="cw" spiType="clothoid" length="{L_SPIRAL_FT:.6f}" radiusStart="INF"
          radiusEnd="{R_SPIRAL_FT:.6f}" dirStart="90.000000" dirEnd="{90.0 + math.degrees(tau):.6f}"
          staStart="{1200.0 + quarter:.6f}">
          <Start>1150.000000 2150.000000</Start>
          <PI>{n_pi:.6f} {e_pi:.6f}</PI>
          <End>{n_end:.6f} {e_end:.6f}</End>
        </Spiral>
      </CoordGeom>
    </Alignment>
  </Alignments>
</LandXML>
"""


def test_another_tools_file_in_survey_feet(tmp_path):
    path = tmp_path / "road.xml"
    path.write_text(_other_tool_file())
    got = read_landxml(path)
    assert got.name == "Haul road" and got.linear_unit == "USSurveyFoot"
    assert got.direction_unit == "decimal degrees" and got.direction_convention == "cw-from-north"
    assert got.sta_start_m == pytest.approx(1000.0 * FT, abs=1e-9)
    assert got.origin == pytest.approx((2000.0 * FT, 1000.0 * FT), abs=1e-9)  # N E order undone
    kinds = [s[0] for s in got.specs]
    assert kinds == ["straight", "circle", "straight", "clothoid"]
    (_, l1, _, _), (_, lc, kc, _), (_, l2, _, _), (_, ls, ks0, ks1) = got.specs
    assert l1 == pytest.approx(30.48006096, abs=1e-8)  # 100 US survey feet
    assert kc == pytest.approx(-1.0 / (R_CURVE_FT * FT), rel=1e-9)  # cw: right, negative
    assert lc == pytest.approx(math.pi * 25.0 * FT, abs=1e-6)
    assert ks0 == 0.0 and ks1 == pytest.approx(-1.0 / (R_SPIRAL_FT * FT), rel=1e-9)
    assert got.start[2] == pytest.approx(math.pi / 2.0, abs=1e-12)  # due north
    # Hand-computed points: the end of the curve at N 1150 E 2050 ft, heading east; the spiral end.
    a = got.alignment
    s_curve_end = l1 + lc
    x, y, th, _ = a.evaluate(np.array([s_curve_end, a.length_m]))
    assert a.origin_e_m + x[0] == pytest.approx(2050.0 * FT, abs=1e-6)
    assert a.origin_n_m + y[0] == pytest.approx(1150.0 * FT, abs=1e-6)
    assert th[0] == pytest.approx(0.0, abs=1e-7)  # the file rounds the curve length to 1e-6 ft
    (n_end, e_end), _, tau = _spiral_end_ft()
    assert a.origin_e_m + x[1] == pytest.approx(e_end * FT, abs=1e-6)
    assert a.origin_n_m + y[1] == pytest.approx(n_end * FT, abs=1e-6)
    assert th[1] == pytest.approx(-tau, abs=1e-7)


def test_swapped_point_order_is_caught(tmp_path):
    """Easting first (a common slip) puts the curve's End elsewhere: the error names the line."""
    text = _other_tool_file().replace("<End>1150.000000 2050.000000</End>", "<End>2050.000000 1150.000000</End>")
    path = tmp_path / "swapped.xml"
    path.write_text(text)
    with pytest.raises(LandXMLError, match=r"swapped.xml:\d+: <Curve>"):
        read_landxml(path)


def test_curve_without_radius_names_its_line(tmp_path):
    text = _other_tool_file(curve_radius=False)
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "<Curve" in s)
    path = tmp_path / "noradius.xml"
    path.write_text(text)
    with pytest.raises(LandXMLError) as info:
        read_landxml(path)
    assert isinstance(info.value, ConfigError)
    assert f"noradius.xml:{line}: <Curve> has no radius" in str(info.value)


def test_doctype_with_entity_is_refused(tmp_path):
    path = tmp_path / "lol.xml"
    path.write_text('<?xml version="1.0"?>\n<!DOCTYPE LandXML [\n <!ENTITY lol "lol">\n'
                    ' <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">\n]>\n'
                    '<LandXML><Alignments><Alignment name="&lol2;"/></Alignments></LandXML>\n')
    with pytest.raises(LandXMLError, match=r"lol.xml:2: a DOCTYPE declaration is not accepted"):
        read_landxml(path)


def test_several_alignments_need_a_name(tmp_path):
    one = _other_tool_file()
    body = one[one.index("<Alignment name"):one.index("</Alignments>")]
    text = one.replace("</Alignments>", body.replace('name="Haul road"', 'name="Ramp"') + "</Alignments>")
    path = tmp_path / "two.xml"
    path.write_text(text)
    with pytest.raises(LandXMLError, match=r"2 alignments \('Haul road', 'Ramp'\)"):
        read_landxml(path)
    assert read_landxml(path, alignment="Ramp").name == "Ramp"
    with pytest.raises(LandXMLError, match="no alignment named 'Pit'"):
        read_landxml(path, alignment="Pit")
