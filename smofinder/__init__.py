"""SMoFinder: find similar passages in motion-capture libraries."""
from .amc import Motion, read_amc
from .asf import Bone, Skeleton, read_asf
from .bvh import BVHMotion, BVHOptions, BVHSkeleton, read_bvh
from .errors import FormatError, SkeletonMismatch
from .features import FEATURE_KINDS, chain_weights, distance, feature_columns, feature_weights, features
from .kinematics import global_rotations, positions
from .index import Index, open_index
from .lifecycle import build_index, ingest, reindex, verify_index
from .query import Match
from .segment import segment

__version__ = "0.1.0"

__all__ = [
    "BVHMotion", "BVHOptions", "BVHSkeleton", "Bone", "FEATURE_KINDS", "FormatError", "Index", "Match", "Motion",
    "Skeleton", "SkeletonMismatch", "build_index", "chain_weights", "distance", "feature_columns", "feature_weights",
    "features", "global_rotations", "ingest", "open_index", "positions", "read_amc", "read_asf", "read_bvh",
    "reindex", "segment", "verify_index",
]
