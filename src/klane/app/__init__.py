"""The klane web app: one local page that replaces the published labelling and visualisation GUIs.

``klane app --data-root ROOT`` serves it (see :mod:`klane.commands.app`); :func:`klane.app.server.create_app`
builds the FastAPI application for tests and embedding. Pages are plain HTML/CSS/JavaScript under ``static/``.
"""

from __future__ import annotations

__all__ = ["create_app"]


def create_app(data_root, predictor=None):
    """Build the FastAPI app for ``data_root`` (see :func:`klane.app.server.create_app`)."""
    from klane.app.server import create_app as _create_app

    return _create_app(data_root, predictor=predictor)
