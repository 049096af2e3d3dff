"""Mapping: incidence points (``incidence``), the fused radio point cloud (``cloud``), and its
post-processing: DBSCAN (``clustering``), hulls (``hulls``), obstruction-based outlier removal
(``occlusion``) and the configured :class:`~radiomap.mapping.mapper.Mapper` that chains them."""
from .cloud import CloudError, RadioCloud
from .incidence import IncidenceResult, directions_from_bs_angles, incidence_cloud, incidence_points

__all__ = ["RadioCloud", "CloudError", "incidence_points", "IncidenceResult", "directions_from_bs_angles",
           "incidence_cloud"]
from .clustering import dbscan, dbscan_kdtree, dbscan_open3d
from .hulls import Hull, cluster_hulls, hull_of_points
from .mapper import MapConfig, Mapper, MapResult
from .occlusion import OcclusionResult, occlusion_mask

__all__ += ["dbscan", "dbscan_kdtree", "dbscan_open3d", "Hull", "cluster_hulls", "hull_of_points", "MapConfig",
            "Mapper", "MapResult", "OcclusionResult", "occlusion_mask"]
from .planes import ELEMENT_KINDS, KIND_CODES, MapElement, segment_elements

__all__ += ["MapElement", "ELEMENT_KINDS", "KIND_CODES", "segment_elements"]
