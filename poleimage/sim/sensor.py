"""The LiDAR: any sensor of ``poleimage.sensors``, ray casting with Open3D, range noise, dropout and
intensity; foliage returns scattered a few centimetres into the canopy, as real vegetation gives.

A scan is cast from one pose (no motion distortion within the sweep). Rays that hit nothing within the
sensor's range give no point, as on the real sensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from poleimage.sensors import profile
from poleimage.sim import objects as ob
from poleimage.sim.config import SensorConfig
from poleimage.sim.geometry import Mesh

F32 = npt.NDArray[np.float32]


# The ego vehicle under the sensor, sensor frame: x from -rear to +front, |y| < half width, top this far below
# the sensor. Steep rays that reach it give no return, as on the real car.
EGO_BOX = (2.2, 1.6, 0.8, 0.6)


def sensor_values(config: SensorConfig) -> tuple[float, float, float]:
    """(range noise m, dropout, max range m) of ``config``, the sensor model's own where it says None."""
    base = profile(config.model)
    return (
        base.range_noise_m if config.range_noise_m is None else config.range_noise_m,
        base.dropout if config.dropout is None else config.dropout,
        base.max_range_m if config.max_range_m is None else config.max_range_m,
    )


# Reflectivity by semantic class at 905 nm, roughly: asphalt dark, concrete brighter, signs retro-reflective.
REFLECTIVITY = {
    ob.ROAD: 0.18,
    ob.PARKING: 0.2,
    ob.SIDEWALK: 0.32,
    ob.OTHER_GROUND: 0.3,
    ob.TERRAIN: 0.38,
    ob.BUILDING: 0.3,
    ob.FENCE: 0.28,
    ob.OTHER_STRUCTURE: 0.3,
    ob.VEGETATION: 0.45,
    ob.TRUNK: 0.3,
    ob.POLE: 0.35,
    ob.TRAFFIC_SIGN: 0.9,
    ob.OTHER_OBJECT: 0.3,
    # vehicles: paint differs car to car through the per-object shade below; buses and trucks are large
    # painted panels, bicycles thin dull tubes
    ob.CAR: 0.25,
    ob.BICYCLE: 0.22,
    ob.BUS: 0.32,
    ob.MOTORCYCLE: 0.28,
    ob.TRUCK: 0.3,
    ob.OTHER_VEHICLE: 0.3,
    # people: clothing and skin, dark at 905 nm; riders wear helmets and jackets
    ob.PERSON: 0.2,
    ob.BICYCLIST: 0.2,
    ob.MOTORCYCLIST: 0.22,
}

# Foliage is not a surface: a beam enters the canopy between the leaves and returns from somewhere inside.
# Vegetation returns lie this much beyond the surface they hit (mean of an exponential, m); the leaves face
# every way, so their incidence (for dropout and intensity) is drawn at random rather than taken from the
# mesh. Measured on the real SemanticKITTI vegetation of kitti07 (summer), neighbouring pixels of foliage
# differ in range by a median 0.44 % and 4.4 % of them have an empty neighbour, as walls do: a canopy in
# leaf is dense, and losing a third of its returns (as this simulator once did) taught the segmenter that
# foliage is what is full of holes. With 0.05 m and no extra dropout: 0.46 % and 5.2 % (small town, seed 1).
FOLIAGE_DEPTH_M = 0.05
# A car's windows: beams pass the glass (into the cabin and out of the far window) 15 % of the time;
# a hit on a window returns this often, from the glass or a little way behind it (mean of an exponential,
# m). Real cars show it: on kitti07, 8.1 % of car pixels have an empty neighbour, against 4.0 % for this
# simulator's cars before they had glass; 8.2 % with it (small town, seed 1; 9.2 % when a fifth
# passed, and the small town's share of ground returns rose beyond the realism test's 30 % of the real).
GLASS_RETURN = 0.85
GLASS_DEPTH_M = 0.1


@dataclass
class SceneArrays:
    """The triangles of one world state, with per-triangle semantic class and instance id."""

    mesh: Mesh
    instance: npt.NDArray[np.uint16]


