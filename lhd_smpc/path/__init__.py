"""
Reference paths: arc-length parametrised curves with heading, curvature and projection.

This is the paper's "trajectory planner" (Nayl et al., MED 2012, §III, Fig. 4): it generates the
desired path in planar coordinates, which :mod:`lhd_smpc.tracking` then translates into the
displacement, heading and curvature errors of §II.C.

- :mod:`lhd_smpc.path.curve`: :class:`ReferencePath`, the knots and their evaluation (position,
  heading, curvature, preview, sampling);
- :mod:`lhd_smpc.path.builders`: the builders (circle, line, figure eight, S-curve, waypoints,
  CSV file, sampled poses) and :func:`build_path`, which picks one from a plain dict;
- :mod:`lhd_smpc.path.projection`: the closest point of the path to a position, on its branch.
"""

from lhd_smpc.path.builders import (curvature_from_poses, DEFAULT_SPACING, DIRECTIONS,
                                    distinct_indices, DUPLICATE_DISTANCE, load_waypoints_csv,
                                    MAX_KNOTS, parametric_curvature, PATH_TYPES,
                                    resampling_error)
from lhd_smpc.path.curve import ReferencePath
from lhd_smpc.path.projection import Projection, ProjectionSettings

# A path from a plain dict (a scenario file's mapping, the path_planner's parameters).
build_path = ReferencePath.from_spec

__all__ = [
    'build_path', 'curvature_from_poses', 'DEFAULT_SPACING', 'DIRECTIONS', 'distinct_indices',
    'DUPLICATE_DISTANCE', 'load_waypoints_csv', 'MAX_KNOTS', 'parametric_curvature',
    'PATH_TYPES', 'Projection', 'ProjectionSettings', 'ReferencePath', 'resampling_error',
]
