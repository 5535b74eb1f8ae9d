"""The web stack klane app runs on is the one it was written for: klane.app.server subclasses uvicorn's h11
protocol (a private class: uvicorn's public settings have no deadline for a request's head), so the next uvicorn
minor must fail here, before a user's app does."""

from __future__ import annotations

import inspect
import re
import tomllib
from importlib.metadata import version
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"


def minor(v: str) -> tuple[int, int]:
    major, minor_, *_ = v.split(".")
    return int(major), int(minor_)


def ceiling(name: str) -> tuple[int, int]:
    deps = tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]
    spec = next(d for d in deps if re.match(rf"{name}\b", d))
    found = re.search(r"<\s*([0-9.]+)", spec)
    assert found, f"pyproject.toml: {spec!r} has no ceiling"
    return minor(found.group(1))


def test_installed_uvicorn_is_a_minor_the_protocol_subclass_was_written_for():
    from klane.app.server import UVICORN_TESTED

    installed = version("uvicorn")
    assert minor(installed) in {minor(v) for v in UVICORN_TESTED}, (
        f"uvicorn {installed}: klane.app.server's protocol subclass was written against {UVICORN_TESTED}; "
        "check it against this version (its connection_made / data_received / on_response_complete, "
        "self.connections, self.conn, self.loop) and add the version to UVICORN_TESTED and pyproject's pin"
    )
    top = max(minor(v) for v in UVICORN_TESTED)
    assert ceiling("uvicorn") == (top[0], top[1] + 1), "pyproject's uvicorn pin is not the minor after the tested ones"


def test_the_protocol_hooks_the_subclass_uses_are_there():
    from uvicorn.protocols.http.h11_impl import H11Protocol

    for hook in ("connection_made", "data_received", "on_response_complete", "connection_lost"):
        assert callable(getattr(H11Protocol, hook, None)), hook
    source = inspect.getsource(H11Protocol)
    for attr in ("self.connections", "self.conn ", "self.transport", "self.loop"):
        assert attr in source, attr


def test_fastapi_and_starlette_are_below_their_pinned_ceilings():
    for name in ("fastapi", "starlette", "uvicorn"):
        assert minor(version(name)) < ceiling(name), (name, version(name))
