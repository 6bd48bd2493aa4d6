"""The hands-off poses of the lockstep check (server/tools/ff_check.py) and of the rig end-to-end
tests are clear of the emulated obstacles, and so is the straight joint-space path the test's
hand takes from one pose to the next: a hold test that leans on the box measures the contact,
not the feedforward (Koch's old last pose touched the block; the way to it brushed it)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_rigs_end_to_end import CASES

from agents.config import load_rig, shipped_config
from agents.sim.from_config import build_emulator
from server.tools.ff_check import POSES


def _world(rig_name: str):
    rig = load_rig(shipped_config(rig_name))
    return build_emulator(rig, rig.pairs[0].follower, clock="manual").world


def _contacts(world, q) -> float:
    world.reset(np.asarray(q, dtype=float))
    world.step(world.gravity_torque_n_m(), 1e-5)
    return float(np.abs(world.contact_torque_n_m()).max())


@pytest.mark.parametrize("rig_name", sorted(POSES))
def test_lockstep_poses_are_clear_of_the_obstacles(rig_name: str) -> None:
    world = _world(rig_name)
    touching = [q for q in POSES[rig_name] if _contacts(world, q) > 0.0]
    assert not touching, f"{rig_name}: these hands-off poses touch an obstacle: {touching}"


@pytest.mark.parametrize("rig_name", sorted(CASES))
def test_end_to_end_poses_and_the_paths_between_them_are_clear(rig_name: str) -> None:
    case = CASES[rig_name]
    world = _world(rig_name)
    path = [np.asarray(p, dtype=float) for p in (*case.poses, case.poses[0])]
    for a, b in itertools.pairwise(path):
        hits = [round(t, 2) for t in np.linspace(0.0, 1.0, 41) if _contacts(world, a + t * (b - a)) > 0.0]
        assert not hits, f"{rig_name}: the way from {a} to {b} touches an obstacle at t = {hits}"


def test_the_check_finds_a_pose_in_contact() -> None:
    """Koch's old last pose rests on the block: the check must see that."""
    assert _contacts(_world("koch"), [-0.5, -0.5, 0.9, 0.4, 0.0, 0.0]) > 0.01
