"""The URDFs shipped in configs/urdf/: they load in pinocchio and yourdfpy, are physical,
and match the makers' published kinematics (see configs/urdf/README.md for sources)."""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import pinocchio as pin
import pytest

URDF_DIR = Path(__file__).resolve().parents[1] / "configs" / "urdf"
INTERBOTIX = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
KOCH = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
FRAME_ONLY_LINKS = {"ee_link"}  # pure frames: no inertial on purpose


@dataclass(frozen=True)
class Spec:
    """What each file must be: joint names in order, a plausible total mass, the published
    end-effector position at the zero pose, the published reach (shoulder axis to the
    end-effector point, arm stretched) and the joints that carry the arm."""

    file: str
    joints: tuple[str, ...]
    mass_kg: tuple[float, float]
    ee_zero_m: tuple[float, float, float]
    ee_tol_m: float
    shoulder: str | None = None  # first pitch joint; gravity must load it at zero pose
    elbow: str | None = None
    wrist: str | None = None
    reach_m: float | None = None


SPECS = [
    # bar tip: 0.1 m out on a vertical shaft (bar size estimated, see README)
    Spec("xm430_link.urdf", ("joint1",), (0.05, 0.3), (0.100, 0.0, 0.0335), 1e-6),
    # ROBOTIS origins: x 0.012+0.024+0.124+0.126, z 0.0595+0.128; reach 380 mm (e-Manual)
    Spec(
        "openmanipulator_x.urdf",
        ("joint1", "joint2", "joint3", "joint4", "gripper"),
        (0.5, 0.8),
        (0.286, 0.0, 0.1875),
        1e-6,
        "joint2",
        "joint3",
        "joint4",
        0.380,
    ),
    # Trossen product-of-exponentials home configuration M; reach 650 / 750 mm
    Spec(
        "widowx_250.urdf",
        INTERBOTIX,
        (1.5, 3.5),
        (0.458325, 0.0, 0.36065),
        1e-6,
        "shoulder",
        "elbow",
        "wrist_angle",
        0.650,
    ),
    Spec(
        "vx300s.urdf", INTERBOTIX, (2.5, 5.0), (0.536494, 0.0, 0.42705), 1e-6, "shoulder", "elbow", "wrist_angle", 0.750
    ),
    # maker's MuJoCo model: x 0.0135+0.091+0.04+0.07 (pads), z 0.055+0.108+0.0035; no published reach
    Spec(
        "koch_follower.urdf", KOCH, (0.2, 0.6), (0.2145, 0.0, 0.1665), 1e-6, "shoulder_lift", "elbow_flex", "wrist_flex"
    ),
    Spec(
        "koch_leader.urdf", KOCH, (0.15, 0.5), (0.2145, 0.0, 0.1665), 1e-6, "shoulder_lift", "elbow_flex", "wrist_flex"
    ),
]
IDS = [s.file for s in SPECS]


@pytest.fixture(params=SPECS, ids=IDS)
def spec(request: pytest.FixtureRequest) -> Spec:
    return request.param


def _model(spec: Spec) -> tuple[pin.Model, pin.Data]:
    model = pin.buildModelFromUrdf(str(URDF_DIR / spec.file))
    return model, model.createData()


def _xml(spec: Spec) -> ET.Element:
    return ET.parse(URDF_DIR / spec.file).getroot()


def _inertia(el: ET.Element) -> tuple[float, np.ndarray]:
    mass_el, inertia_el = el.find("mass"), el.find("inertia")
    assert mass_el is not None and inertia_el is not None, "an <inertial> has <mass> and <inertia>"
    mass = float(mass_el.attrib["value"])
    a = {k: float(v) for k, v in inertia_el.attrib.items()}
    tensor = np.array([[a["ixx"], a["ixy"], a["ixz"]], [a["ixy"], a["iyy"], a["iyz"]], [a["ixz"], a["iyz"], a["izz"]]])
    return mass, tensor


def test_every_shipped_urdf_is_covered() -> None:
    assert sorted(p.name for p in URDF_DIR.glob("*.urdf")) == sorted(IDS)


def test_pinocchio_loads_with_the_documented_joint_names(spec: Spec) -> None:
    model, _ = _model(spec)
    assert tuple(model.names)[1:] == spec.joints
    assert model.nq == model.nv == len(spec.joints)  # one DoF each: no mimic, no continuous joints
    assert model.existFrame("ee_link") and model.existFrame("base_link")


