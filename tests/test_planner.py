"""planner/: model vs simulator, IK round trips, collisions, certified paths, limits, determinism, errors."""

import itertools

import coal
import mujoco
import numpy as np
import pinocchio as pin
import pytest

from planner import (
    CollisionChecker,
    CollisionMargins,
    HeightField,
    InvalidStartError,
    JointLimits,
    MotionPlanner,
    Obstacle,
    PlannerError,
    StartInCollisionError,
    TargetInCollisionError,
    TimedPath,
    UnreachableTargetError,
    limit_ratios,
    pose_error,
    solve_ik,
)
from planner.mjcf import flattened_mjcf
from v2f.sim.model import ARM_JOINTS, TCP_SITE, TOOLS, SceneObject, WorldConfig, build_robot_spec, build_world_spec
from v2f.sim.planning import motion_planner, robot_model, scene_obstacles, xarm6_limits
from v2f.sim.published_kinematics import LOWER, UPPER
from v2f.sim.robot import HOME_JOINTS

HOME = np.array(HOME_JOINTS)
DOWN = np.diag([1.0, -1.0, -1.0])  # tool axis pointing at the table
WALL = SceneObject("wall", "box", (0.12, 0.01, 0.12), (0.45, 0.0, 0.12))


def tool_down_pose(x: float, y: float, z: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = DOWN, (x, y, z)
    return pose


@pytest.fixture(scope="module", params=TOOLS)
def tool_robot(request):
    return request.param, robot_model(request.param)


@pytest.fixture(scope="module")
def wall_planner():
    return motion_planner("pusher", [WALL])


def mujoco_poser(tool: str):
    """A function that puts the simulator's arm-plus-tool at joints q and returns its MjData."""
    model = build_robot_spec(tool).compile()
    data = mujoco.MjData(model)
    arm = [model.jnt_qposadr[model.joint(name).id] for name in ARM_JOINTS]

    def pose(q: np.ndarray) -> mujoco.MjData:
        data.qpos[arm] = q
        mujoco.mj_forward(model, data)
        return data

    return pose


# -- the model -------------------------------------------------------------------------------------


def test_model_has_the_tool_and_plans_only_the_arm_joints(tool_robot):
    tool, robot = tool_robot
    assert robot.dof == 6 and robot.arm_joints == ARM_JOINTS
    names = {g.name for g in robot.collision_model.geometryObjects}
    assert {n for n in names if n.startswith("tool/")}, f"no tool geometry for {tool}: {names}"
    expected_locked = {
        "pusher": set(),
        "eraser": {"tool/eraser_slide"},
        "gripper": {"tool/finger_left", "tool/finger_right"},
    }
    assert set(robot.locked_joints) == expected_locked[tool]
    assert np.isfinite(robot.model.velocityLimit).all()


def test_tcp_and_flange_match_mujoco(tool_robot):
    tool, robot = tool_robot
    pose_mujoco = mujoco_poser(tool)
    for q in np.random.default_rng(1).uniform(LOWER, UPPER, size=(20, 6)):
        data = pose_mujoco(q)
        for frame, site in (("tcp", TCP_SITE), ("flange", "flange")):
            pose = robot.frame_pose(q, frame)
            np.testing.assert_allclose(pose[:3, 3], data.site(site).xpos, atol=1e-5)
            np.testing.assert_allclose(pose[:3, :3], data.site(site).xmat.reshape(3, 3), atol=1e-4)


def test_collision_geometry_sits_where_mujoco_puts_it(tool_robot):
    tool, robot = tool_robot
    geometry_data = pin.GeometryData(robot.collision_model)
    data = robot.model.createData()
    pose_mujoco = mujoco_poser(tool)
    for q in np.random.default_rng(2).uniform(LOWER, UPPER, size=(10, 6)):
        mj_data = pose_mujoco(q)
        pin.updateGeometryPlacements(robot.model, data, robot.collision_model, geometry_data, q)
        for index, obj in enumerate(robot.collision_model.geometryObjects):
            placement = geometry_data.oMg[index]
            np.testing.assert_allclose(placement.translation, mj_data.geom(obj.name).xpos, atol=1e-5)
            np.testing.assert_allclose(placement.rotation, mj_data.geom(obj.name).xmat.reshape(3, 3), atol=1e-4)


def test_frames_are_inlined_with_their_pose(tmp_path):
    source = tmp_path / "nested.xml"
    source.write_text(
        """<mujoco><worldbody><body name="a" pos="0.1 0 0.3"><joint name="j" axis="0 0 1"/>
        <geom type="sphere" size="0.01"/>
        <frame pos="0 0.2 0" quat="0.7071068 0.7071068 0 0"><frame pos="0.05 0 0" quat="0.7071068 0 0 0.7071068">
        <site name="deep" pos="0 0 0.1"/></frame></frame></body></worldbody></mujoco>"""
    )
    flat = tmp_path / "flat.xml"
    flat.write_text(flattened_mjcf(source))
    model = pin.buildModelFromMJCF(str(flat))
    data = model.createData()
    reference = mujoco.MjModel.from_xml_path(str(source))
    mj_data = mujoco.MjData(reference)
    for angle in (0.0, 0.7, -2.0):
        q = np.array([angle])
        mj_data.qpos[:] = q
        mujoco.mj_forward(reference, mj_data)
        pin.framesForwardKinematics(model, data, q)
        placement = data.oMf[model.getFrameId("deep")]
        np.testing.assert_allclose(placement.translation, mj_data.site("deep").xpos, atol=1e-6)
        np.testing.assert_allclose(placement.rotation, mj_data.site("deep").xmat.reshape(3, 3), atol=1e-6)


def test_bad_limits_are_rejected():
    with pytest.raises(ValueError, match="velocity limits must be > 0"):
        JointLimits(LOWER, UPPER, np.zeros(6), np.ones(6), np.ones(6))


# -- inverse kinematics ----------------------------------------------------------------------------


@pytest.mark.parametrize("tool", ["pusher", "gripper"])
def test_ik_round_trips_random_reachable_poses(tool):
    robot = robot_model(tool)
    rng = np.random.default_rng(3)
    for _ in range(40):
        target = robot.frame_pose(rng.uniform(LOWER, UPPER))  # reachable by construction
        current = rng.uniform(LOWER, UPPER)
        result = solve_ik(robot, target, current, rng, lambda q: True)
        assert result.joints is not None
        assert robot.within_limits(result.joints)
        position_error, rotation_error = pose_error(robot, result.joints, pin.SE3(target))
        assert position_error < 1e-4 and rotation_error < 1e-3


def test_ik_prefers_the_solution_nearest_the_current_joints():
    robot = robot_model("pusher")
    target = robot.frame_pose(HOME)
    result = solve_ik(robot, target, HOME + 0.05, np.random.default_rng(0), lambda q: True)
    np.testing.assert_allclose(result.joints, HOME, atol=1e-3)  # not another elbow or wrist solution


def test_ik_reports_an_unreachable_pose_with_its_residual():
    robot = robot_model("pusher")
    with pytest.raises(UnreachableTargetError, match="out of reach") as failed:
        solve_ik(robot, tool_down_pose(1.3, 0.0, 0.3), HOME, np.random.default_rng(0), lambda q: True)
    assert failed.value.position_residual_m > 0.3  # the arm falls ~0.5 m short


# -- collision checking ----------------------------------------------------------------------------


def test_known_colliding_and_free_configurations():
    checker = CollisionChecker(robot_model("pusher"), scene_obstacles([]))
    assert checker.is_free(HOME)
    assert ("tool/face", "table") in checker.colliding_pairs(np.zeros(6))  # q = 0 puts the tcp 15 mm into the table
    folded = np.array([0.0, 0.9, -0.4, 0.0, 1.2, 0.0])  # wrist folded back onto the base
    assert any("base_geom" in pair for pair in checker.colliding_pairs(folded))


def test_margins_and_target_margin():
    robot = robot_model("pusher")
    tcp = robot.frame_pose(HOME)[:3, 3]
    # A block whose top is 7 mm below the pusher face.
    block = Obstacle("block", "box", (0.05, 0.05, 0.02), (tcp[0], tcp[1], tcp[2] - 0.007 - 0.02))
    checker = CollisionChecker(robot, [block], CollisionMargins(safety_margin_m=0.01, target_margin_m=0.005))
    assert checker.colliding_pairs(HOME) == [("tool/face", "block")]  # within the 10 mm safety margin
    checker.set_target(["block"])
    assert checker.is_free(HOME)  # but clear of the 5 mm target margin


def test_collision_model_agrees_with_mujoco_contacts():
    objects = (
        SceneObject("box", "box", (0.06, 0.05, 0.08), (0.45, 0.15, 0.08)),
        SceneObject("cyl", "cylinder", (0.04, 0.1), (0.4, -0.2, 0.1)),
        SceneObject("ball", "sphere", (0.05,), (0.3, 0.0, 0.35)),
        SceneObject("vase", "capsule", (0.05, 0.08), (0.55, -0.05, 0.13), quaternion=(0.9239, 0.3827, 0.0, 0.0)),
    )
    robot = robot_model("gripper")
    tight = CollisionChecker(robot, scene_obstacles(objects), CollisionMargins(1e-4, 1e-4, 1e-4))
    loose = CollisionChecker(robot, scene_obstacles(objects), CollisionMargins(2e-3, 2e-3, 2e-3))
    model = build_world_spec(WorldConfig(tool="gripper", objects=objects)).compile()
    data = mujoco.MjData(model)
    arm = [model.jnt_qposadr[model.joint(name).id] for name in ARM_JOINTS]
    scene = {obj.name for obj in objects} | {"table"}
    rng = np.random.default_rng(4)
    contacts_seen = 0
    for q in rng.uniform(LOWER, UPPER, size=(400, 6)):
        data.qpos[:] = 0
        data.qpos[arm] = q
        mujoco.mj_forward(model, data)
        mujoco_pairs = set()
        for contact in data.contact[: data.ncon]:
            names = {model.geom(contact.geom1).name, model.geom(contact.geom2).name}
            hit, other = names & scene, names - scene
            if hit and other and "base_geom" not in other and contact.dist < -1e-4:
                mujoco_pairs.add((other.pop(), hit.pop()))
        contacts_seen += bool(mujoco_pairs)
        planner_pairs = {(a, b) for a, b in tight.colliding_pairs(q) if b in scene}
        assert mujoco_pairs <= planner_pairs, f"MuJoCo touches {mujoco_pairs - planner_pairs} the planner missed at {q}"
        if {(a, b) for a, b in loose.colliding_pairs(q) if b in scene} == set():
            assert not mujoco_pairs
    assert contacts_seen > 50  # the comparison saw plenty of contacts


def _collides(shape_a, pose_a: np.ndarray, shape_b, pose_b: np.ndarray, margin: float) -> bool:
    request, result = coal.CollisionRequest(), coal.CollisionResult()
    request.security_margin = margin
    transform_a = coal.Transform3s(pose_a[:3, :3], pose_a[:3, 3])
    transform_b = coal.Transform3s(pose_b[:3, :3], pose_b[:3, 3])
    return coal.collide(shape_a, transform_a, shape_b, transform_b, request, result) > 0


def _at(x: float, y: float, z: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, y, z)
    return pose


def test_height_field_cells_stand_where_their_indices_say():
    heights = np.zeros((5, 10))
    heights[1, 7] = 0.1  # row 1 (y), column 7 (x): centre at (0.3 + 7.5 * 0.02, -0.1 + 1.5 * 0.02)
    field = HeightField("field", 0.02, heights, (0.3, -0.1), -0.01)
    geometry, placement = field.collision_geometry(), field.placement().homogeneous
    probe = coal.Sphere(0.004)
    assert _collides(probe, _at(0.45, -0.07, 0.09), geometry, placement, 0.0)  # inside the raised column
    assert not _collides(probe, _at(0.45, -0.07, 0.11), geometry, placement, 0.0)  # 6 mm above its top
    assert not _collides(probe, _at(0.45, -0.01, 0.09), geometry, placement, 0.0)  # row 3, the mirror image of row 1
    assert not _collides(probe, _at(0.29, -0.07, 0.005), geometry, placement, 0.0)  # beside the field
    assert field.size_xy == pytest.approx((0.2, 0.1))


@pytest.mark.parametrize(
    ("heights", "cell", "message"),
    [
        (np.zeros(4), 0.01, r"a \(ny, nx\) array"),
        (np.full((2, 2), np.nan), 0.01, "finite"),
        (np.zeros((2, 2)), 0.0, "positive length"),
        (np.full((2, 2), -0.5), 0.01, "below min_height"),
    ],
)
def test_malformed_height_fields_say_what_is_wrong(heights, cell, message):
    with pytest.raises(PlannerError, match=message):
        HeightField("field", cell, heights, (0.0, 0.0), -0.01)


@pytest.mark.parametrize("tool", TOOLS)
def test_every_robot_geometry_kind_collides_with_a_height_field(tool):
    """coal pairs height fields with the robot's capsules, cylinders and boxes, margins included."""
    plateau = HeightField("plateau", 0.01, np.full((20, 20), 0.1), (-0.1, -0.1), -0.01)
    field, placement = plateau.collision_geometry(), plateau.placement().homogeneous
    kinds = set()
    for obj in robot_model(tool).collision_model.geometryObjects:
        shape = obj.geometry
        kinds.add(type(shape).__name__)
        shape.computeLocalAABB()
        bottom = shape.aabb_local.min_[2]
        for gap, expected in ((-0.005, True), (0.005, True), (0.015, False)):
            pose = _at(0.0, 0.0, 0.1 + gap - bottom)
            assert _collides(shape, pose, field, placement, 0.01) == expected, f"{obj.name} at a {gap} m gap"
    assert kinds == {"Capsule", "Cylinder", "Box"}


def test_a_raised_patch_under_the_tool_respects_the_margins():
    robot = robot_model("pusher")
    tcp = robot.frame_pose(HOME)[:3, 3]

    def patch(depth_below_face: float) -> HeightField:
        heights = np.zeros((40, 40))
        heights[19:22, 19:22] = tcp[2] - depth_below_face  # 3 x 3 cells centred under the pusher face
        return HeightField("field", 0.01, heights, (tcp[0] - 0.2, tcp[1] - 0.2), -0.01)

    margins = CollisionMargins(safety_margin_m=0.01, target_margin_m=0.005)
    near = CollisionChecker(robot, [patch(0.007)], margins)
    assert near.colliding_pairs(HOME) == [("tool/face", "field")]  # within the 10 mm safety margin
    near.set_target(["field"])
    assert near.is_free(HOME)  # but clear of the 5 mm target margin
    assert not CollisionChecker(robot, [patch(-0.01)], margins).is_free(HOME)  # the tool inside the patch
    assert CollisionChecker(robot, [patch(0.03)], margins).is_free(HOME)  # well clear


def test_a_height_field_covers_the_box_it_rasterises_and_little_more():
    """Random configurations near a box: the field (cells aligned with the box) collides wherever the
    box does, and only where the box, grown by one cell, would."""
    cell, margin = 0.01, 0.01
    box = Obstacle("box", "box", (0.05, 0.05, 0.05), (0.45, 0.0, 0.05))  # x 0.40..0.50, y -0.05..0.05, top 0.1
    heights = np.full((30, 30), -0.05)  # empty cells deep in the table, out of the way
    heights[10:20, 5:15] = 0.1
    field = HeightField("box", cell, heights, (0.35, -0.15), -0.05)
    robot = robot_model("pusher")
    table = CollisionChecker(robot, scene_obstacles([]), CollisionMargins(0.03, 0.03, 0.03))
    exact = CollisionChecker(robot, [box], CollisionMargins(margin, margin, margin))
    grown = CollisionChecker(robot, [box], CollisionMargins(margin + 1.5 * cell, margin, margin))
    rastered = CollisionChecker(robot, [field], CollisionMargins(margin, margin, margin))
    goal = solve_ik(robot, tool_down_pose(0.45, 0.0, 0.13), HOME, np.random.default_rng(0), lambda q: True).joints
    rng = np.random.default_rng(5)
    hits = misses = 0
    for q in goal + rng.normal(0.0, 0.15, size=(300, 6)):
        if not table.is_free(q):  # the field's floor lies inside the table
            continue
        box_hit = any(b == "box" for _, b in exact.colliding_pairs(q))
        field_hit = any(b == "box" for _, b in rastered.colliding_pairs(q))
        assert field_hit or not box_hit, f"the field misses the box at {q}"
        if field_hit:
            assert any(b == "box" for _, b in grown.colliding_pairs(q)), f"the field reaches past the grown box at {q}"
        hits, misses = hits + field_hit, misses + (not field_hit)
    assert hits > 30 and misses > 30  # both outcomes were seen


def test_straight_motion_through_a_thin_wall_is_not_free(wall_planner):
    checker = wall_planner.checker
    rng = np.random.default_rng(0)
    left = solve_ik(wall_planner.robot, tool_down_pose(0.45, -0.12, 0.08), HOME, rng, checker.is_free).joints
    right = solve_ik(wall_planner.robot, tool_down_pose(0.45, 0.12, 0.08), left, rng, checker.is_free).joints
    assert checker.is_free(left) and checker.is_free(right)
    assert not checker.motion_is_free(left, right)


def test_planned_paths_clear_every_obstacle_between_checks(wall_planner):
    rng = np.random.default_rng(0)
    left = solve_ik(wall_planner.robot, tool_down_pose(0.45, -0.12, 0.08), HOME, rng, wall_planner.checker.is_free)
    plan = wall_planner.plan(left.joints, tool_down_pose(0.45, 0.12, 0.08), seed=0)
    assert len(plan.waypoints) > 2  # it had to go round the wall
    dense = CollisionChecker(wall_planner.robot, wall_planner.checker.obstacles, CollisionMargins(1e-4, 1e-4, 1e-4))
    for a, b in itertools.pairwise(plan.waypoints):
        for s in np.linspace(0.0, 1.0, 400):
            assert dense.is_free(a + s * (b - a)), f"path touches {dense.colliding_pairs(a + s * (b - a))}"


# -- trajectories ----------------------------------------------------------------------------------


def test_trajectory_respects_limits_and_follows_the_path(wall_planner):
    rng = np.random.default_rng(1)
    left = solve_ik(wall_planner.robot, tool_down_pose(0.45, -0.12, 0.08), HOME, rng, wall_planner.checker.is_free)
    plan = wall_planner.plan(left.joints, tool_down_pose(0.45, 0.12, 0.08), seed=1)
    ratios = limit_ratios(plan.timed)
    assert max(ratios.values()) <= 1.0 and min(ratios.values()) > 0.3  # near the limits, never beyond
    trajectory = plan.trajectory
    assert trajectory.rate_hz == 30.0
    np.testing.assert_allclose(np.diff(trajectory.times_s), 1 / 30.0)
    np.testing.assert_allclose(trajectory.positions[0], plan.start)
    np.testing.assert_allclose(trajectory.positions[-1], plan.goal)
    np.testing.assert_allclose(trajectory.velocities[-1], 0.0, atol=1e-9)
    limits = wall_planner.robot.limits
    assert (trajectory.positions >= limits.lower).all() and (trajectory.positions <= limits.upper).all()
    # Every sample lies on one of the straight segments that were checked.
    for q in plan.timed.sample(200.0).positions:
        distances = [_distance_to_segment(q, a, b) for a, b in itertools.pairwise(plan.waypoints)]
        assert min(distances) < 1e-7


def test_time_parameterisation_on_a_random_path():
    limits = xarm6_limits()
    waypoints = np.random.default_rng(5).uniform(LOWER / 3, UPPER / 3, size=(6, 6))
    timed = TimedPath(waypoints, limits)
    assert max(limit_ratios(timed).values()) <= 1.0
    for k, start in enumerate(timed.starts_s):
        np.testing.assert_allclose(timed.at(start)[0], waypoints[k], atol=1e-9)  # passes every waypoint


def _distance_to_segment(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    s = np.clip((q - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(q - (a + s * (b - a))))


# -- the planner -----------------------------------------------------------------------------------


def test_same_seed_same_plan(wall_planner):
    rng = np.random.default_rng(0)
    left = solve_ik(wall_planner.robot, tool_down_pose(0.45, -0.12, 0.08), HOME, rng, wall_planner.checker.is_free)
    target = tool_down_pose(0.45, 0.12, 0.08)
    first = wall_planner.plan(left.joints, target, seed=7)
    again = wall_planner.plan(left.joints, target, seed=7)
    assert len(first.waypoints) > 2  # OMPL's sampling was involved, not just the straight motion
    np.testing.assert_array_equal(first.waypoints, again.waypoints)
    np.testing.assert_array_equal(first.trajectory.positions, again.trajectory.positions)
    fresh = MotionPlanner(wall_planner.robot, wall_planner.checker.obstacles, wall_planner.config)
    np.testing.assert_array_equal(fresh.plan(left.joints, target, seed=7).waypoints, first.waypoints)


def test_plan_reaches_the_target_pose():
    planner = motion_planner("eraser", [])
    target = tool_down_pose(0.5, -0.2, 0.1)
    plan = planner.plan(HOME, target, seed=0)
    np.testing.assert_allclose(planner.robot.frame_pose(plan.trajectory.positions[-1]), target, atol=2e-4)


def test_impossible_requests_say_which_problem(wall_planner):
    with pytest.raises(UnreachableTargetError, match="out of reach"):
        wall_planner.plan(HOME, tool_down_pose(1.2, 0.3, 0.2))
    with pytest.raises(TargetInCollisionError, match="wall"):
        wall_planner.plan(HOME, tool_down_pose(0.45, 0.0, 0.12))  # inside the wall
    with pytest.raises(StartInCollisionError, match="table"):
        wall_planner.plan(np.zeros(6), tool_down_pose(0.45, -0.12, 0.08))  # tool in the table
    with pytest.raises(InvalidStartError, match="joint2"):
        wall_planner.plan(np.array([0.0, 2.5, -1.0, 0.0, 1.3, 0.0]), tool_down_pose(0.45, -0.12, 0.08))


def test_an_approached_object_may_be_left_from_within_the_safety_margin(wall_planner):
    rng = np.random.default_rng(2)
    near = tool_down_pose(0.45, 0.0, 0.248)  # pusher face 8 mm above the top of the wall
    approach = solve_ik(wall_planner.robot, near, HOME, rng, lambda q: True).joints
    checker = wall_planner.checker
    checker.set_target()
    assert checker.colliding_pairs(approach) == [("tool/face", "wall")]  # inside the 10 mm safety margin
    plan = wall_planner.plan(approach, tool_down_pose(0.45, -0.15, 0.1), seed=0)
    assert len(plan.trajectory.positions) > 1
    with pytest.raises(StartInCollisionError, match="wall"):  # but not from within the 5 mm target margin
        wall_planner.plan(
            solve_ik(wall_planner.robot, tool_down_pose(0.45, 0.0, 0.243), approach, rng, lambda q: True).joints, near
        )
