"""The SITL's pybullet scene: one world of `sitl.model` as bodies, for ray-cast line of sight.

`BulletScene` owns its own pybullet client, built from world `index` of a
`sitl.model.world.World`:

* a ground plane at z = 0;
* one static GEOM_CYLINDER per risk source, with the very geometry that
  `sitl.model.geometry.line_of_sight` uses (centre `obstacle_xy`, radius
  `obstacle_radius`, height `obstacle_height`, standing on z = 0);
* a small box per GER at `ger_xy` (height `scenario.ger.height_m`), the airship
  (a horizontal capsule centred on `scenario.airship_xyz`) and a small sphere per
  UAV at `scenario.uav.altitude_m`, moved with `set_uav_positions`.

S3 geometric mode: only risk sources block a link. The other bodies are in
their own collision group (`MARKER_GROUP`) and rays are cast with
`collisionFilterMask=OBSTACLE_GROUP`, so Bullet never tests them; the hit ids
are checked against the obstacle bodies as well. A link whose end lies *inside*
a solid is blocked in `sitl.model` (the segment meets the solid), but Bullet
reports no hit for a ray that starts inside a convex shape; so each end below
the tallest solid also gets a vertical ray from above the scene down to it,
which meets a cylinder exactly when the end is inside it.

Bullet casts rays against its implicit cylinder with a convex-cast algorithm and
a small tolerance, so a ray that grazes a wall or the top rim, or ends on a
surface, may come out either way. tests/test_scene.py allows a 0.5 m margin
for that; on its default-preset worlds no link disagrees with
`sitl.model.geometry.line_of_sight` even at a 1 cm margin.
The scene is a snapshot of the world's map when it was built; re-seeding the
world does not move the solids.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from sitl.model.world import World

OBSTACLE_GROUP = 1 << 1
"""Collision group of the risk-source bodies: the only ones rays test."""
MARKER_GROUP = 1 << 2
"""Collision group of the ground, GERs, airship and UAVs: seen, never blocking."""
# pybullet refuses batches over MAX_RAY_INTERSECTION_BATCH_SIZE rays, and one of
# exactly that size silently comes back one short (tests/test_los_pybullet.py).
RAY_BATCH = getattr(p, "MAX_RAY_INTERSECTION_BATCH_SIZE", 16384) - 1
UAV_RADIUS_M = 1.0
GER_HALF_WIDTH_M = 0.5
GER_MIN_HALF_HEIGHT_M = 0.05
"""A GER of height 0 still gets a (thin) box: Bullet needs positive extents."""
AIRSHIP_RADIUS_M = 15.0
AIRSHIP_LENGTH_M = 100.0
_ABOVE_M = 10.0  # start of the vertical end-inside rays, above the tallest solid

_COLOURS = {
    "ground": [0.55, 0.6, 0.5, 1.0],
    "obstacle": [0.6, 0.3, 0.25, 1.0],
    "ger": [0.2, 0.5, 0.9, 1.0],
    "airship": [0.9, 0.9, 0.95, 1.0],
    "uav": [0.95, 0.7, 0.1, 1.0],
}


class BulletScene:
    """World `index` of `world` as a pybullet scene; a context manager that disconnects.

    Attributes: `client` (the pybullet physics client id), `ground_id`,
    `obstacle_ids` (Z,), `ger_ids` (J,), `airship_id`, `uav_ids` (U,) — body ids,
    in the order of the world's arrays.
    """

    def __init__(self, world: World, index: int = 0, gui: bool = False):
        if not 0 <= index < world.num_worlds:
            raise IndexError(f"world index {index}: the World holds {world.num_worlds} worlds")
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise RuntimeError("pybullet could not connect a physics client")
        self.ray_batch = RAY_BATCH
        try:
            self._build(world, index)
        except BaseException:
            p.disconnect(physicsClientId=self.client)
            raise

    # -- building ---------------------------------------------------------------------
    def _body(self, kind: str, geom: int, position, orientation=(0, 0, 0, 1), visual=None, **size) -> int:
        """One static body of a given shape and collision group; its visual the same shape
        unless given."""
        cid = self.client
        shape = p.createCollisionShape(geom, physicsClientId=cid, **size)
        if visual is None:
            visual_size = dict(size)
            if geom in (p.GEOM_CYLINDER, p.GEOM_CAPSULE):  # pybullet names it length here
                visual_size["length"] = visual_size.pop("height")
            visual = p.createVisualShape(geom, rgbaColor=_COLOURS[kind], physicsClientId=cid, **visual_size)
        body = p.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=shape,
            baseVisualShapeIndex=visual,
            basePosition=list(position),
            baseOrientation=list(orientation),
            physicsClientId=cid,
        )
        group = OBSTACLE_GROUP if kind == "obstacle" else MARKER_GROUP
        p.setCollisionFilterGroupMask(body, -1, group, -1, physicsClientId=cid)
        return body

    def _build(self, world: World, index: int) -> None:
        scn = world.scenario
        # A plane has no visual in pybullet: show the zone as a thin slab under z = 0.
        zone = (scn.zone.width_m, scn.zone.height_m)
        ground_visual = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[zone[0] / 2, zone[1] / 2, 0.05],
            visualFramePosition=[zone[0] / 2, zone[1] / 2, -0.05],
            rgbaColor=_COLOURS["ground"],
            physicsClientId=self.client,
        )
        self.ground_id = self._body("ground", p.GEOM_PLANE, (0.0, 0.0, 0.0), visual=ground_visual)
        centre = np.asarray(world.obstacle_xy[index], dtype=float)
        radius = np.asarray(world.obstacle_radius[index], dtype=float)
        height = np.asarray(world.obstacle_height[index], dtype=float)
        # Centred at half height so that the solid stands on z = 0, as in sitl.model.
        self.obstacle_ids = np.array(
            [
                self._body("obstacle", p.GEOM_CYLINDER, (x, y, h / 2), radius=r, height=h)
                for (x, y), r, h in zip(centre.tolist(), radius.tolist(), height.tolist())
            ],
            dtype=np.int64,
        )
        self._top = float(height.max(initial=0.0)) + _ABOVE_M

        half_h = max(scn.ger.height_m / 2, GER_MIN_HALF_HEIGHT_M)
        extents = [GER_HALF_WIDTH_M, GER_HALF_WIDTH_M, half_h]
        self.ger_ids = np.array(
            [
                self._body("ger", p.GEOM_BOX, (x, y, half_h), halfExtents=extents)
                for x, y in np.asarray(world.ger_xy[index], dtype=float).tolist()
            ],
            dtype=np.int64,
        )

        # Capsules lie along their z axis: turn it onto x.
        along_x = p.getQuaternionFromEuler([0.0, np.pi / 2, 0.0])
        self.airship_id = self._body(
            "airship", p.GEOM_CAPSULE, scn.airship_xyz, along_x, radius=AIRSHIP_RADIUS_M, height=AIRSHIP_LENGTH_M
        )

        self._altitude = scn.uav.altitude_m
        uav_xy = np.asarray(world.uav_xy[index], dtype=float)
        self.uav_ids = np.array(
            [self._body("uav", p.GEOM_SPHERE, (x, y, self._altitude), radius=UAV_RADIUS_M) for x, y in uav_xy.tolist()],
            dtype=np.int64,
        )

    # -- moving bodies ----------------------------------------------------------------
    def set_uav_positions(self, xyz: np.ndarray) -> None:
        """Move the UAV bodies to xyz (U, 3), metres, local ENU."""
        xyz = np.asarray(xyz, dtype=float)
        if xyz.shape != (len(self.uav_ids), 3):
            raise ValueError(f"UAV positions of shape {xyz.shape}: need ({len(self.uav_ids)}, 3)")
        for body, pos in zip(self.uav_ids.tolist(), xyz.tolist()):
            p.resetBasePositionAndOrientation(body, pos, [0, 0, 0, 1], physicsClientId=self.client)

    def uav_positions(self) -> np.ndarray:
        """Where the UAV bodies are, (U, 3)."""
        return np.array(
            [p.getBasePositionAndOrientation(b, physicsClientId=self.client)[0] for b in self.uav_ids.tolist()]
        ).reshape(-1, 3)

    # -- line of sight ----------------------------------------------------------------
    def _first_obstacle(self, ray_from: np.ndarray, ray_to: np.ndarray) -> np.ndarray:
        """Does each ray (N, 3) → (N, 3) hit a risk source? (N,) bool.

        One rayTestBatch per `ray_batch` rays, seeing only OBSTACLE_GROUP bodies.
        """
        hit = np.zeros(len(ray_from), dtype=bool)
        for s in range(0, len(ray_from), self.ray_batch):
            a, b = ray_from[s : s + self.ray_batch], ray_to[s : s + self.ray_batch]
            res = p.rayTestBatch(
                a.tolist(), b.tolist(), collisionFilterMask=OBSTACLE_GROUP, physicsClientId=self.client
            )
            if len(res) != len(a):
                raise RuntimeError(f"pybullet returned {len(res)} results for {len(a)} rays")
            hit[s : s + len(a)] = np.isin([r[0] for r in res], self.obstacle_ids)
        return hit

    def line_of_sight(self, tx: np.ndarray, rx: np.ndarray) -> np.ndarray:
        """S3 geometric mode: True where no risk source blocks the segment tx→rx.

        tx, rx: (N, 3) (any leading shape, the same for both) → (N,) bool.
        """
        tx, rx = np.asarray(tx, dtype=float), np.asarray(rx, dtype=float)
        if tx.shape != rx.shape or tx.shape[-1:] != (3,):
            raise ValueError(f"link ends of shapes {tx.shape} and {rx.shape}: need (N, 3) each")
        shape = tx.shape[:-1]
        a, b = tx.reshape(-1, 3), rx.reshape(-1, 3)
        n = len(a)
        # Ends below the tallest solid may be inside one: cast down onto them too.
        ends = np.concatenate([a, b])
        low = np.flatnonzero(ends[:, 2] < self._top)
        above = ends[low].copy()
        above[:, 2] = self._top
        hit = self._first_obstacle(np.concatenate([a, above]), np.concatenate([b, ends[low]]))
        blocked = hit[:n].copy()
        inside = np.zeros(2 * n, dtype=bool)
        inside[low] = hit[n:]
        blocked |= inside[:n] | inside[n:]
        return ~blocked.reshape(shape)

    # -- lifetime ---------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the client; closing twice is harmless."""
        if self.client >= 0 and p.isConnected(physicsClientId=self.client):
            p.disconnect(physicsClientId=self.client)
        self.client = -1

    def __enter__(self) -> "BulletScene":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