def test_every_link_has_positive_mass_and_a_physical_inertia(spec: Spec) -> None:
    root = _xml(spec)
    links = root.findall("link")
    assert {link.get("name") for link in links} >= {"base_link", "ee_link"}
    for link in links:
        name = link.get("name")
        inertial = link.find("inertial")
        if name in FRAME_ONLY_LINKS:
            assert inertial is None, f"{spec.file}: {name} is a pure frame and must carry no mass"
            continue
        assert inertial is not None, f"{spec.file}: link {name} has no <inertial>"
        mass, tensor = _inertia(inertial)
        assert mass > 0, f"{spec.file}: link {name} mass {mass}"
        principal = np.linalg.eigvalsh(tensor)
        assert principal.min() > 0, f"{spec.file}: link {name} inertia not positive definite: {principal}"
        a, b, c = np.sort(principal)
        assert a + b >= c * (1 - 1e-9), f"{spec.file}: link {name} violates the triangle inequality: {principal}"
    model, _ = _model(spec)
    for body in model.inertias[1:]:  # the moving bodies, fixed children merged in
        assert body.mass > 0


def test_only_primitive_shapes(spec: Spec) -> None:
    geometries = _xml(spec).findall(".//geometry")
    assert geometries, "nothing to draw"
    for g in geometries:
        kinds = {child.tag for child in g}
        assert kinds and kinds <= {"box", "cylinder", "sphere"}, f"{spec.file}: geometry {kinds}"


def test_joint_limits_are_finite_and_ordered(spec: Spec) -> None:
    model, _ = _model(spec)
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    assert np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))
    assert np.all(lower < upper)
    assert np.all(upper - lower <= 2 * math.pi + 1e-9)  # at most one turn
    assert np.all(model.effortLimit > 0) and np.all(np.isfinite(model.effortLimit))
    assert np.all(model.velocityLimit > 0) and np.all(np.isfinite(model.velocityLimit))
    # the maker's zero pose lies inside the limits
    assert np.all(lower <= 0) and np.all(upper >= 0)


def test_total_mass_is_plausible(spec: Spec) -> None:
    model, _ = _model(spec)
    total = sum(body.mass for body in model.inertias)
    lo, hi = spec.mass_kg
    assert lo <= total <= hi, f"{spec.file}: total mass {total:.3f} kg outside [{lo}, {hi}]"


def test_gravity_at_zero_pose(spec: Spec) -> None:
    model, data = _model(spec)
    g = pin.computeGeneralizedGravity(model, data, pin.neutral(model))
    assert np.all(np.isfinite(g))
    first = spec.joints[0]
    # the first joint of every rig turns about the vertical: gravity cannot load it
    assert abs(g[model.getJointId(first) - 1]) < 1e-9
    if spec.shoulder is None:
        assert np.allclose(g, 0.0, atol=1e-9)
        return
    tau = abs(g[model.getJointId(spec.shoulder) - 1])
    assert tau > 0.05, f"{spec.file}: shoulder gravity torque {tau:.4f} N m at the outstretched zero pose"
    # the arm can hold itself: every holding torque is below that joint's effort limit
    assert np.all(np.abs(g) < model.effortLimit), (g, model.effortLimit)


def test_end_effector_at_zero_pose_matches_the_published_position(spec: Spec) -> None:
    model, data = _model(spec)
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    ee = data.oMf[model.getFrameId("ee_link")]
    np.testing.assert_allclose(ee.translation, spec.ee_zero_m, atol=spec.ee_tol_m)
    np.testing.assert_allclose(ee.rotation, np.eye(3), atol=1e-9)  # x forward, z up at zero


@pytest.mark.parametrize("spec", [s for s in SPECS if s.reach_m is not None], ids=lambda s: s.file)
def test_reach_matches_the_published_figure(spec: Spec) -> None:
    """Sum of the shoulder-elbow-wrist-end-effector segments (collinear beyond the elbow at
    zero pose) against the maker's reach; Koch and the bench publish none."""
    model, data = _model(spec)
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    points = [data.oMi[model.getJointId(j)].translation for j in (spec.shoulder, spec.elbow, spec.wrist)]
    points.append(data.oMf[model.getFrameId("ee_link")].translation)
    reach = sum(float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(points))
    assert reach == pytest.approx(spec.reach_m, rel=0.05), f"{spec.file}: stretched reach {reach:.4f} m"


