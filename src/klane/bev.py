"""Public BEV inputs: ``klane.bev.project``, ``pillarize``, ``render_bev_image`` (implemented in klane.geometry.bev)."""

from klane.geometry.bev import as_columns, pillarize, project, render_bev_image

__all__ = ["as_columns", "pillarize", "project", "render_bev_image"]
