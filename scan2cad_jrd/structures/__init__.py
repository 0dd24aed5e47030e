"""Core data types: point clouds, part-segmented CAD sources, per-object results."""
from scan2cad_jrd.structures.cad_source import CADSource, PartMesh
from scan2cad_jrd.structures.object_result import CandidateFit, ObjectResult
from scan2cad_jrd.structures.point_cloud import PointCloud
from scan2cad_jrd.structures.source_batch import SourceBatch, SourceGeometry, collate_sources

__all__ = ["PointCloud", "CADSource", "PartMesh", "ObjectResult", "CandidateFit", "SourceGeometry", "SourceBatch", "collate_sources"]
