"""What the experts and the ground truth read from the simulator: poses and contacts.

Poses are world-frame; quaternions ``xyzw``. Contacts are taken from MuJoCo's contact list of the
current state (after ``mj_forward``), so they are a function of the saved state.
"""

from __future__ import annotations

import numpy as np

from ..geometry import quat_to_matrix
from .env import SimError, task_spec

#: A contact counts when the surfaces are closer than this (metres; negative = penetrating).
CONTACT_DISTANCE = 1e-3
#: Square nut (square-nut.xml): half thickness, and the half width of its square hole.
NUT_HALF_THICKNESS = 0.01
NUT_HOLE_HALF_WIDTH = 0.03325 - 0.0105


class Scene:
    """Named geometry of one environment: the object, its support, its goal, the fingers."""

    def __init__(self, env, task: str):
        self.env = env
        self.spec = task_spec(task)
        sim = env.sim
        model = sim.model
        robot = env.robots[0]
        self.site_id = robot.eef_site_id["right"]
        gripper = robot.gripper["right"]
        self.finger_geoms = []
        for side in ("left_finger", "right_finger"):
            names = gripper.important_geoms[side]
            self.finger_geoms.append(self._geom_ids(names))
        self.gripper_geoms = self._geom_ids(gripper.contact_geoms)
        name = self.spec.object_name
        self.object_body = model.body_name2id(_root_body(env, name))
        self.object_geoms = self._object_geoms(name)
        if self.spec.name == "can":
            self.support_geoms = self._body_collision_geoms("bin1")
            self.goal_geoms = self._body_collision_geoms("bin2")
            self.peg_geoms = np.zeros(0, dtype=int)
        else:
            self.support_geoms = self._body_collision_geoms("table")
            self.goal_geoms = self.support_geoms
            self.peg_geoms = self._body_collision_geoms("peg1")
        if self.object_geoms.size == 0:
            raise SimError(f"{self.spec.env_name}: object {name} has no collision geoms")

    # -- construction helpers -------------------------------------------------------------
    def _geom_ids(self, names) -> np.ndarray:
        model = self.env.sim.model
        return np.array(sorted(model.geom_name2id(n) for n in names), dtype=int)

    def _body_collision_geoms(self, body: str) -> np.ndarray:
        model = self.env.sim.model
        body_id = model.body_name2id(body)
        ids = [
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] == body_id and (model.geom_contype[g] or model.geom_conaffinity[g])
        ]
        return np.array(ids, dtype=int)

    def _object_geoms(self, name: str) -> np.ndarray:
        ids = []
        for obj in getattr(self.env, "objects", []) + getattr(self.env, "nuts", []):
            if obj.name == name:
                ids = [self.env.sim.model.geom_name2id(g) for g in obj.contact_geoms]
        return np.array(sorted(ids), dtype=int)

    # -- poses ----------------------------------------------------------------------------
    def site_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and rotation matrix of the gripper's grip_site (what OSC tracks)."""
        data = self.env.sim.data
        return data.site_xpos[self.site_id].copy(), data.site_xmat[self.site_id].reshape(3, 3).copy()

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        data = self.env.sim.data
        quat_wxyz = data.body_xquat[self.object_body]
        return data.body_xpos[self.object_body].copy(), quat_to_matrix(np.roll(quat_wxyz, -1))

    def body_pos(self, body: str) -> np.ndarray:
        model, data = self.env.sim.model, self.env.sim.data
        return data.body_xpos[model.body_name2id(body)].copy()

    def gripper_width(self) -> float:
        qpos = self.env._get_observations()["robot0_gripper_qpos"]
        return float(qpos[0] - qpos[-1])

    # -- contacts -------------------------------------------------------------------------
    def contact_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        data = self.env.sim.data
        n = data.ncon
        if n == 0:
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
        contact = data.contact
        close = contact.dist[:n] < CONTACT_DISTANCE
        return contact.geom1[:n][close], contact.geom2[:n][close]

    def touching(self, geoms_a: np.ndarray, geoms_b: np.ndarray, pairs=None) -> bool:
        if len(geoms_a) == 0 or len(geoms_b) == 0:
            return False
        g1, g2 = self.contact_pairs() if pairs is None else pairs
        in_a1, in_a2 = np.isin(g1, geoms_a), np.isin(g2, geoms_a)
        in_b1, in_b2 = np.isin(g1, geoms_b), np.isin(g2, geoms_b)
        return bool(np.any((in_a1 & in_b2) | (in_a2 & in_b1)))

    def peg_enclosed(self) -> bool:
        """The square nut's hole has come down over the peg's top (Square only).

        The nut's underside is below the peg top and the nut's centre lies within the hole's
        clearance of the peg axis: from here on the peg is inside the nut, touching or not.
        """
        if self.peg_geoms.size == 0:
            return False
        nut_pos, _ = self.object_pose()
        model, data = self.env.sim.model, self.env.sim.data
        geom = self.peg_geoms[0]
        peg_pos = data.geom_xpos[geom]
        peg_top = peg_pos[2] + model.geom_size[geom][2]
        horizontal = np.hypot(*(nut_pos[:2] - peg_pos[:2]))
        return bool(nut_pos[2] - NUT_HALF_THICKNESS < peg_top and horizontal < NUT_HOLE_HALF_WIDTH)

    def contacts(self) -> dict:
        """The contact facts the ground truth needs, for the current state."""
        pairs = self.contact_pairs()
        return {
            "held": (
                self.touching(self.object_geoms, self.finger_geoms[0], pairs)
                and self.touching(self.object_geoms, self.finger_geoms[1], pairs)
            ),
            "support": self.touching(self.object_geoms, self.support_geoms, pairs),
            "goal": self.touching(self.object_geoms, self.goal_geoms, pairs),
            "peg": (self.touching(self.object_geoms, self.peg_geoms, pairs) or self.peg_enclosed()),
        }


def _root_body(env, name: str) -> str:
    for obj in getattr(env, "objects", []) + getattr(env, "nuts", []):
        if obj.name == name:
            return obj.root_body
    raise SimError(f"{type(env).__name__}: no object named {name}")
