"""File formats at the edges of the app: lamp files, sensor recordings, point clouds."""

from app.io.cloud_io import CLOUD_FORMATS, load_cloud, parse_cloud_to_base, rpy_to_matrix, voxel_downsample

__all__ = ["CLOUD_FORMATS", "load_cloud", "parse_cloud_to_base", "rpy_to_matrix", "voxel_downsample"]
