"""Five-bar kinematics: FK(IK(p)) = p over the workspace and the table, refusals with reasons."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from appliances.common import fivebar
from appliances.common.fivebar import FiveBarGeometry
from appliances.common.geometry import TABLE_X_MM, TABLE_Y_MM
from appliances.mn_panel import kinematics

G = FiveBarGeometry()
UM = 1e-3  # 1 µm in mm

reach = G.L1 + G.L2
coord = st.floats(-reach - 50, reach + G.D + 50, allow_nan=False)
table_x = st.floats(0.0, TABLE_X_MM)
table_y = st.floats(0.0, TABLE_Y_MM)


def _refused(x: float, y: float) -> bool:
    try:
        fivebar.inverse(G, x, y)
    except ValueError:
        return True
    return False


@settings(max_examples=600, deadline=None)
@given(coord, coord)
def test_round_trip_or_refusal_over_the_plane(x: float, y: float) -> None:
    """Every point either round-trips within 1 µm or is refused; none goes through wrong."""
    try:
        xi, sigma = fivebar.inverse(G, x, y)
    except ValueError as exc:
        assert f"x={x:.1f}, y={y:.1f}" in str(exc)
        return
    fx, fy = fivebar.forward(G, xi, sigma)
    assert math.hypot(fx - x, fy - y) < UM


@settings(max_examples=500, deadline=None)
@given(table_x, table_y)
def test_whole_table_reachable_and_round_trips(x: float, y: float) -> None:
    xr, yr = fivebar.table_to_robot(G, x, y)
    xi, sigma = fivebar.inverse(G, xr, yr)
    fx, fy = fivebar.robot_to_table(G, *fivebar.forward(G, xi, sigma))
    assert math.hypot(fx - x, fy - y) < UM
    # the MN wrapper (table frame) gives the same angles
    assert kinematics.inverse(x, y) == (xi, sigma)
    kx, ky = kinematics.forward(xi, sigma)
    assert math.hypot(kx - x, ky - y) < UM


def test_dense_table_grid_round_trips() -> None:
    """Every point of a 2 mm grid over the table (edges included), deterministically."""
    worst = 0.0
    for i in range(201):
        for j in range(151):
            x, y = fivebar.table_to_robot(G, 2.0 * i, 2.0 * j)
            fx, fy = fivebar.forward(G, *fivebar.inverse(G, x, y))
            worst = max(worst, math.hypot(fx - x, fy - y))
    assert worst < UM


def test_table_margins_of_the_default_geometry() -> None:
    """The defaults cover the table with margin (the figures FiveBarGeometry documents)."""
    r = fivebar.table_report(G)
    assert r["stretch_margin_mm"] > 30.0
    assert r["fold_margin_mm"] > 15.0
    assert 45.0 < r["tcp_angle_min_deg"] < r["tcp_angle_max_deg"] < 150.0
    assert r["elbow_angle_min_deg"] > 10.0 and r["elbow_angle_max_deg"] < 150.0


def test_corrected_equations_match_the_paper_form_in_degrees() -> None:
    """ξ = ω + γ and σ = 180° − θ − β with 2·h2·L1, computed here independently in degrees."""
    x, y = 40.0, 300.0
    D, L1, L2 = G.D, G.L1, G.L2
    h1, h2 = math.hypot(x, y), math.hypot(D - x, y)
    d = math.degrees
    gamma, beta = d(math.acos(x / h1)), d(math.acos((D - x) / h2))
    omega = d(math.acos((h1**2 + L1**2 - L2**2) / (2 * h1 * L1)))
    theta = d(math.acos((h2**2 + L1**2 - L2**2) / (2 * h2 * L1)))
    xi, sigma = fivebar.inverse(G, x, y)
    assert math.degrees(xi) == pytest.approx(omega + gamma, abs=1e-9)
    assert math.degrees(sigma) == pytest.approx(180.0 - theta - beta, abs=1e-9)
    # the paper's misprinted form (ξ = ω + θ, 2·h1·L1) does not return to the point
    theta_bad = d(math.acos((h2**2 + L1**2 - L2**2) / (2 * h1 * L1)))
    bx, by = fivebar.forward(G, math.radians(omega + theta_bad), math.radians(180 - theta_bad - beta))
    assert math.hypot(bx - x, by - y) > 1.0


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 2 * math.pi), st.floats(G.L1 + G.L2 + 1e-6, 2000.0))
def test_beyond_reach_refused(phi: float, r: float) -> None:
    with pytest.raises(ValueError, match="beyond L1\\+L2=540"):
        fivebar.inverse(G, r * math.cos(phi), abs(r * math.sin(phi)) + 1e-3)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.05, math.pi - 0.05), st.floats(0.0, G.L2 - G.L1 - 1e-6))
def test_inside_fold_limit_refused(phi: float, r: float) -> None:
    with pytest.raises(ValueError, match="inside \\|L1-L2\\|=100"):
        fivebar.inverse(G, r * math.cos(phi), r * math.sin(phi) + 1e-9)


@pytest.mark.parametrize("x, y, why", [
    (75.0, 0.0, "not in front of the motors"),
    (75.0, -200.0, "not in front of the motors"),
    (float("nan"), 100.0, "not a finite position"),
    (600.0, 200.0, "632.5 mm from motor 1, beyond L1\\+L2=540"),
    (-250.0, 420.0, "from motor 2, beyond"),
    (75.0, 60.0, "inside"),
])
def test_refusal_messages(x: float, y: float, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        fivebar.inverse(G, x, y)


#: a geometry (L1 > L2) whose workspace does include other-mode and in-line poses
LONG_L1 = FiveBarGeometry(L1=300.0, L2=200.0)


@settings(max_examples=600, deadline=None)
@given(coord, coord)
def test_round_trip_or_refusal_long_proximal_links(x: float, y: float) -> None:
    try:
        xi, sigma = fivebar.inverse(LONG_L1, x, y)
    except ValueError:
        return
    fx, fy = fivebar.forward(LONG_L1, xi, sigma)
    assert math.hypot(fx - x, fy - y) < UM


def test_other_assembly_mode_refused() -> None:
    """Elbows-out angles would put the TCP between the motors and the elbow line: refused."""
    with pytest.raises(ValueError, match="needs the other assembly mode"):
        fivebar.inverse(LONG_L1, 75.0, 181.0)
    # forward() of those very elbows-out angles lands elsewhere, which is why it is refused
    g = FiveBarGeometry(L1=300.0, L2=200.0, singular_margin_rad=0.0)
    h1 = math.hypot(75.0, 181.0)
    omega = math.acos((h1**2 + g.L1**2 - g.L2**2) / (2 * h1 * g.L1))
    xi = omega + math.acos(75.0 / h1)
    sigma = math.pi - omega - math.acos(75.0 / h1)  # symmetric point: θ = ω, β = γ
    fx, fy = fivebar.forward(g, xi, sigma)
    assert math.hypot(fx - 75.0, fy - 181.0) > 10.0


def test_in_line_distal_links_refused() -> None:
    with pytest.raises(ValueError, match="both distal links in line"):
        fivebar.inverse(LONG_L1, 75.0, 281.0)


def test_fold_and_stretch_margins_refused() -> None:
    with pytest.raises(ValueError, match="too close to full stretch"):
        fivebar.inverse(G, 0.0, G.L1 + G.L2 - 0.1)
    with pytest.raises(ValueError, match="too close to the fold limit"):
        fivebar.inverse(G, 0.0, G.L2 - G.L1 + 0.1)


@pytest.mark.parametrize("xi, sigma", [(math.radians(180.0), 0.0), (float("inf"), 0.0)])
def test_forward_refuses_impossible_angles(xi: float, sigma: float) -> None:
    g = FiveBarGeometry(L1=300.0, L2=320.0)  # ξ=180°, σ=0: elbows 750 mm apart > 2*L2
    with pytest.raises(ValueError, match="apart|not finite"):
        fivebar.forward(g, xi, sigma)


@pytest.mark.parametrize("kw, why", [
    ({"L1": 0.0}, "L1 must be a positive"),
    ({"D": -1.0}, "D must be a positive"),
    ({"D": 700.0}, "cannot meet"),
    ({"singular_margin_rad": 1.0}, "singular_margin_rad"),
])
def test_bad_geometry_refused(kw: dict[str, float], why: str) -> None:
    with pytest.raises(ValueError, match=why):
        FiveBarGeometry(**kw)


def test_geometry_as_configuration() -> None:
    try:
        k = kinematics.configure({"motor1_table_x": 100.0, "L1": 240.0})
        assert k.geom.L1 == 240.0 and kinematics.active() is k
        xi, sigma = kinematics.inverse(200.0, 150.0)
        assert fivebar.inverse(k.geom, 100.0, 270.0) == (xi, sigma)
        with pytest.raises(ValueError, match="unknown geometry keys"):
            kinematics.configure({"L3": 1.0})
    finally:
        kinematics.configure()
    assert kinematics.active().geom == FiveBarGeometry()
