"""A stored model XML is an uploaded file's: rendering or replaying it may read robosuite's assets only."""

from __future__ import annotations

from pathlib import Path

import pytest

from worker.sim.env import UnsafeModelXML, localise_model_xml

ROBOSUITE_MODEL = ('<mujoco><compiler meshdir="meshes/"/><asset>'
                   '<mesh file="/somewhere/else/robosuite/models/assets/robots/panda/meshes/link0.stl"/>'
                   '</asset></mujoco>')


def test_a_model_written_elsewhere_is_pointed_at_this_machines_assets():
    import robosuite

    assets = Path(robosuite.__file__).parent / "models" / "assets"
    assert f'file="{assets}/robots/panda/meshes/link0.stl"' in localise_model_xml(ROBOSUITE_MODEL)


@pytest.mark.parametrize("extra", [
    '<texture file="/etc/hostname"/>',  # a file of this machine's, drawn on a box a labeler watches
    "<include file='secrets.xml'/>",  # relative: read from wherever the worker runs
    '<mesh file="/x/robosuite/models/assets/../../../../../../etc/passwd"/>',  # climbs out after localising
    '<compiler texturedir="../../"/>',
    '<compiler meshdir="/etc"/>',
])
def test_a_model_that_reads_any_other_file_is_refused(extra: str):
    with pytest.raises(UnsafeModelXML, match="outside robosuite's assets"):
        localise_model_xml(ROBOSUITE_MODEL.replace("</mujoco>", extra + "</mujoco>"))