class Lidar:
    """Casts scans of a scene. Build once per world state; ``scan`` is then cheap."""

    def __init__(self, config: SensorConfig, scene: SceneArrays, nthreads: int = 0) -> None:
        import open3d as o3d

        base = profile(config.model)
        self.pattern = base
        self.range_noise, self.dropout, self.max_range = sensor_values(config)
        self.nthreads = nthreads
        elev = np.deg2rad(np.asarray(base.elevations_deg))
        self._elev = elev
        self._glass = (scene.mesh.labels & ob.GLASS) != 0
        self._tri_labels = ob.semantic(scene.mesh.labels)
        self._tri_instance = scene.instance
        lut = np.zeros(256, np.float32)
        for k, v in REFLECTIVITY.items():
            lut[k] = v
        self._refl = lut[np.minimum(self._tri_labels, 255)]
        # per-object shade so that two cars or two facades do not look identical in intensity
        shade = ((scene.instance.astype(np.uint32) * 2654435761) % 1000).astype(np.float32) / 1000.0
        self._refl = np.clip(self._refl * (0.75 + 0.5 * shade), 0.02, 1.0)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(scene.mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(scene.mesh.triangles, dtype=np.uint32)),
        )

    def directions(self, rng: np.random.Generator) -> npt.NDArray[np.float64]:
        """Unit ray directions in the sensor frame, laser-major, (L * A, 3); the start azimuth is random."""
        steps = self.pattern.columns
        az = (np.arange(steps) + rng.uniform()) * (2 * np.pi / steps)
        ce, se = np.cos(self._elev)[:, None], np.sin(self._elev)[:, None]
        d = np.stack(
            [
                ce * np.cos(az)[None, :],
                ce * np.sin(az)[None, :],
                np.broadcast_to(se, (len(self._elev), steps)),
            ],
            axis=-1,
        )
        return d.reshape(-1, 3)

    def _ego_blocked(self, d: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """Rays (sensor frame, unit) that hit the roof of the ego vehicle before leaving its outline."""
        rear, front, half_w, depth = EGO_BOX
        horiz = np.hypot(d[:, 0], d[:, 1])
        down = -d[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            reach = np.where(down > 0, depth * horiz / down, np.inf)  # horizontal distance to roof height
            tx = np.where(d[:, 0] >= 0, front, rear) / np.abs(d[:, 0] / horiz)
            ty = half_w / np.abs(d[:, 1] / horiz)
        return np.asarray(reach < np.minimum(tx, ty))

    def scan(
        self, pose: npt.NDArray[np.float64], rng: np.random.Generator
    ) -> tuple[F32, npt.NDArray[np.uint16], npt.NDArray[np.uint16]]:
        """Cast one sweep from ``pose`` (sensor-to-world 4x4).

        Returns points (N, 4) float32 in the sensor frame (x, y, z metres, intensity in [0, 0.99]) and the
        semantic class and instance id of each point, (N,) uint16 each.
        """
        import open3d as o3d

        d_sensor = self.directions(rng)
        d_sensor = d_sensor[~self._ego_blocked(d_sensor)]  # rays into the own car are not cast at all
        rot, origin = pose[:3, :3], pose[:3, 3]
        d_world = d_sensor @ rot.T
        rays = np.empty((d_world.shape[0], 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = d_world
        hit = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        t = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy()
        ok = np.isfinite(t) & (t < self.max_range) & (t > self.pattern.min_range_m)
        idx = np.flatnonzero(ok)
        t = t[idx].astype(np.float64)
        prim = prim[idx].astype(np.int64)
        normals = hit["primitive_normals"].numpy()[idx]
        cos_inc = np.abs(np.einsum("ij,ij->i", normals, d_world[idx]))
        leaf = self._tri_labels[prim] == ob.VEGETATION
        n_leaf = int(leaf.sum())
        cos_inc[leaf] = rng.uniform(0.15, 1.0, size=n_leaf)
        # Returns are lost at random, more so at grazing incidence and toward the end of the range.
        p_keep = (1.0 - self.dropout) * np.clip(cos_inc / 0.08, 0.0, 1.0) * (1.0 - (t / self.max_range) ** 4)
        glass = self._glass[prim]
        p_keep[glass] *= GLASS_RETURN
        keep = rng.uniform(size=t.shape) < p_keep
        idx, t, prim, cos_inc = idx[keep], t[keep], prim[keep], cos_inc[keep]
        leaf, glass = leaf[keep], glass[keep]
        r = t + rng.normal(0.0, self.range_noise, size=t.shape)
        r[leaf] += rng.exponential(FOLIAGE_DEPTH_M, size=int(leaf.sum()))
        r[glass] += rng.exponential(GLASS_DEPTH_M, size=int(glass.sum()))
        xyz = d_sensor[idx] * r[:, None]
        refl = self._refl[prim]
        intensity = refl * (0.35 + 0.65 * cos_inc) * np.exp(-t / 150.0) + rng.normal(0.0, 0.02, size=t.shape)
        points = np.empty((idx.size, 4), np.float32)
        points[:, :3] = xyz
        points[:, 3] = np.clip(np.round(intensity, 2), 0.0, 0.99)
        return points, self._tri_labels[prim], self._tri_instance[prim]
