"""The global region map: registration, moving-average / Bayesian / Dirichlet fusion, map files.

Typical use::

    from semreg.maps import GlobalRegionMap

    gmap = GlobalRegionMap(resolution=0.05, fusion="dirichlet")  # grows with the path
    gmap.integrate(ego_map, pose)          # ego_map (2 + C, 101, 101) float32, pose (x, y, θ)
    probs = gmap.probabilities()           # (C, H, W) over gmap.frame (the allocated tiles)
    labels = gmap.labels_at([[1.0, 2.0]])  # (1,) label id, -1 unexplored
"""

from __future__ import annotations

from semreg.maps.base import PROB_SUM_TOL, BaseFusion, Fusion, FusionStrategy, entropy
from semreg.maps.bayesian import BayesianFusion
from semreg.maps.config import FusionConfig, MapConfig, OccupancyConfig, build_map, load_map_config
from semreg.maps.dirichlet import DirichletFusion, sparse_kernel
from semreg.maps.fused import Backend, numba_available
from semreg.maps.global_map import MAX_EXTENT_M, GlobalRegionMap, IntegrationResult
from semreg.maps.io import (
    FORMAT_VERSION,
    export_region_png,
    export_ros_map,
    load_map,
    read_ros_map,
    save_map,
)
from semreg.maps.keyframes import Keyframe, KeyframeStore
from semreg.maps.moving_average import MovingAverageFusion
from semreg.maps.occupancy import OccupancyLayer, OccupancyMode
from semreg.maps.registration import (
    Evidence,
    Warp,
    Window,
    compute_warp,
    validate_ego_map,
    validate_pose,
)
from semreg.maps.strategies import FUSIONS, make_fusion
from semreg.maps.tiles import TILE_SIZE, TileStore

__all__ = [
    "FORMAT_VERSION",
    "FUSIONS",
    "MAX_EXTENT_M",
    "PROB_SUM_TOL",
    "TILE_SIZE",
    "Backend",
    "BaseFusion",
    "BayesianFusion",
    "DirichletFusion",
    "Evidence",
    "Fusion",
    "FusionConfig",
    "FusionStrategy",
    "GlobalRegionMap",
    "IntegrationResult",
    "Keyframe",
    "KeyframeStore",
    "MapConfig",
    "MovingAverageFusion",
    "OccupancyConfig",
    "OccupancyLayer",
    "OccupancyMode",
    "TileStore",
    "Warp",
    "Window",
    "build_map",
    "compute_warp",
    "entropy",
    "export_region_png",
    "export_ros_map",
    "load_map",
    "load_map_config",
    "make_fusion",
    "numba_available",
    "read_ros_map",
    "save_map",
    "sparse_kernel",
    "validate_ego_map",
    "validate_pose",
]
