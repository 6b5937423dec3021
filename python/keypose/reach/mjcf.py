"""Compose the robot model that the reachability core loads (docs/reach.md, "Robot models").

robosuite builds its scenes in Python: it merges the arm, gripper and mount MJCF files, prefixes
names, places the base for the arena and compiles the result with MuJoCo 3.x. Its XML also uses
attributes that the MuJoCo 2.2 C API of the core does not know (``autolimits`` and others). So this
module instantiates the robosuite environment once, reads the *compiled* MuJoCo 3.x model and
writes a small, self-contained MJCF file that any MuJoCo 2.2+ accepts:

- the robot's kinematic tree with explicit body poses and inertials, the arm's hinge joints with
  their limits, and the gripper's grip site;
- gripper joints frozen at the opening robosuite resets them to (their pose baked into the bodies);
- only collision geometry: primitive shapes as they are, meshes as their convex hulls (what MuJoCo
  itself collides), simplified to within 1 mm, with vertices and faces inlined;
- the arena's static collision geometry (table, bins, pegs; not the floor) and the robot mount;
- ``<custom>`` entries naming the robot, gripper, task, arm joints, site, base pose (xyzw),
  workspace bounds and home configuration.

Only this module imports robosuite; the file it writes is what the C++ core reads.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from ..errors import KeyposeError
from ..outputs import write_text


class ReachError(KeyposeError):
    """Base class of the reachability errors (bad robot models, bad map files, bad poses)."""


class ReachUnavailable(ReachError, ImportError):
    """keypose was built without the reachability maps (CMake option KEYPOSE_WITH_REACH=OFF)."""


class ReachModelError(ReachError):
    """A robot, gripper or task name is unknown, or a robot model cannot be composed or loaded."""


#: Bumped whenever compose() writes a different file for the same inputs (invalidates caches).
COMPOSER_VERSION = 2
#: Largest distance (m) by which a simplified convex hull may fall inside the full hull.
HULL_TOLERANCE = 0.001


#: Robots with a reachability model, by robosuite name.
ROBOTS = ("Panda", "Kinova3", "UR5e")
#: Tasks whose arena places the robot, and the robosuite environment of each.
TASK_ENVS = {"can": "PickPlaceCan", "square": "NutAssemblySquare"}
#: Height of the workspace box above the arena's top surface, metres.
WORKSPACE_HEIGHT = 0.5
#: Margin added around the arena's table-top footprint, metres.
WORKSPACE_MARGIN = 0.0


def canonical_robot(name: str) -> str:
    """The robosuite spelling of a robot name (case-insensitive); unknown names are an error."""
    for robot in ROBOTS:
        if robot.lower() == str(name).lower():
            return robot
    raise ReachModelError(f"unknown robot {name!r}; choose one of {', '.join(ROBOTS)}")


def canonical_task(name: str) -> str:
    key = str(name).lower().replace("-", "_")
    aliases = {"pickplacecan": "can", "nutassemblysquare": "square"}
    key = aliases.get(key, key)
    if key not in TASK_ENVS:
        raise ReachModelError(f"unknown task {name!r}; choose one of {', '.join(TASK_ENVS)}")
    return key


def canonical_gripper(robot: str, gripper: str | None) -> str:
    """``None`` or ``"panda"`` is the Panda gripper (DESIGN §6); ``"default"`` the robot's own."""
    if gripper is None or str(gripper).lower() in ("panda", "pandagripper"):
        return "PandaGripper"
    if str(gripper).lower() == "default":
        return "default"
    return str(gripper)


@dataclass
class ComposedModel:
    """What :func:`compose` wrote and the facts it read from robosuite."""

    path: str
    robot: str
    task: str
    gripper: str  # the gripper's robosuite class name
    joints: list[str]  # arm joint names, in qpos order
    site: str  # the gripper site the map is about
    base_pose: np.ndarray  # (7,) base body position and xyzw quaternion, world frame
    bounds: np.ndarray  # (2, 3) workspace box [lo; hi], world frame, metres
    home: np.ndarray  # (dof,) robosuite's initial arm configuration, radians
    table_top: float  # height of the arena's top surface, metres
    obstacles: list[str] = field(default_factory=list)  # static bodies kept for collision


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=float).ravel())


