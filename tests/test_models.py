"""Every MJCF model compiles, follows the Menagerie conventions and steps 1 s of random controls cleanly."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from fcca_mj.sim import kinematics

MODELS = Path(__file__).resolve().parents[1] / "models"
ROBOTS = {"mecanum": MODELS / "mecanum" / "robot.xml", "turtlebot": MODELS / "turtlebot" / "robot.xml"}
ALL_XML = sorted(MODELS.glob("**/*.xml"))


def _random_rollout(model: mujoco.MjModel, seconds: float = 1.0, seed: int = 0) -> mujoco.MjData:
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(seed)
    lo, hi = model.actuator_ctrlrange.T if model.nu else (np.zeros(0), np.zeros(0))
    for _ in range(int(round(seconds / model.opt.timestep))):
        data.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(model, data)
    return data


def _on_floor(robot_xml: Path, z: float) -> mujoco.MjModel:
    scene = mujoco.MjSpec.from_file(str(MODELS / "arena" / "scene.xml"))
    child = mujoco.MjSpec.from_file(str(robot_xml))
    for key in list(child.keys):
        child.delete(key)
    scene.attach(child, frame=scene.worldbody.add_frame(pos=[0, 0, z]), prefix="r/")
    return scene.compile()


def test_models_are_found():
    names = {p.relative_to(MODELS).as_posix() for p in ALL_XML}
    assert {"mecanum/robot.xml", "turtlebot/robot.xml", "arena/scene.xml"} <= names


@pytest.mark.parametrize("path", ALL_XML, ids=lambda p: p.relative_to(MODELS).as_posix())
def test_compiles_and_steps_random_controls(path):
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.opt.timestep == pytest.approx(1 / 240)
    data = _random_rollout(model)
    assert not data.warning.number.any(), dict(zip(mujoco.mjtWarning.__members__, data.warning.number))
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_robot_on_floor_random_controls(name):
    model = _on_floor(ROBOTS[name], z={"mecanum": 0.04, "turtlebot": 0.035}[name])
    data = _random_rollout(model, seed=1)
    assert not data.warning.number.any()
    # still upright and on the floor (random wheel commands may push it around, not flip or sink it)
    assert 0.03 < data.qpos[2] < 0.05
    up = np.empty(9)
    mujoco.mju_quat2Mat(up, data.qpos[3:7])
    assert up[8] > 0.95


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_menagerie_conventions(name):
    path = ROBOTS[name]
    text = path.read_text()
    assert '<compiler angle="radian" autolimits="true"/>' in text
    spec = mujoco.MjSpec.from_file(str(path))
    model = spec.compile()
    root = model.body(1)
    assert spec.body(root.name).childclass == name
    assert model.nkey >= 1 and model.key(0).name == "home"
    assert model.key_qpos.shape[1] == model.nq
    for g in range(model.ngeom):
        if model.geom_group[g] == 2:  # visual
            assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0, model.geom(g).name
        else:
            assert model.geom_group[g] == 3, f"collision geom {model.geom(g).name!r} must be in group 3"
    joints = {model.joint(j).name for j in range(model.njnt)}
    for a in range(model.nu):
        assert model.actuator(a).name in joints  # actuators are named after their joints


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_home_keyframe_is_at_rest_on_the_floor(name):
    home_z = mujoco.MjModel.from_xml_path(str(ROBOTS[name])).key("home").qpos[2]
    model = _on_floor(ROBOTS[name], z=home_z)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mujoco.mj_step(model, data, nstep=240)
    assert abs(data.qpos[2] - home_z) < 2e-4
    assert np.abs(data.qvel).max() < 1e-3 and not data.warning.number.any()


def test_kinematics_constants_match_mjcf():
    mec = mujoco.MjModel.from_xml_path(str(ROBOTS["mecanum"]))
    tb = mujoco.MjModel.from_xml_path(str(ROBOTS["turtlebot"]))
    assert kinematics.MecanumGeometry.from_model(mec) == kinematics.MECANUM
    assert kinematics.DiffDriveGeometry.from_model(tb) == kinematics.TURTLEBOT


def test_footprints_and_masses():
    mec = mujoco.MjModel.from_xml_path(str(ROBOTS["mecanum"]))
    tb = mujoco.MjModel.from_xml_path(str(ROBOTS["turtlebot"]))
    g = kinematics.MECANUM
    half_x, half_y = g.half_length + g.wheel_radius, g.half_width + 0.0175  # tyre edge
    assert 0.33 <= 2 * np.hypot(half_x, half_y) <= 0.37  # footprint diagonal about 0.35 m
    assert 2.0 <= mec.body_subtreemass[1] <= 8.0
    assert tb.geom("base").size[0] == pytest.approx(0.175)
    assert 2.0 <= tb.body_subtreemass[1] <= 8.0


def test_arena_cameras_and_floor():
    model = mujoco.MjModel.from_xml_path(str(MODELS / "arena" / "scene.xml"))
    assert {model.camera(i).name for i in range(model.ncam)} >= {"top", "perspective"}
    floor = model.geom("floor")
    assert floor.type[0] == mujoco.mjtGeom.mjGEOM_PLANE
    assert floor.size[:2] == pytest.approx([10.0, 10.0])
    assert model.nlight >= 1


def test_mecanum_kinematics_roundtrip():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 3))
    w = kinematics.mecanum_ik(v[:, 0], v[:, 1], v[:, 2])
    assert w.shape == (5, 4)
    np.testing.assert_allclose(kinematics.mecanum_fk(w), v, atol=1e-12)
    # forward: all wheels equal; sideways left: fl, rr backwards
    np.testing.assert_allclose(kinematics.mecanum_ik(1.0, 0, 0), np.full(4, 25.0))
    np.testing.assert_allclose(kinematics.mecanum_ik(0, 1.0, 0), [-25.0, 25.0, 25.0, -25.0])
    dd = kinematics.diff_drive_ik(np.array([0.5, 0.0]), np.array([0.0, 1.0]))
    assert dd.shape == (2, 2)
    np.testing.assert_allclose(kinematics.diff_drive_fk(dd), [[0.5, 0.0], [0.0, 1.0]], atol=1e-12)
