"""USD stages for the solver: reading geometry and materials, writing baked results back.

* :func:`read_scene` — renderable meshes of a composed stage in metres, Z-up (:mod:`.scene`),
  with per-face reflectance from the bound materials (:mod:`.materials`).
* :func:`write_baked_stage` — a new root layer stacking the baked data and a preview look over
  the untouched input (:mod:`.writeback`); :mod:`.lightmap_io` writes, reads and samples the
  lightmap EXRs.
"""

from .errors import StageError, WritebackError
from .lightmap_io import read_lightmap_exr, sample_lightmap, uv_to_texel, write_lightmap_exr
from .scene import MeshRecord, SceneGeometry, open_stage, read_scene
from .writeback import (BakeSettings, InstancerBake, MeshLightmap, SensorGridBake,
                        baked_layer_paths, write_baked_stage, write_sensor_grid)

__all__ = ["StageError", "WritebackError", "MeshRecord", "SceneGeometry", "open_stage",
           "read_scene", "MeshLightmap", "InstancerBake", "SensorGridBake", "BakeSettings",
           "write_baked_stage", "write_sensor_grid", "baked_layer_paths", "write_lightmap_exr",
           "read_lightmap_exr", "sample_lightmap", "uv_to_texel"]