def test_openmanipulator_stretched_horizontally_reaches_380_mm() -> None:
    """Straighten the OMX forward (upper arm tilted onto the horizontal, elbow undoing the
    24 mm offset angle): the end effector lies 380 mm ahead of joint2, at its height."""
    spec = SPECS[1]
    model, data = _model(spec)
    tilt = math.atan2(0.128, 0.024)  # the upper arm's 24 mm / 128 mm offset
    q = np.array([0.0, tilt, -tilt, 0.0, 0.0])
    pin.framesForwardKinematics(model, data, q)
    shoulder = data.oMi[model.getJointId("joint2")].translation
    ee = data.oMf[model.getFrameId("ee_link")].translation
    # 130.2 + 124 + 126 mm; the e-Manual rounds it to 380 mm
    np.testing.assert_allclose(ee - shoulder, [0.380, 0.0, 0.0], atol=1e-3)


def test_pitch_joints_tilt_the_arm_the_documented_way() -> None:
    """Interbotix/OMX: positive shoulder tilts forward and down; Koch keeps the maker's
    axis (-y here): positive shoulder_lift lifts the arm up and back."""
    for spec, sign in ((SPECS[1], -1.0), (SPECS[2], -1.0), (SPECS[3], -1.0), (SPECS[4], +1.0)):
        model, data = _model(spec)
        q = pin.neutral(model)
        q[model.getJointId(spec.shoulder) - 1] = 0.3
        pin.framesForwardKinematics(model, data, q)
        z_tilted = data.oMf[model.getFrameId("ee_link")].translation[2]
        assert math.copysign(1.0, z_tilted - spec.ee_zero_m[2]) == sign, spec.file


def test_yourdfpy_loads_the_scene_and_agrees_with_pinocchio(spec: Spec) -> None:
    yourdfpy = pytest.importorskip("yourdfpy")
    robot = yourdfpy.URDF.load(str(URDF_DIR / spec.file))  # build_scene_graph / load_meshes defaults
    assert tuple(robot.actuated_joint_names) == spec.joints
    assert robot.scene is not None and len(robot.scene.geometry) > 0
    model, data = _model(spec)
    rng = np.random.default_rng(7)
    for _ in range(3):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        robot.update_cfg(q)
        t_ydf = robot.get_transform("ee_link", "base_link")
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(t_ydf, data.oMf[model.getFrameId("ee_link")].homogeneous, atol=1e-9)


def test_readme_documents_every_urdf_and_its_joints() -> None:
    text = (URDF_DIR / "README.md").read_text()
    for spec in SPECS:
        assert f"`{spec.file}`" in text, spec.file
        assert ", ".join(spec.joints) in text, f"README: joint order of {spec.file}"


@pytest.fixture(scope="module")
def viser_server():
    viser = pytest.importorskip("viser")
    server = viser.ViserServer(host="127.0.0.1", port=_free_port())
    yield server
    server.stop()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_viser_urdf_builds_the_3d_view(spec: Spec, viser_server) -> None:
    """The UI's path: viser.extras.ViserUrdf on a real (loopback) server, then a pose update."""
    yourdfpy = pytest.importorskip("yourdfpy")
    from viser.extras import ViserUrdf

    robot = yourdfpy.URDF.load(str(URDF_DIR / spec.file))
    view = ViserUrdf(viser_server, robot, root_node_name="/" + spec.file.removesuffix(".urdf"))
    assert tuple(view.get_actuated_joint_names()) == spec.joints
    model, _ = _model(spec)
    limits = view.get_actuated_joint_limits()
    lower, upper = [limits[j][0] for j in spec.joints], [limits[j][1] for j in spec.joints]
    assert None not in lower and None not in upper, limits  # every actuated joint has limits
    np.testing.assert_allclose(cast(list[float], lower), model.lowerPositionLimit)
    np.testing.assert_allclose(cast(list[float], upper), model.upperPositionLimit)
    view.update_cfg(0.5 * (model.lowerPositionLimit + model.upperPositionLimit))
