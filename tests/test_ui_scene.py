"""server.ui.scene on a real (loopback) viser server: arms from URDFs, placements, obstacles, ghost."""

import time
from pathlib import Path

import numpy as np
import pytest
import viser
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.config import load_rig
from server.ui.placement import Placement
from server.ui.scene import RigScene, add_obstacles, load_urdf

ROOT = Path(__file__).resolve().parent.parent
XM430 = ROOT / "configs" / "xm430_pair.toml"
OMX = ROOT / "tests" / "data" / "omx_pair.toml"


@pytest.fixture()
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    yield s
    s.stop()


def _state(arm: str, q: list[float], goal: list[float]) -> wire.ArmState:
    n = len(q)
    return wire.ArmState(
        seq=1,
        stamp_ns=time.time_ns(),
        arm=arm,
        q_rad=q,
        dq_rad_s=[0.0] * n,
        current_a=[0.0] * n,
        hardware_error=[0] * n,
        servo=["position"] * n,
        torque_on=[True] * n,
        goal_position_rad=goal,
        goal_current_a=[0.0] * n,
    )


def _wxyz(view) -> list[np.ndarray]:
    return [np.array(f.wxyz) for f in view._joint_frames]


def test_both_arms_are_placed_apart_and_the_follower_has_a_ghost(server):
    scene = RigScene(server, load_rig(XM430))
    assert set(scene.arms) == {"leader", "follower"}
    p_l, p_f = (np.array(scene.placement_of(a).xyz_m) for a in ("leader", "follower"))
    assert np.linalg.norm(p_l - p_f) > 0.15, "arms drawn on top of each other"
    assert np.allclose(scene.arms["leader"].frame.position, p_l)
    assert scene.arms["follower"].ghost is not None and scene.arms["leader"].ghost is None


def test_pose_follows_the_state_and_the_ghost_follows_the_goal(server):
    scene = RigScene(server, load_rig(XM430))
    view = scene.arms["follower"]
    before, ghost_before = _wxyz(view.view), _wxyz(view.ghost)
    assert scene.update({"follower": _state("follower", [0.5], [0.5])}) == 1
    moved = _wxyz(view.view)
    assert any(not np.allclose(a, b) for a, b in zip(before, moved)), "the arm did not move"
    assert scene.update({"follower": _state("follower", [0.5], [0.5])}) == 0, "unchanged pose re-sent"
    scene.update({"follower": _state("follower", [0.5], [0.9])})
    assert all(np.allclose(a, b) for a, b in zip(_wxyz(view.view), moved)), "a goal change moved the arm"
    assert any(not np.allclose(a, b) for a, b in zip(ghost_before, _wxyz(view.ghost))), "ghost did not move"


def test_single_link_obstacle_is_a_wall_at_the_obstacle_angle(server):
    rig = load_rig(XM430)
    urdf = load_urdf(rig.resolve(rig.arm("follower").urdf))
    assert add_obstacles(server, rig, "follower", urdf, "/t/follower") == 1
    assert add_obstacles(server, rig, "leader", urdf, "/t/leader") == 0
    from server.ui.scene import _single_link_walls

    ((center, _, dims),) = _single_link_walls(rig, "follower", urdf)
    angle = np.arctan2(center[1], center[0])
    obstacle = rig.arm("follower").sim.single_link.obstacle_rad
    assert obstacle < angle < obstacle + 0.4, f"wall at {angle:.2f} rad, obstacle at {obstacle} rad"
    assert dims[0] > 0.05


def test_urdf_arm_obstacles_are_drawn_and_placements_can_be_given(server):
    rig = load_rig(OMX)
    scene = RigScene(server, rig, {"leader": Placement(xyz_m=(0.0, 0.5, 0.0), yaw_deg=90.0)})
    assert np.allclose(scene.arms["leader"].frame.position, (0.0, 0.5, 0.0))
    assert np.allclose(scene.arms["leader"].frame.wxyz, (np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)))
    urdf = load_urdf(rig.resolve(rig.arm("follower").urdf))
    assert add_obstacles(server, rig, "follower", urdf, "/t/omx") == 1
    assert scene.update({"leader": _state("leader", [0.3, 0.2, -0.1, 0.4, 0.0], [0.0] * 5)}) == 1


def test_placement_parse():
    assert Placement.parse("0,0.3,0.1").xyz_m == (0.0, 0.3, 0.1)
    assert Placement.parse("1,2,3,45").yaw_deg == 45.0
    for bad in ("1,2", "a,b,c", "1,2,3,4,5", "nan,0,0"):
        with pytest.raises(ValueError):
            Placement.parse(bad)


def test_arms_stand_where_the_config_puts_them_and_the_rest_in_a_row():
    """ALOHA's config places all four arms; without a base an arm joins the default row."""
    from agents.config import shipped_config
    from server.ui.scene import default_placements

    rig = load_rig(shipped_config("aloha"))
    urdfs = {a: load_urdf(rig.resolve(c.urdf)) for a, c in rig.arms.items()}
    place = default_placements(rig, urdfs)
    assert place["left_follower"].xyz_m == (0.0, 0.5, 0.0) and place["right_leader"].xyz_m == (-0.75, -0.5, 0.0)
    import msgspec

    arms = dict(rig.arms)
    arms["left_leader"] = msgspec.structs.replace(arms["left_leader"], base=None)
    place = default_placements(msgspec.structs.replace(rig, arms=arms), urdfs)
    assert place["left_leader"].xyz_m == (0.0, 0.0, 0.0)  # a row of one, at the origin
    assert place["left_follower"].xyz_m == (0.0, 0.5, 0.0)
