"""Kinematics and footprint (rnql_envs.robot) and range sensors (rnql_envs.sensors)."""

import math

import numpy as np
import pymunk
import pytest

from rnql_envs.robot import (
    BODY_LENGTH,
    BODY_WIDTH,
    HALF_AXLE,
    STEP_SECONDS,
    WHEEL_RADIUS,
    DifferentialDrive,
    RobotBody,
    ShapeCategory,
    wrap_angle,
)
from rnql_envs.sensors import RangeSensor
from rnql_envs.world import World

W, H = 270.0, 350.0


@pytest.fixture
def empty_space():
    return World(name="empty", width=W, height=H).build_space()


def add_box(space, xmin, ymin, xmax, ymax, category=ShapeCategory.OBSTACLE, sensor=False):
    shape = pymunk.Poly(space.static_body, [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)])
    shape.filter = pymunk.ShapeFilter(categories=category)
    shape.sensor = sensor
    space.add(shape)
    return shape


def test_simrobot_constants():
    assert (WHEEL_RADIUS, HALF_AXLE, STEP_SECONDS) == (1.0, 3.0, 1.0)
    assert (BODY_LENGTH, BODY_WIDTH) == (8.0, 6.0)


@pytest.mark.parametrize("v, omega", [(2.0, 0.0), (2.0, math.radians(30)), (1.5, -0.2), (0.0, 0.4)])
def test_inverse_and_forward_models_round_trip(v, omega):
    drive = DifferentialDrive()
    w_left, w_right = drive.wheel_speeds(v, omega)
    assert w_left == pytest.approx((v - 3.0 * omega) / 1.0)
    assert w_right == pytest.approx((v + 3.0 * omega) / 1.0)
    assert drive.body_velocity(w_left, w_right) == pytest.approx((v, omega))


def test_equal_wheel_speeds_trace_a_straight_line():
    drive = DifferentialDrive()
    x, y, theta = 10.0, 20.0, math.radians(30)
    for step in range(1, 11):
        x, y, theta = drive.integrate(x, y, theta, 2.0, 2.0)  # v = R * w = 2 per step
        assert x == pytest.approx(10.0 + 2.0 * step * math.cos(math.radians(30)))
        assert y == pytest.approx(20.0 + 2.0 * step * math.sin(math.radians(30)))
        assert theta == pytest.approx(math.radians(30))


def test_constant_unequal_wheel_speeds_trace_the_closed_form_arc():
    drive = DifferentialDrive()
    w_left, w_right = 1.0, 2.0
    v, omega = drive.body_velocity(w_left, w_right)  # v = 1.5, omega = 1/6 rad/s
    x0, y0, th0 = 50.0, 60.0, 0.3
    # Centre of the arc: to the left of the heading at radius v / omega.
    radius = v / omega
    cx, cy = x0 - radius * math.sin(th0), y0 + radius * math.cos(th0)
    x, y, theta = x0, y0, th0
    for step in range(1, 40):
        x, y, theta = drive.integrate(x, y, theta, w_left, w_right)
        phase = th0 + omega * step
        assert math.hypot(x - cx, y - cy) == pytest.approx(radius)
        assert x == pytest.approx(cx + radius * math.sin(phase))
        assert y == pytest.approx(cy - radius * math.cos(phase))
        assert theta == pytest.approx(wrap_angle(phase))


def test_heading_change_action_turns_by_exactly_its_angle():
    drive = DifferentialDrive()
    w_left, w_right = drive.wheel_speeds(2.0, math.radians(15))
    _, _, theta = drive.integrate(0.0, 0.0, 0.0, w_left, w_right)
    assert theta == pytest.approx(math.radians(15))


def test_wrap_angle_range():
    for angle in np.linspace(-10, 10, 101):
        wrapped = wrap_angle(float(angle))
        assert -math.pi < wrapped <= math.pi
        assert math.cos(wrapped) == pytest.approx(math.cos(angle))
        assert math.sin(wrapped) == pytest.approx(math.sin(angle), abs=1e-12)
    assert wrap_angle(-math.pi) == math.pi


def test_edge_distance_of_the_rectangle():
    body = RobotBody()
    assert body.edge_distance(0.0) == pytest.approx(4.0)
    assert body.edge_distance(math.pi / 2) == pytest.approx(3.0)
    assert body.edge_distance(math.pi / 4) == pytest.approx(3.0 / math.sin(math.pi / 4))
    assert body.circumradius == pytest.approx(5.0)


@pytest.mark.parametrize("theta", [0.0, 0.4, -1.1])
@pytest.mark.parametrize("angle_deg", [0.0, 30.0, -45.0, 60.0])
def test_ray_reads_the_exact_distance_to_a_known_wall(empty_space, theta, angle_deg):
    body = RobotBody()
    sensor = RangeSensor([angle_deg], 400.0, body)
    x, y = 100.0, 150.0
    a = math.radians(angle_deg)
    direction = theta + a
    ox = x + body.edge_distance(a) * math.cos(direction)
    oy = y + body.edge_distance(a) * math.sin(direction)
    # Distance along the ray to each wall it points at; the nearest is the reading.
    c, s = math.cos(direction), math.sin(direction)
    candidates = []
    if c > 1e-9:
        candidates.append((W - ox) / c)
    if c < -1e-9:
        candidates.append(-ox / c)
    if s > 1e-9:
        candidates.append((H - oy) / s)
    if s < -1e-9:
        candidates.append(-oy / s)
    expected = min(candidates)
    (reading,) = sensor.read(empty_space, x, y, theta)
    assert reading == pytest.approx(min(expected, 400.0), abs=1e-6)


