"""Scene validation: every bad input stops before any work with a message naming the key."""

import copy
import tomllib
from pathlib import Path

import pytest

from dea_fenicsx.base import scene

ROOT = Path(__file__).parent.parent
SCENES = sorted((ROOT / "demos/scenes").glob("*.toml"))
GOOD = tomllib.loads((ROOT / "demos/scenes/planar_dea.toml").read_text())


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_shipped_scenes_are_valid(path):
    sc = scene.load(path)
    assert sc.name == path.stem or sc.name


def _bad(mutate):
    raw = copy.deepcopy(GOOD)
    mutate(raw)
    return raw


BAD = {
    "unknown key": (lambda r: r["plate"].update(thicknes=1e-3), r"plate\.thicknes: unknown key"),
    "unknown section": (lambda r: r.update(plates={}), r"plates: unknown section"),
    "wrong type": (lambda r: r["plate"].update(thickness="1 mm"),
                   r"plate\.thickness: expected a number"),
    "negative thickness": (lambda r: r["plate"].update(thickness=-1e-3),
                           r"plate\.thickness: expected a positive number"),
    "bool for number": (lambda r: r["voltage"].update(value=True),
                        r"voltage\.value: expected a number, got a boolean"),
    "bad choice": (lambda r: r["plate"].update(variant="shell"),
                   r"plate\.variant: expected one of \['ancf', 'lagrange', 'membrane'\]"),
    "missing required": (lambda r: r["material"].pop("shear_modulus"),
                         r"material\.shear_modulus: missing required key"),
    "electrode outside": (lambda r: r["electrode"]["shape"][0].update(upper=[0.03, 0.016]),
                          r"electrode\.shape\[0\]: .* outside the design domain"),
    "probe outside": (lambda r: r["probe"][0].update(at=[0.5, 0.0]),
                      r"probe\[0\]\.at: point .* outside the design domain"),
    "mesh file missing": (lambda r: r["geometry"].update(type="mesh_file", file="nope.msh"),
                          r"geometry\.file: mesh file not found: nope\.msh"),
    "ancf on triangles": (lambda r: r["geometry"].update(cell_type="triangle"),
                          r"plate\.variant: 'ancf' needs quadrilateral"),
    "bad component": (lambda r: r["bc"].append({"where": "point", "at": [0, 0], "type": "fixed",
                                                "components": ["r.w"]}),
                      r"bc\[1\]\.components"),
    "bad expression": (lambda r: r["electrode"].update(type="expression",
                                                       expression="__import__('os')"),
                       r"electrode\.expression: .* not allowed"),
    "no bc": (lambda r: r.update(bc=[]), r"bc: at least one"),
    "duplicate probes": (lambda r: r["probe"].append({"name": "O", "at": [0.0, 0.0]}),
                         r"probe\.name: duplicate"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_scene_is_rejected_with_the_key(case):
    mutate, message = BAD[case]
    with pytest.raises(scene.SceneError, match=message):
        scene.validate(_bad(mutate))


def test_malformed_toml(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[scene\nname = 'x'\n")
    with pytest.raises(scene.SceneError, match="malformed TOML"):
        scene.load(p)


def test_missing_scene_file(tmp_path):
    with pytest.raises(scene.SceneError, match="scene file not found"):
        scene.load(tmp_path / "none.toml")


def test_expression_electrode_is_evaluated_safely():
    raw = _bad(lambda r: r["electrode"].update(type="expression",
                                               expression="0.005 - sqrt(x**2 + y**2)"))
    assert scene.validate(raw)["electrode"]["expression"]


def test_key_table_documents_every_key():
    table = scene.key_table()
    for section, keys in scene.SECTIONS.items():
        for k in keys:
            assert f"`{section}.{k.name}`" in table
    page = (ROOT / "docs" / "scene-keys.md").read_text()
    for line in table.splitlines()[2:]:
        key = line.split("|")[1].strip()
        assert key in page, f"docs/scene-keys.md does not document {key}"
