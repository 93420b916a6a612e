"""Geometry queries on a live LIBERO scene (privileged state), for the oracle and for DAgger tools.

All positions are world-frame metres; boxes are axis-aligned world boxes ``(lo (3,), hi (3,))``
built from MuJoCo's per-geom local AABBs (``model.geom_aabb``) of an object's geoms. Rotation
matrices are ``(3, 3)``; the end effector is robosuite's grip site.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


class Scene:
    """Live views of one LIBERO env's sim: eef, gripper, objects, sites, joints."""

    def __init__(self, env):
        self.env = env  # eval.libero_env.LiberoEnv
        self.dom = env.domain
        self.model = self.dom.sim.model
        self.data = self.dom.sim.data
        self.robot = self.dom.robots[0]

    # ---------------------------------------------------------------- robot
    @property
    def eef(self) -> np.ndarray:
        """Grip-site position ``(3,)``."""
        return self.data.site_xpos[self.robot.eef_site_id].copy()

    @property
    def eef_mat(self) -> np.ndarray:
        """Grip-site orientation ``(3, 3)`` (columns: site axes in world)."""
        return self.data.site_xmat[self.robot.eef_site_id].reshape(3, 3).copy()

    @property
    def finger_qpos(self) -> np.ndarray:
        """The two finger joint positions ``(2,)`` (m; open ~ +-0.04, closed ~ 0)."""
        return self.data.qpos[self.robot._ref_gripper_joint_pos_indexes].copy()

    # ---------------------------------------------------------------- objects
    def body_id(self, name: str) -> int:
        return self.dom.obj_body_id[name]

    def pos(self, name: str) -> np.ndarray:
        """Centre of an object / fixture body or of a region site."""
        if name in self.dom.obj_body_id:
            return self.data.body_xpos[self.dom.obj_body_id[name]].copy()
        return self.data.get_site_xpos(name).copy()

    def mat(self, name: str) -> np.ndarray:
        """Orientation ``(3, 3)`` of an object / fixture body or of a region site."""
        if name in self.dom.obj_body_id:
            return self.data.body_xmat[self.dom.obj_body_id[name]].reshape(3, 3).copy()
        return self.data.get_site_xmat(name).reshape(3, 3).copy()

    def region_box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World box ``(lo, hi)`` of a region site, as LIBERO's ``in`` test sees it.

        LIBERO's ``SiteObject.in_box``: half extents ``|R @ size|`` (``R`` the site's world orientation)
        around the site's centre, the floor lowered by 1 cm; an object is ``in`` when its body
        position lies strictly inside.
        """
        half = np.abs(self.mat(name) @ np.asarray(self.dom.object_sites_dict[name].size, dtype=float))
        centre = self.pos(name)
        lo, hi = centre - half, centre + half
        lo[2] -= 0.01
        return lo, hi

    @cached_property
    def _body_tree(self) -> dict[int, list[int]]:
        """Root body id -> every body id in its subtree (an object's links)."""
        parent = self.model.body_parentid
        out: dict[int, list[int]] = {}
        for b in range(self.model.nbody):
            root = b
            chain = [b]
            while parent[root] != 0 and root not in self.dom.obj_body_id.values():
                root = parent[root]
                chain.append(root)
            out.setdefault(root, []).append(b)
        return out

    def geoms_of(self, name: str, collision_only: bool = True) -> list[int]:
        """Geom ids of an object / fixture (all its bodies); collision geoms only by default."""
        root = self.dom.obj_body_id[name]
        bodies = set(self._body_tree.get(root, [root]))
        ids = [g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] in bodies]
        if collision_only:
            ids = [g for g in ids if self.model.geom_contype[g] != 0 or self.model.geom_conaffinity[g] != 0]
        return ids

    def geom_corners(self, geoms: list[int]) -> np.ndarray:
        """World positions ``(8 * n, 3)`` of the corners of each geom's local AABB."""
        aabb = self.model.geom_aabb[geoms]  # (n, 6): centre (3), half sizes (3), geom frame
        local = aabb[:, None, :3] + aabb[:, None, 3:] * _CORNERS[None]  # (n, 8, 3)
        rot = self.data.geom_xmat[geoms].reshape(-1, 3, 3)
        world = np.einsum("nij,nkj->nki", rot, local) + self.data.geom_xpos[geoms][:, None]
        return world.reshape(-1, 3)

    def box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World AABB ``(lo, hi)`` of an object / fixture's collision geoms."""
        pts = self.geom_corners(self.geoms_of(name))
        return pts.min(0), pts.max(0)

    def local_extent(self, name: str) -> np.ndarray:
        """Full extents ``(3,)`` of an object's collision geoms in its own body frame (m)."""
        pts = self.geom_corners(self.geoms_of(name))
        local = (pts - self.pos(name)) @ self.mat(name)
        return local.max(0) - local.min(0)

    @cached_property
    def _robot_bodies(self) -> set[int]:
        prefixes = ("robot0_", "gripper0_", "mount0_")
        return {b for b in range(self.model.nbody) if (self.model.body(b).name or "").startswith(prefixes)}

    def _bodies_of(self, names) -> set[int]:
        out: set[int] = set()
        for name in names:
            out.update(self._body_tree.get(self.dom.obj_body_id[name], []))
        return out

    def ray_down(self, xy, z_from: float = 2.0, exclude=frozenset()) -> float:
        """Height (m) of the first collision geom below ``(x, y, z_from)``; ``-inf`` if none.

        Skips the robot and the bodies of the objects named in ``exclude``. Uses ``mujoco.mj_ray`` on
        geom group 0 (robosuite's collision geoms), so meshes count with their real shape (a drawer's
        floor, not its bounding box).
        """
        return self._ray_down_hit(xy, z_from, exclude)[0]

    def _ray_down_hit(self, xy, z_from: float = 2.0, exclude=frozenset()) -> tuple[float, int]:
        """:meth:`ray_down`'s ``(height, body id)`` of the hit; ``(-inf, -1)`` if none."""
        dist, body = self._ray_hit(np.array([xy[0], xy[1], z_from]), np.array([0.0, 0.0, -1.0]), exclude)
        return (float(z_from) - dist, body) if body >= 0 else (-np.inf, -1)

    def ray(self, origin, direction, exclude=frozenset()) -> float:
        """Distance (m) from ``origin`` ``(3,)`` along the unit ``direction`` ``(3,)`` to the first collision
        geom (as :meth:`ray_down`: the robot and ``exclude`` skipped); ``inf`` if none."""
        origin, direction = np.asarray(origin, dtype=float), np.asarray(direction, dtype=float)
        dist, body = self._ray_hit(origin, direction, exclude)
        return dist if body >= 0 else np.inf

    def _ray_hit(self, origin: np.ndarray, direction: np.ndarray, exclude=frozenset()) -> tuple[float, int]:
        """``(distance (m), body id)`` of the first hit of the ray, skipping the robot and ``exclude``;
        ``(inf, -1)`` if none. Uses ``mujoco.mj_ray`` on geom group 0 (robosuite's collision geoms)."""
        import mujoco

        skip = self._robot_bodies | self._bodies_of(exclude)
        m, d = self.model._model, self.data._data
        group = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
        gid = np.zeros(1, dtype=np.int32)
        travelled = 0.0
        for _ in range(16):  # restart just past every hit on a skipped body
            dist = mujoco.mj_ray(m, d, origin + travelled * direction, direction, group, 1, -1, gid)
            if dist < 0:
                return np.inf, -1
            travelled += dist
            body = int(m.geom_bodyid[gid[0]])
            if body not in skip:
                return travelled, body
            travelled += 1e-4
        return np.inf, -1

    def rests_on_slide(self, name: str) -> bool:
        """Whether the body under the centre of ``name``'s bottom moves on a slide joint (a drawer):
        the object lies in a drawer, which carries it along."""
        import mujoco

        lo, hi = self.box(name)
        centre = 0.5 * (lo + hi)
        _, body = self._ray_down_hit(centre[:2], z_from=lo[2] + 0.01, exclude={name})
        if body < 0:
            return False
        m = self.model._model
        first, n = int(m.body_jntadr[body]), int(m.body_jntnum[body])
        return any(int(m.jnt_type[j]) == mujoco.mjtJoint.mjJNT_SLIDE for j in range(first, first + n))

    @cached_property
    def floor_height(self) -> float:
        """Height (m) of the highest horizontal collision plane (the floor); ``-inf`` if none.

        :meth:`ray_down` only sees geom group 0, and LIBERO's floor plane (the support in the floor
        scenes of libero_object) is a group-1 geom that collides.
        """
        m, d = self.model, self.data
        heights = [
            float(d.geom_xpos[g][2])
            for g in range(m.ngeom)
            if m.geom_type[g] == 0  # mjGEOM_PLANE
            and (m.geom_contype[g] != 0 or m.geom_conaffinity[g] != 0)
            and abs(d.geom_xmat[g].reshape(3, 3)[2, 2]) > 0.999
        ]
        return max(heights, default=-np.inf)

    def surface_height(self, xy, exclude=frozenset(), radius: float = 0.02, z_from: float = 2.0) -> float:
        """Highest surface (m) under ``xy`` and 4 points ``radius`` around it (see :meth:`ray_down`)."""
        xy = np.asarray(xy, dtype=float)[:2]
        offsets = ((0.0, 0.0), (radius, 0.0), (-radius, 0.0), (0.0, radius), (0.0, -radius))
        return max(self.ray_down(xy + np.array(o), z_from, exclude) for o in offsets)

    # ---------------------------------------------------------------- joints
    def joint_qpos(self, joint: str) -> float:
        return float(self.data.qpos[self.model.get_joint_qpos_addr(joint)])

    def joint_axis(self, joint: str) -> np.ndarray:
        """World-frame axis ``(3,)`` of a hinge / slide joint."""
        return self.data.xaxis[self.model.joint_name2id(joint)].copy()

    def joint_anchor(self, joint: str) -> np.ndarray:
        """World-frame anchor ``(3,)`` of a joint."""
        return self.data.xanchor[self.model.joint_name2id(joint)].copy()

    def joint_body(self, joint: str) -> int:
        """The body a joint moves."""
        return int(self.model.jnt_bodyid[self.model.joint_name2id(joint)])

    def body_geoms(self, body: int) -> list[int]:
        """Collision geom ids of one body (a drawer, a door, a knob)."""
        m = self.model
        return [
            g
            for g in range(m.ngeom)
            if m.geom_bodyid[g] == body and (m.geom_contype[g] != 0 or m.geom_conaffinity[g] != 0)
        ]

    def body_box(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """World AABB of one body's collision geoms (e.g. a drawer or a door)."""
        pts = self.geom_corners(self.body_geoms(body))
        return pts.min(0), pts.max(0)