def test_ray_reads_the_nearest_of_two_hits(empty_space):
    add_box(empty_space, 130, 90, 140, 110)  # nearer
    add_box(empty_space, 120 + 40, 90, 170, 110)  # farther
    sensor = RangeSensor([0.0], 40.0, RobotBody())
    (reading,) = sensor.read(empty_space, 100.0, 100.0, 0.0)
    assert reading == pytest.approx(130 - 104)


def test_ray_that_misses_reads_the_range(empty_space):
    sensor = RangeSensor([-90, -45, 0, 45, 90], 40.0, RobotBody())
    assert sensor.read(empty_space, 135.0, 175.0, 0.3) == [40.0] * 5
    assert sensor.read_fractions(empty_space, 135.0, 175.0, 0.3) == [1.0] * 5


def test_goal_sensor_and_robot_shapes_do_not_stop_rays(empty_space):
    add_box(empty_space, 110, 95, 115, 105, category=ShapeCategory.GOAL, sensor=True)
    add_box(empty_space, 118, 95, 122, 105, category=ShapeCategory.GOAL)
    add_box(empty_space, 125, 95, 128, 105, category=ShapeCategory.ROBOT)
    # The robot's own body, placed in the space at the sensing pose.
    body = RobotBody()
    own = pymunk.Poly.create_box(empty_space.static_body, (8, 6))
    own.filter = pymunk.ShapeFilter(categories=ShapeCategory.ROBOT)
    empty_space.add(own)
    sensor = RangeSensor([0.0], 40.0, body)
    assert sensor.read(empty_space, 100.0, 100.0, 0.0) == [40.0]
    add_box(empty_space, 135, 95, 140, 105)
    assert sensor.read(empty_space, 100.0, 100.0, 0.0) == [pytest.approx(31.0)]
    # A pymunk sensor shape is seen by queries in pymunk 7; the category is what hides it.
    sensor_only = pymunk.Circle(empty_space.static_body, 3.0, (100.0, 100.0))
    sensor_only.sensor = True
    sensor_only.filter = pymunk.ShapeFilter(categories=ShapeCategory.GOAL)
    empty_space.add(sensor_only)
    assert not body.collides(empty_space, 100.0, 100.0, 0.0)


def test_beam_reads_the_distance_the_disc_travels(empty_space):
    sensor = RangeSensor([0.0], 400.0, RobotBody(), beam_radius=2.0)
    (reading,) = sensor.read(empty_space, 100.0, 100.0, 0.0)
    assert reading == pytest.approx(W - 104.0 - 2.0)
    # A thin post just beside the ray is missed by a ray and seen by the beam.
    add_box(empty_space, 120, 100.5, 121, 101.5)
    assert RangeSensor([0.0], 40.0, RobotBody()).read(empty_space, 100.0, 100.0, 0.0) == [40.0]
    assert sensor.read(empty_space, 100.0, 100.0, 0.0)[0] < 20.0


def test_collision_is_the_body_touching_an_obstacle(empty_space):
    add_box(empty_space, 110, 90, 130, 110)
    body = RobotBody()
    assert not body.collides(empty_space, 105.9, 100.0, 0.0)  # front edge at 109.9
    assert body.collides(empty_space, 106.1, 100.0, 0.0)
    assert not body.collides(empty_space, 106.1, 100.0, math.pi / 2)  # turned: half-width 3
    assert body.collides(empty_space, 107.1, 100.0, math.pi / 2)
    assert body.collides(empty_space, 3.0, 100.0, math.pi / 2)  # wall at x = 0
    assert not body.collides(empty_space, 3.1, 100.0, math.pi / 2)


def test_ray_segments_end_at_the_readings(empty_space):
    sensor = RangeSensor([0.0, 90.0], 40.0, RobotBody())
    ranges = sensor.read(empty_space, 100.0, 20.0, 0.0)
    segments = sensor.ray_segments(100.0, 20.0, 0.0, ranges)
    np.testing.assert_allclose(segments[0], [[104.0, 20.0], [144.0, 20.0]])
    np.testing.assert_allclose(segments[1], [[100.0, 23.0], [100.0, 23.0 + ranges[1]]])


@pytest.mark.parametrize(
    "make",
    [
        lambda: DifferentialDrive(wheel_radius=0.0),
        lambda: DifferentialDrive(half_axle=-1.0),
        lambda: RobotBody(length=float("nan")),
        lambda: RangeSensor([], 40.0, RobotBody()),
        lambda: RangeSensor([0.0], -1.0, RobotBody()),
        lambda: RangeSensor([0.0], 40.0, RobotBody(), beam_radius=-1.0),
    ],
)
def test_invalid_robot_options_raise(make):
    with pytest.raises(ValueError):
        make()