def _quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _matrix_to_quat_wxyz(r: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=float).ravel())
    return q


def _hull(vertices: np.ndarray, tolerance: float = HULL_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of a point set, simplified: vertices and outward-oriented triangles.

    Greedy refinement: start from the extreme points along the axes and add the point farthest
    outside the current hull until none is more than ``tolerance`` (m) outside. The result lies
    inside the full hull and within ``tolerance`` of it, with far fewer vertices (collision
    checks cost about linear time in the vertex count).
    """
    from scipy.spatial import ConvexHull

    points = np.asarray(vertices, dtype=float)
    full = ConvexHull(points)
    candidates = points[np.unique(full.simplices)]
    chosen = sorted({int(i) for a in range(3) for i in (np.argmin(candidates[:, a]), np.argmax(candidates[:, a]))})
    # Make sure the seed set spans a volume.
    for extra in np.argsort(-np.linalg.norm(candidates - candidates.mean(0), axis=1)):
        if len(chosen) >= 4:
            try:
                ConvexHull(candidates[chosen])
                break
            except Exception:  # noqa: BLE001 - degenerate seed set, add a point
                pass
        if int(extra) not in chosen:
            chosen.append(int(extra))
    while True:
        hull = ConvexHull(candidates[chosen])
        outside = candidates @ hull.equations[:, :3].T + hull.equations[:, 3]
        distance = outside.max(axis=1)
        worst = int(np.argmax(distance))
        if distance[worst] <= tolerance or len(chosen) >= len(candidates):
            break
        chosen.append(worst)
    verts = candidates[chosen]
    used = np.unique(hull.simplices)
    remap = -np.ones(len(verts), dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices]
    verts = verts[used]
    # Orient every triangle so that its normal points along the hull facet's outward normal.
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    normal = np.cross(b - a, c - a)
    flip = np.einsum("ij,ij->i", normal, hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return verts, faces


def _make_env(robot: str, task: str, gripper: str):
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    from ..sim.env import SimError, import_robosuite

    try:
        suite = import_robosuite()
    except SimError as error:
        raise ReachModelError(f"composing robot models: {error}") from error
    try:
        env = suite.make(
            TASK_ENVS[task],
            robots=robot,
            gripper_types=gripper,
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            ignore_done=True,
        )
    except Exception as error:
        raise ReachModelError(
            f"robosuite cannot build {TASK_ENVS[task]} with robot {robot} and gripper {gripper}: {error}"
        ) from error
    env.reset()
    return env


def compose(
    robot: str, task: str, *, gripper: str | None = None, path: str | None = None, keep_obstacles: bool = True
) -> ComposedModel:
    """Write the robot model of ``robot`` in the arena of ``task`` to ``path`` (an MJCF file).

    The base pose, gripper opening and arena geometry are read from a robosuite environment
    built once here. ``gripper`` is ``None`` (the Panda gripper on every arm, DESIGN §6),
    ``"default"`` (the robot's own gripper) or a robosuite gripper class name. Writes atomically;
    returns what it wrote. ``path`` defaults to a temporary file.
    """
    import mujoco

    robot = canonical_robot(robot)
    task = canonical_task(task)
    gripper = canonical_gripper(robot, gripper)
    env = _make_env(robot, task, gripper)
    try:
        m = env.sim.model._model
        d = env.sim.data._data
        rob = env.robots[0]
        arm = rob.arms[0] if hasattr(rob, "arms") else "right"
        joint_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.joint(j).id) for j in rob.robot_joints]
        grip_obj = rob.gripper[arm] if isinstance(rob.gripper, dict) else rob.gripper
        gripper_class = type(grip_obj).__name__
        site_name = grip_obj.important_sites["grip_site"]
        xml, obstacles, table_top, bounds_xy = _write_xml(
            m,
            d,
            robot=robot,
            task=task,
            gripper=gripper_class,
            joint_names=joint_names,
            site_name=site_name,
            base_name=rob.robot_model.root_body,
            home=np.asarray(rob.init_qpos, dtype=float),
            keep_obstacles=keep_obstacles,
        )
        base_id = m.body(rob.robot_model.root_body).id
        base_pose = np.concatenate([d.xpos[base_id], d.xquat[base_id][[1, 2, 3, 0]]])
    finally:
        env.close()
    if path is None:
        fd, path = tempfile.mkstemp(prefix=f"keypose_{robot}_{task}_", suffix=".xml")
        os.close(fd)
    write_text(path, xml)
    lo = np.array([bounds_xy[0], bounds_xy[1], table_top])
    hi = np.array([bounds_xy[2], bounds_xy[3], table_top + WORKSPACE_HEIGHT])
    return ComposedModel(
        path=str(path),
        robot=robot,
        task=task,
        gripper=gripper_class,
        joints=joint_names,
        site=site_name,
        base_pose=base_pose,
        bounds=np.stack([lo, hi]),
        home=np.asarray(rob.init_qpos, dtype=float),
        table_top=table_top,
        obstacles=obstacles,
    )


def _write_xml(m, d, *, robot, task, gripper, joint_names, site_name, base_name, home, keep_obstacles):
    """The sanitised MJCF text, the obstacle bodies kept, the top surface and the xy footprint."""
    import mujoco

    def name(kind, i):
        return mujoco.mj_id2name(m, kind, i) or ""

    body_name = [name(mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)]
    base_id = body_name.index(base_name)
    children = {b: [] for b in range(m.nbody)}
    for b in range(1, m.nbody):
        children[int(m.body_parentid[b])].append(b)

    def subtree(root):
        out, stack = [], [root]
        while stack:
            b = stack.pop()
            out.append(b)
            stack.extend(reversed(children[b]))
        return out

    robot_bodies = set(subtree(base_id))
    arm_joint_ids = {m.joint(j).id for j in joint_names}
    for j in arm_joint_ids:
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ReachModelError(f"{robot}: arm joint {name(mujoco.mjtObj.mjOBJ_JOINT, j)} is not a hinge joint")

    # Static arena bodies with collision geometry (not the floor plane, not free objects).
    def moves(b):
        while b != 0:
            if m.body_jntnum[b] > 0:
                return True
            b = int(m.body_parentid[b])
        return False

    def collision_geoms(b):
        out = []
        for g in range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]):
            if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
                continue
            if m.geom_type[g] in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD):
                continue
            out.append(g)
        return out

    obstacles = []
    for b in range(1, m.nbody):
        if b in robot_bodies or moves(b) or not collision_geoms(b):
            continue
        if any(a in robot_bodies for a in _ancestors(m, b)):
            continue
        obstacles.append(b)

    # The arena's top surface and footprint: the highest top face among obstacle boxes, and the
    # xy extent of all obstacle geometry at or near that height.
    tops, boxes = [], []
    for b in obstacles:
        for g in collision_geoms(b):
            r = d.geom_xmat[g].reshape(3, 3)
            half = _geom_half_extent(m, g, r)
            centre = d.geom_xpos[g]
            tops.append(centre[2] + half[2])
            boxes.append((centre - half, centre + half))
    if not boxes:
        raise ReachModelError(f"{task}: the arena has no static collision geometry to place a workspace over")
    # Support surfaces: geoms whose horizontal extent is large (table tops and bin floors).
    surfaces = [(lo, hi) for lo, hi in boxes if min(hi[0] - lo[0], hi[1] - lo[1]) > 0.2]
    if not surfaces:
        surfaces = boxes
    table_top = float(max(hi[2] for lo, hi in surfaces if hi[2] < 1.5))
    footprint = [
        min(lo[0] for lo, hi in surfaces) - WORKSPACE_MARGIN,
        min(lo[1] for lo, hi in surfaces) - WORKSPACE_MARGIN,
        max(hi[0] for lo, hi in surfaces) + WORKSPACE_MARGIN,
        max(hi[1] for lo, hi in surfaces) + WORKSPACE_MARGIN,
    ]

    mesh_xml = []
    mesh_done = {}

    def mesh_asset(mesh_id):
        if mesh_id in mesh_done:
            return mesh_done[mesh_id]
        adr, num = m.mesh_vertadr[mesh_id], m.mesh_vertnum[mesh_id]
        verts, faces = _hull(np.asarray(m.mesh_vert[adr : adr + num], dtype=float))
        label = f"hull{len(mesh_done)}"
        mesh_xml.append(
            f'    <mesh name="{label}" vertex="{_fmt(verts)}" face="{" ".join(str(int(i)) for i in faces.ravel())}"/>'
        )
        mesh_done[mesh_id] = label
        return label

    def geom_xml(g, indent, pos=None, quat=None):
        gtype = int(m.geom_type[g])
        type_name = {
            mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
            mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
            mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
            mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
            mujoco.mjtGeom.mjGEOM_BOX: "box",
            mujoco.mjtGeom.mjGEOM_MESH: "mesh",
        }.get(gtype)
        if type_name is None:
            raise ReachModelError(f"geom {name(mujoco.mjtObj.mjOBJ_GEOM, g)}: unsupported type {gtype}")
        pos = m.geom_pos[g] if pos is None else pos
        quat = m.geom_quat[g] if quat is None else quat
        attrs = [f'type="{type_name}"']
        gname = name(mujoco.mjtObj.mjOBJ_GEOM, g)
        if gname:
            attrs.insert(0, f'name="{gname}"')
        if gtype == mujoco.mjtGeom.mjGEOM_MESH:
            attrs.append(f'mesh="{mesh_asset(int(m.geom_dataid[g]))}"')
        else:
            size = {
                mujoco.mjtGeom.mjGEOM_SPHERE: 1,
                mujoco.mjtGeom.mjGEOM_CAPSULE: 2,
                mujoco.mjtGeom.mjGEOM_CYLINDER: 2,
            }.get(gtype, 3)
            attrs.append(f'size="{_fmt(m.geom_size[g][:size])}"')
        attrs += [
            f'pos="{_fmt(pos)}"',
            f'quat="{_fmt(quat)}"',
            f'contype="{int(m.geom_contype[g])}"',
            f'conaffinity="{int(m.geom_conaffinity[g])}"',
            'group="0"',
        ]
        return f"{indent}<geom {' '.join(attrs)}/>"

    def body_frame(b):
        """Pose of body b in its parent's frame; gripper joints baked in at the current qpos."""
        has_arm = any(j in arm_joint_ids for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]))
        if m.body_jntnum[b] == 0 or has_arm:
            return np.asarray(m.body_pos[b]), np.asarray(m.body_quat[b])
        p = int(m.body_parentid[b])
        rp = d.xmat[p].reshape(3, 3)
        rel_pos = rp.T @ (d.xpos[b] - d.xpos[p])
        rel_rot = rp.T @ d.xmat[b].reshape(3, 3)
        return rel_pos, _matrix_to_quat_wxyz(rel_rot)

    lines = []

    def emit(b, indent):
        pos, quat = body_frame(b)
        lines.append(f'{indent}<body name="{body_name[b]}" pos="{_fmt(pos)}" quat="{_fmt(quat)}">')
        inner = indent + "  "
        if m.body_mass[b] > 0:
            lines.append(
                f'{inner}<inertial pos="{_fmt(m.body_ipos[b])}" '
                f'quat="{_fmt(m.body_iquat[b])}" mass="{float(m.body_mass[b])!r}" '
                f'diaginertia="{_fmt(np.maximum(m.body_inertia[b], 1e-8))}"/>'
            )
        for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
            if j not in arm_joint_ids:
                continue
            limited = bool(m.jnt_limited[j])
            attrs = [
                f'name="{name(mujoco.mjtObj.mjOBJ_JOINT, j)}"',
                'type="hinge"',
                f'pos="{_fmt(m.jnt_pos[j])}"',
                f'axis="{_fmt(m.jnt_axis[j])}"',
                f'limited="{"true" if limited else "false"}"',
            ]
            if limited:
                attrs.append(f'range="{_fmt(m.jnt_range[j])}"')
            lines.append(f"{inner}<joint {' '.join(attrs)}/>")
        for g in collision_geoms(b):
            lines.append(geom_xml(g, inner))
        for s in range(m.nsite):
            if m.site_bodyid[s] == b and name(mujoco.mjtObj.mjOBJ_SITE, s) == site_name:
                lines.append(
                    f'{inner}<site name="{site_name}" pos="{_fmt(m.site_pos[s])}" '
                    f'quat="{_fmt(m.site_quat[s])}" size="0.01"/>'
                )
        for c in children[b]:
            if c in robot_bodies:
                emit(c, inner)
        lines.append(f"{indent}</body>")

    # The robot's root is written in the world frame, at its pose in the arena.
    root_lines_start = len(lines)
    emit(base_id, "    ")
    lines[root_lines_start] = (
        f'    <body name="{base_name}" pos="{_fmt(d.xpos[base_id])}" quat="{_fmt(d.xquat[base_id])}">'
    )
    kept = []
    if keep_obstacles:
        for b in obstacles:
            kept.append(body_name[b] or f"body{b}")
            lines.append(f'    <body name="{kept[-1]}" pos="{_fmt(d.xpos[b])}" quat="{_fmt(d.xquat[b])}">')
            for g in collision_geoms(b):
                lines.append(geom_xml(g, "      "))
            lines.append("    </body>")

    base_pose = np.concatenate([d.xpos[base_id], d.xquat[base_id][[1, 2, 3, 0]]])
    lo = [footprint[0], footprint[1], table_top]
    hi = [footprint[2], footprint[3], table_top + WORKSPACE_HEIGHT]
    custom = [
        f'    <text name="keypose_robot" data="{robot}"/>',
        f'    <text name="keypose_gripper" data="{gripper}"/>',
        f'    <text name="keypose_task" data="{task}"/>',
        f'    <text name="keypose_site" data="{site_name}"/>',
        f'    <text name="keypose_joints" data="{" ".join(joint_names)}"/>',
        f'    <numeric name="keypose_base_pose" data="{_fmt(base_pose)}"/>',
        f'    <numeric name="keypose_bounds" data="{_fmt(lo + hi)}"/>',
        f'    <numeric name="keypose_home" data="{_fmt(home)}"/>',
    ]
    xml = "\n".join(
        [
            "<!-- Written by keypose.reach.mjcf from a robosuite environment; see docs/reach.md. -->",
            f'<mujoco model="keypose_reach_{robot}_{task}">',
            '  <compiler angle="radian" inertiafromgeom="false"/>',
            "  <custom>",
            *custom,
            "  </custom>",
            "  <asset>",
            *mesh_xml,
            "  </asset>",
            "  <worldbody>",
            *lines,
            "  </worldbody>",
            "</mujoco>",
            "",
        ]
    )
    return xml, kept, table_top, footprint


def _ancestors(m, b):
    out = []
    while b != 0:
        b = int(m.body_parentid[b])
        out.append(b)
    return out


def _geom_half_extent(m, g, r):
    """Half extent of geom g's world-aligned bounding box (r: its world rotation)."""
    import mujoco

    gtype = m.geom_type[g]
    size = m.geom_size[g]
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        local = size[:3]
    elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        local = np.array([size[0], size[0], size[1]])
    elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        local = np.array([size[0], size[0], size[1] + size[0]])
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        local = np.full(3, size[0])
    else:
        local = np.full(3, m.geom_rbound[g])
    return np.abs(r) @ local
