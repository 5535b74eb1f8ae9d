"""Public BEV inputs and labelling images: ``klane.bev.project``, ``pillarize``, ``bev_image_raster`` (the stored
bev_image), ``render_bev_image`` (the labelling tool's view), implemented in klane.geometry.bev."""

from klane.geometry.bev import (
    as_columns,
    bev_image_raster,
    pillarize,
    project,
    render_bev_image,
    render_bev_view_from_raster,
)

__all__ = ["as_columns", "bev_image_raster", "pillarize", "project", "render_bev_image", "render_bev_view_from_raster"]
