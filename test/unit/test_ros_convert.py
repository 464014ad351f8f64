"""msv_ros.convert: round trips both ways, NED/ENU sign facts, error paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from msv_ros import convert as cv
from msv_ros.convert import Frame, MessageError

TOL = 1e-12


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def _wire(msg, cls):
    """Serialize to CDR and back, as a message crosses the middleware or a bag."""
    return deserialize_message(serialize_message(msg), cls)


# ------------------------------------------------------------------------------------------- stamps


@pytest.mark.parametrize("t", [0.0, 1e-9, 0.01, 12.345678901, 35.0, 1e6 + 0.5, -1.25])
def test_stamp_round_trip(t):
    s = cv.to_stamp(t)
    assert 0 <= s.nanosec < 1_000_000_000
    assert cv.from_stamp(s) == pytest.approx(t, abs=1e-9)
    assert cv.stamp_ns(s) == round(t * 1e9)


def test_stamp_exact_for_step_multiples():
    # 100 Hz steps k*0.01 must give distinct, exact nanosecond stamps (lockstep matching relies on it)
    ns = [cv.stamp_ns(cv.to_stamp(k * 0.01)) for k in range(5000)]
    assert ns == [k * 10_000_000 for k in range(5000)]


def test_stamp_rejects_nan():
    with pytest.raises(MessageError, match="non-finite time"):
        cv.to_stamp(math.nan)


def test_clock_round_trip():
    assert cv.from_clock(cv.clock_msg(3.25)) == 3.25


# --------------------------------------------------------------------------------------------- pose


def test_pose_measurement_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        eta = np.array([*rng.normal(scale=50.0, size=2), rng.uniform(-math.pi, math.pi)])
        R = _spd(rng, 3)
        msg = _wire(cv.pose_measurement_msg(7.5, eta, R), PoseWithCovarianceStamped)
        t, eta2, R2 = cv.from_pose_measurement(msg)
        assert t == 7.5
        np.testing.assert_allclose(eta2[:2], eta[:2], atol=TOL)
        assert abs(math.remainder(eta2[2] - eta[2], 2 * math.pi)) < TOL
        np.testing.assert_allclose(R2, R, atol=TOL)


def test_pose_enu_facts():
    # 10 m north, heading east (psi = pi/2) -> ENU y = 10, yaw = 0
    msg = cv.pose_measurement_msg(0.0, np.array([10.0, 0.0, math.pi / 2]), np.diag([1.0, 4.0, 0.01]))
    p = msg.pose.pose
    assert (p.position.x, p.position.y) == pytest.approx((0.0, 10.0), abs=TOL)
    assert p.orientation.z == pytest.approx(0.0, abs=TOL) and p.orientation.w == pytest.approx(1.0)
    cov = np.asarray(msg.pose.covariance).reshape(6, 6)
    # north variance 1 -> ENU y variance; east variance 4 -> ENU x variance; yaw variance unchanged
    assert (cov[0, 0], cov[1, 1], cov[5, 5]) == pytest.approx((4.0, 1.0, 0.01))
    assert cov[2, 2] == cov[3, 3] == cov[4, 4] == 0.0
    # heading north (psi = 0) -> yaw = +pi/2 (counter-clockwise from east)
    m2 = cv.pose_measurement_msg(0.0, np.zeros(3), np.eye(3))
    assert 2 * math.atan2(m2.pose.pose.orientation.z, m2.pose.pose.orientation.w) == pytest.approx(math.pi / 2)


def test_pose_cross_covariance_sign():
    # cov(x_n, psi) > 0 -> cov(y_enu, yaw) < 0 (yaw = pi/2 - psi)
    R = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, 0.0], [0.3, 0.0, 1.0]])
    cov = np.asarray(cv.pose_measurement_msg(0.0, np.zeros(3), R).pose.covariance).reshape(6, 6)
    assert cov[1, 5] == pytest.approx(-0.3) and cov[0, 5] == 0.0


@pytest.mark.parametrize(
    ("eta", "R", "match"),
    [
        (np.array([1.0, np.nan, 0.0]), np.eye(3), "non-finite"),
        (np.zeros(2), np.eye(3), r"expected shape \(3,\)"),
        (np.zeros(3), np.eye(2), r"expected shape \(3, 3\)"),
        (np.zeros(3), np.full((3, 3), np.inf), "non-finite"),
    ],
)
def test_pose_measurement_builder_errors(eta, R, match):
    with pytest.raises(MessageError, match=match):
        cv.pose_measurement_msg(0.0, eta, R)


def test_pose_measurement_reader_errors():
    msg = cv.pose_measurement_msg(0.0, np.zeros(3), np.eye(3))
    msg.pose.pose.position.x = math.nan
    with pytest.raises(MessageError, match="non-finite position"):
        cv.from_pose_measurement(msg)
    msg = cv.pose_measurement_msg(0.0, np.zeros(3), np.eye(3))
    msg.pose.pose.orientation.w = 0.2
    with pytest.raises(MessageError, match="quaternion norm"):
        cv.from_pose_measurement(msg)
    msg = cv.pose_measurement_msg(0.0, np.zeros(3), np.eye(3))
    cov = np.asarray(msg.pose.covariance).copy()
    cov[7] = math.inf
    msg.pose.covariance = cov
    with pytest.raises(MessageError, match="covariance"):
        cv.from_pose_measurement(msg)
    assert isinstance(MessageError("x"), ValueError)


# ----------------------------------------------------------------------------------------- odometry


def test_odometry_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(30):
        eta = np.array([*rng.normal(scale=10.0, size=2), rng.uniform(-3.0, 3.0)])
        nu = rng.normal(size=3)
        P = _spd(rng, 6)
        P[:3, 3:] = P[3:, :3] = 0.0  # Odometry carries no pose-twist cross-covariance
        t, eta2, nu2, P2 = cv.from_odometry(_wire(cv.odometry_msg(1.5, eta, nu, P), Odometry))
        assert t == 1.5
        np.testing.assert_allclose(eta2, eta, atol=TOL)
        np.testing.assert_allclose(nu2, nu, atol=TOL)
        np.testing.assert_allclose(P2, P, atol=TOL)


def test_odometry_drops_cross_covariance():
    P = np.eye(6)
    P[0, 3] = P[3, 0] = 0.5
    *_, P2 = cv.from_odometry(cv.odometry_msg(0.0, np.zeros(3), np.zeros(3), P))
    np.testing.assert_array_equal(P2, np.eye(6))


def test_odometry_body_signs():
    # surge 1 m/s, sway 0.5 m/s to starboard, starboard turn r = 0.2 rad/s (clockwise seen from above)
    msg = cv.odometry_msg(0.0, np.zeros(3), np.array([1.0, 0.5, 0.2]))
    tw = msg.twist.twist
    assert tw.linear.x == 1.0
    assert tw.linear.y == -0.5  # starboard is -y in FLU
    assert tw.angular.z == -0.2  # starboard turn -> negative yaw rate in FLU
    assert msg.header.frame_id == "map" and msg.child_frame_id == "base_link"


def test_odometry_reader_rejects_nan_twist():
    msg = cv.odometry_msg(0.0, np.zeros(3), np.zeros(3))
    msg.twist.twist.angular.z = math.nan
    with pytest.raises(MessageError, match="non-finite twist"):
        cv.from_odometry(msg)


# ------------------------------------------------------------------------------------ wrench/vector


@pytest.mark.parametrize("frame", [Frame.BODY, Frame.WORLD])
def test_wrench_round_trip(frame):
    rng = np.random.default_rng(3)
    tau = rng.normal(size=3)
    msg = _wire(cv.wrench_msg(2.0, tau, frame), WrenchStamped)
    t, tau2, frame2 = cv.from_wrench(msg, expected=frame)
    assert (t, frame2) == (2.0, frame)
    np.testing.assert_allclose(tau2, tau, atol=TOL)
    assert msg.header.frame_id == frame.value


def test_wrench_signs():
    body = cv.wrench_msg(0.0, np.array([1.0, 2.0, 3.0]), Frame.BODY).wrench
    assert (body.force.x, body.force.y, body.torque.z) == (1.0, -2.0, -3.0)
    world = cv.wrench_msg(0.0, np.array([1.0, 2.0, 3.0]), Frame.WORLD).wrench  # [north, east, moment]
    assert (world.force.x, world.force.y, world.torque.z) == (2.0, 1.0, -3.0)


def test_wrench_frame_errors():
    msg = cv.wrench_msg(0.0, np.zeros(3), Frame.WORLD)
    with pytest.raises(MessageError, match="expected 'base_link'"):
        cv.from_wrench(msg, expected=Frame.BODY)
    msg.header.frame_id = "odom"
    with pytest.raises(MessageError, match="unknown frame_id 'odom'"):
        cv.from_wrench(msg)
    with pytest.raises(MessageError, match="non-finite"):
        cv.wrench_msg(0.0, np.array([0.0, math.inf, 0.0]), Frame.BODY)


def test_vector3_round_trip_and_signs():
    t, v, frame = cv.from_vector3_stamped(_wire(cv.vector3_stamped_msg(1.0, [3.0, -4.0], Frame.BODY),
                                                cv.Vector3Stamped))
    np.testing.assert_allclose(v, [3.0, -4.0, 0.0], atol=TOL)
    # north motion -> +y in ENU
    w = cv.vector3_stamped_msg(0.0, [5.0, 0.0, 0.0], Frame.WORLD).vector
    assert (w.x, w.y, w.z) == (0.0, 5.0, 0.0)
    # wind from the starboard side (air moving to port relative to the vessel): FRD v < 0 -> FLU y > 0
    b = cv.vector3_stamped_msg(0.0, [0.0, -2.0], Frame.BODY).vector
    assert b.y == 2.0
    with pytest.raises(MessageError, match=r"expected shape \(3,\)"):
        cv.vector3_stamped_msg(0.0, [1.0, 2.0, 3.0, 4.0], Frame.BODY)


# ---------------------------------------------------------------------------------------- actuators


def test_actuators_round_trip_and_layout():
    u = np.array([10.0, 0.3, -5.0, -0.2, 2.5])
    msg = _wire(cv.actuators_msg(4.0, u), JointState)
    assert list(msg.name) == ["propeller_port", "rudder_port", "propeller_starboard", "rudder_starboard",
                              "tunnel_bow"]
    np.testing.assert_array_equal(msg.velocity, [10.0, 0.0, -5.0, 0.0, 2.5])
    np.testing.assert_array_equal(msg.position, [0.0, 0.3, 0.0, -0.2, 0.0])
    t, u2 = cv.from_actuators(msg)
    assert t == 4.0
    np.testing.assert_array_equal(u2, u)


def test_actuators_any_joint_order():
    msg = JointState(name=["tunnel_bow", "rudder_port", "propeller_port", "rudder_starboard",
                           "propeller_starboard"],
                     position=[0.0, 0.1, 0.0, 0.2, 0.0], velocity=[3.0, 0.0, 1.0, 0.0, 2.0])
    _, u = cv.from_actuators(msg)
    np.testing.assert_array_equal(u, [1.0, 0.1, 2.0, 0.2, 3.0])


def test_actuators_mariner():
    _, u = cv.from_actuators(cv.actuators_msg(0.0, [0.1], cv.MARINER_ACTUATORS), cv.MARINER_ACTUATORS)
    assert u.tolist() == [0.1]


def test_actuators_errors():
    with pytest.raises(MessageError, match=r"expected shape \(5,\)"):
        cv.actuators_msg(0.0, np.zeros(4))
    msg = cv.actuators_msg(0.0, np.zeros(5))
    msg.name = ["a", "b", "c", "d", "e"]
    with pytest.raises(MessageError, match="joints"):
        cv.from_actuators(msg)
    msg = cv.actuators_msg(0.0, np.zeros(5))
    msg.velocity = [0.0, 0.0]
    with pytest.raises(MessageError, match="velocity has 2 values for 5 joints"):
        cv.from_actuators(msg)
    msg = cv.actuators_msg(0.0, np.zeros(5))
    msg.position = [0.0, math.nan, 0.0, 0.0, 0.0]
    with pytest.raises(MessageError, match="non-finite"):
        cv.from_actuators(msg)


# ---------------------------------------------------------------------------------------- reference


def test_reference_round_trip():
    rng = np.random.default_rng(4)
    n = 20
    times = np.cumsum(rng.uniform(0.01, 0.1, size=n)) - 0.01
    eta = np.column_stack([rng.normal(size=n), rng.normal(size=n), np.linspace(-0.5, 2.5, n)])
    eta_dot, eta_ddot = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    msg = _wire(cv.reference_msg(10.0, times, eta, eta_dot, eta_ddot), MultiDOFJointTrajectory)
    ref = cv.from_reference(msg)
    np.testing.assert_allclose(ref.t, 10.0 + times, atol=1e-9)
    np.testing.assert_allclose(ref.eta, eta, atol=TOL)
    np.testing.assert_allclose(ref.eta_dot, eta_dot, atol=TOL)
    np.testing.assert_allclose(ref.eta_ddot, eta_ddot, atol=TOL)


def test_reference_unwraps_heading_and_world_signs():
    psi = np.array([3.0, 3.1, 3.2, 3.3])  # crosses +pi in NED
    msg = cv.reference_msg(0.0, np.arange(4.0), np.column_stack([np.zeros(4), np.zeros(4), psi]),
                           eta_dot=np.tile([1.0, 0.0, 0.1], (4, 1)))
    ref = cv.from_reference(msg)
    np.testing.assert_allclose(ref.eta[:, 2], psi, atol=TOL)
    v = msg.points[0].velocities[0]
    assert (v.linear.x, v.linear.y, v.angular.z) == (0.0, 1.0, -0.1)  # north rate -> ENU y


def test_reference_set_point_defaults_and_errors():
    ref = cv.from_reference(cv.reference_msg(1.0, [0.0], [[1.0, 2.0, 0.5]]))
    np.testing.assert_array_equal(ref.eta_dot, np.zeros((1, 3)))
    with pytest.raises(MessageError, match="strictly increasing"):
        cv.reference_msg(0.0, [0.0, 0.0], np.zeros((2, 3)))
    with pytest.raises(MessageError, match=r"eta must be finite with shape \(2, 3\)"):
        cv.reference_msg(0.0, [0.0, 1.0], np.zeros((3, 3)))
    msg = cv.reference_msg(0.0, [0.0, 1.0], np.zeros((2, 3)))
    msg.points[0].velocities = []  # a set-point without derivatives is valid
    cv.from_reference(msg)
    msg.points[1].transforms = []
    with pytest.raises(MessageError, match="point 1 has 0 transforms"):
        cv.from_reference(msg)
    with pytest.raises(MessageError, match="no points"):
        cv.from_reference(MultiDOFJointTrajectory(joint_names=["base_link"]))


# --------------------------------------------------------------------------------------------- path


def test_path_round_trip():
    wp = np.array([[0.0, 0.0], [100.0, 50.0], [200.0, -30.0]])
    t, eta, times = cv.from_path(cv.path_msg(5.0, wp))
    np.testing.assert_allclose(eta[:, :2], wp, atol=TOL)
    np.testing.assert_allclose(eta[:, 2], 0.0, atol=TOL)
    assert t == 5.0 and np.all(times == 5.0)
    pred = np.array([[1.0, 2.0, 0.1], [2.0, 3.0, 0.2]])
    _, eta2, times2 = cv.from_path(cv.path_msg(0.0, pred, times=[0.0, 0.5]))
    np.testing.assert_allclose(eta2, pred, atol=TOL)
    np.testing.assert_allclose(times2, [0.0, 0.5])
    with pytest.raises(MessageError, match="2 times for 3 poses"):
        cv.path_msg(0.0, wp, times=[0.0, 1.0])


# -------------------------------------------------------------------------------------- diagnostics


def test_diagnostics_round_trip():
    values = {"nis": 2.5, "iterations": 3, "ok": True, "R_diag": np.array([0.1, 0.2]), "mode": "lumped"}
    msg = _wire(cv.diagnostics_msg(1.0, "estimator", values, cv.Level.WARN, "gated"), DiagnosticArray)
    (r,) = cv.from_diagnostics(msg)
    assert (r.t, r.name, r.level, r.message) == (1.0, "estimator", cv.Level.WARN, "gated")
    assert r.values == {"nis": 2.5, "iterations": 3.0, "ok": 1.0, "R_diag": [0.1, 0.2], "mode": "lumped"}
    assert cv.parse_value(cv.format_value(1.0 / 3.0)) == pytest.approx(1.0 / 3.0, rel=1e-9)


def test_covariance_maps_equal_the_frame_matrices():
    """The gather/sign maps of the odometry covariances are exactly T P T^T of msv_model.frames (and back)."""
    from msv_model import frames

    rng = np.random.default_rng(7)
    for to_ros, idx, cmap in ((frames.cov_world_ned_to_enu, cv._POSE_IDX, cv._POSE_COV),
                              (frames.cov_body_frd_to_flu, cv._TWIST_IDX, cv._TWIST_COV)):
        A = rng.normal(size=(3, 3))
        P = A @ A.T
        flat = cv._cov_to_ros(P, cmap)
        full = np.zeros((6, 6))
        full[np.ix_(idx, idx)] = to_ros(P)  # the matrix form T P T^T of msv_model.frames
        np.testing.assert_array_equal(flat, full.ravel())
        np.testing.assert_array_equal(cv._cov_from_ros(flat, cmap), P)
    with pytest.raises(ValueError, match="signed permutation"):
        cv._cov_map(np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), cv._POSE_IDX)


# ------------------------------------------------------------------------------- points, ais/obstacles


def test_points_are_swapped_world_and_mirrored_body_points() -> None:
    """World [north, east] -> ENU (x east, y north); body [forward, starboard] -> FLU (y port), both ways."""
    pts = cv.points_msg(np.array([[1.0, 2.0], [-3.0, 0.5]]))
    assert [(p.x, p.y, p.z) for p in pts] == [(2.0, 1.0, 0.0), (0.5, -3.0, 0.0)]
    body = cv.body_points_msg(np.array([[1.0, 2.0], [-3.0, -0.5]]))
    assert [(p.x, p.y, p.z) for p in body] == [(1.0, -2.0, 0.0), (-3.0, 0.5, 0.0)]
    rng = np.random.default_rng(3)
    a = rng.normal(size=(7, 2))
    np.testing.assert_array_equal(cv.points_from_msg(cv.points_msg(a)), a)  # exact: a permutation / sign
    np.testing.assert_array_equal(cv.body_points_from_msg(cv.body_points_msg(a)), a)
    assert cv.points_from_msg([]).shape == (0, 2)


def _obstacle(**kw):
    from msv_model.obstacles import Obstacle

    base = dict(mmsi=211000001, t_report=12.5, position=np.array([100.0, -50.0]), heading=0.0, sog=2.0,
                course=math.pi / 2, polygon=np.array([[10.0, 0.0], [-5.0, 3.0], [-5.0, -3.0]]), name="TEST",
                ship_type=70, heading_known=True)
    base.update(kw)
    return Obstacle(**base)


def test_obstacle_markers_layout_in_enu_and_flu() -> None:
    """A target heading north (yaw pi/2 in ENU) at NED (100, -50), sailing east at 2 m/s: its footprint pose,
    the polygon in FLU (closed), the velocity arrow over 1 s in map, the label; DELETEs first."""
    from visualization_msgs.msg import Marker, MarkerArray

    msg = _wire(cv.obstacles_msg([_obstacle()], [5], 3.0, type_text=lambda n: f"T{n}"), MarkerArray)
    dels, (fp, arrow, text) = msg.markers[:3], msg.markers[3:]
    assert [(m.ns, m.id, m.action) for m in dels] == [(ns, 5, Marker.DELETE) for ns in ("footprint", "velocity",
                                                                                          "name")]
    assert cv.from_stamp(dels[0].header.stamp) == 3.0
    assert (fp.ns, fp.type, fp.header.frame_id, cv.from_stamp(fp.header.stamp)) == ("footprint", Marker.LINE_STRIP,
                                                                                     "map", 12.5)
    assert (fp.pose.position.x, fp.pose.position.y) == (-50.0, 100.0)
    assert math.isclose(2 * math.atan2(fp.pose.orientation.z, fp.pose.orientation.w), math.pi / 2)
    assert [(p.x, p.y) for p in fp.points] == [(10.0, 0.0), (-5.0, -3.0), (-5.0, 3.0), (10.0, 0.0)]
    (p0, p1) = arrow.points
    assert (p0.x, p0.y) == (-50.0, 100.0)
    assert p1.x == pytest.approx(-48.0, abs=1e-12) and p1.y == pytest.approx(100.0, abs=1e-12)  # east at 2 m/s
    assert text.text == "TEST\ntype 70 T70"
    assert cv.parse_obstacle_label("X\ntype 70 T70\nheading unknown") == ("X", 70, False)


def test_obstacles_round_trip_through_cdr_and_skip_non_finite() -> None:
    from visualization_msgs.msg import MarkerArray

    obs = [_obstacle(), _obstacle(mmsi=7, heading=4.0, sog=0.0, course=4.0, name="", ship_type=0,
                                  heading_known=False), _obstacle(mmsi=8, position=np.array([math.nan, 0.0]))]
    back, deleted = cv.from_obstacles(_wire(cv.obstacles_msg(obs, [9], 1.0), MarkerArray))
    assert deleted == [9] and [o.mmsi for o in back] == [211000001, 7]  # the non-finite one is not sent
    for a, b in zip(obs, back, strict=False):
        assert (b.t_report, b.name, b.ship_type, b.heading_known) == (a.t_report, a.name, a.ship_type,
                                                                       a.heading_known)
        np.testing.assert_allclose(b.position, a.position, atol=1e-9)
        np.testing.assert_array_equal(b.polygon, a.polygon)
        assert b.heading == pytest.approx(a.heading, abs=1e-12) and b.sog == pytest.approx(a.sog, abs=1e-12)
    assert back[0].course == pytest.approx(math.pi / 2, abs=1e-12)
    assert math.remainder(back[1].course - 4.0, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)  # no speed: heading
