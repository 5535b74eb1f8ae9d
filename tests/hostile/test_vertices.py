"""Hostile vertices sidecars (train/seq_N/.klane-vertices/vertices_<ts>.json, klane.io.vertices): numbers no
float holds, nesting deeper than Python recurses, a file where the folder goes. The reader raises klane's input
error naming the file; the app answers the Label tab and propagation as for any broken sidecar (the lanes are
refitted from the label) and a save that cannot write the sidecar gets one clear 4xx line, never a bare 500."""

from __future__ import annotations

import json

import pytest

import klane.io
from klane.errors import InputError
from klane.io import vertices as VX
from tests.app import conftest as app_fixtures
from tests.app.tree import TS, lane_polylines
from tests.hostile.test_app import client_for, one_line

fastapi_testclient = pytest.importorskip("fastapi.testclient")

_tree_template, tree = app_fixtures._tree_template, app_fixtures.tree
LABEL = b"label bytes"

_DOC = {"format": VX.FORMAT, "ts": TS["train_a"], "label_sha256": VX.label_digest(LABEL)}
HOSTILE = {
    "1e300 m": json.dumps(
        {
            **_DOC,
            "lanes": {**{str(k): v.tolist() for k, v in lane_polylines().items()}, "2": [[1e300, 1.0], [2.0, 1.0]]},
        }
    ),  # every lane the label holds
    "400 digits": json.dumps(_DOC)[:-1] + ', "lanes": {"2": [[' + "9" * 400 + ", 1.0], [2.0, 1.0]]}}",
    "1 MiB of brackets": json.dumps(_DOC)[:-1] + ', "lanes": ' + "[" * ((1 << 20) - 300) + "}",
    "a million lanes points": json.dumps({**_DOC, "lanes": {"2": [[1.0, 1.0]] * 60000}}),
}


@pytest.mark.parametrize("case", HOSTILE)
def test_the_reader_raises_klanes_input_error(tmp_path, case):
    path = tmp_path / "vertices.json"
    path.write_text(HOSTILE[case])
    with pytest.raises(InputError, match=str(path)):
        VX.read_vertices(path, LABEL)


def test_reasonable_vertices_still_read(tmp_path):
    path = tmp_path / "vertices.json"
    path.write_text(json.dumps({**_DOC, "lanes": {"2": [[3.5, 1.0], [45, -11.5]]}}))
    assert VX.read_vertices(path, LABEL) == {2: [[3.5, 1.0], [45.0, -11.5]]}


def _sidecar(root) -> object:
    return VX.vertices_path(root, "seq_1", TS["train_a"])


@pytest.mark.parametrize("case", ["1e300 m", "400 digits", "1 MiB of brackets"])
def test_the_label_tab_and_propagation_answer(tree, case):
    sidecar = _sidecar(tree)
    sidecar.parent.mkdir(parents=True, exist_ok=True)
    label = klane.io.frame_paths(tree, "seq_1", TS["train_a"], "train")["label"]
    doc = HOSTILE[case].replace(VX.label_digest(LABEL), VX.label_digest(label.read_bytes()))
    sidecar.write_text(doc)
    client = client_for(tree)
    res = client.get(f"/api/frames/{TS['train_a']}/label")
    assert res.status_code == 200 and res.json()["vertices"] == "fitted", res.text
    res = client.get(f"/api/frames/{TS['train_b']}/start")
    assert res.status_code < 500, res.text


def test_a_file_where_the_vertices_folder_goes(tree):
    folder = _sidecar(tree).parent
    folder.write_text("not a folder\n")
    client = client_for(tree)
    res = client.get(f"/api/frames/{TS['train_a']}/label")
    assert res.status_code == 200 and res.json()["vertices"] == "fitted", res.text
    version = res.json()["version"]
    body = {"lanes": {str(k): v.tolist() for k, v in lane_polylines(0.2).items()}, "base_version": version}
    res = client.put(f"/api/frames/{TS['train_a']}/label", json=body)
    assert 400 <= res.status_code < 500, res.text
    assert str(VX.FOLDER) in one_line(res)
    assert folder.read_text() == "not a folder\n"
