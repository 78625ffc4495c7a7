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


@pytest.mark.parametrize(("kwargs", "named"), [
    ({"controller_configs": "/etc/discern/secret.json"}, "controller_configs"),  # robosuite would read that path
    ({"renderer_config": {"path": "/etc/passwd"}}, "renderer"),
    ({"renderer": "mjviewer"}, "renderer"),
    ({"has_renderer": True}, "has_renderer"),  # a window on the worker
    ({"camera_names": ["agentview"], "camera_heights": 10**6, "camera_widths": 10**6}, "camera_heights"),
    ({"camera_names": [f"c{i}" for i in range(100)]}, "camera_names"),
    ({"robots": [{"file": "/etc/hostname"}]}, "robots"),
    ({"mujoco_arena_xml": "/etc/hostname"}, "mujoco_arena_xml"),  # not an argument robomimic files use
])
def test_env_kwargs_that_read_files_open_windows_or_allocate_without_bound_are_refused(kwargs: dict, named: str):
    """Every replay, render and rollout makes its environment from the file's env_kwargs: those are the upload's."""
    from worker.policy.check import NotSimulatable, simulation_of
    from worker.sim.env import UnsafeEnvArgs, env_args_for, make_env_from_args

    env_args = env_args_for("Lift")
    env_args["env_kwargs"].update(kwargs)
    with pytest.raises(UnsafeEnvArgs, match=named):
        make_env_from_args(env_args)
    with pytest.raises(NotSimulatable, match=named):
        simulation_of(env_args, ["robot0_eef_pos"])


def test_the_generators_and_robomimics_env_kwargs_pass():
    from worker.sim.env import check_env_kwargs, env_args_for

    for task in ("Lift", "PickPlaceCan", "NutAssemblySquare"):
        check_env_kwargs(env_args_for(task)["env_kwargs"])
    check_env_kwargs({"has_renderer": False, "has_offscreen_renderer": True, "ignore_done": True,
                      "use_object_obs": True, "use_camera_obs": True, "camera_depths": False, "control_freq": 20,
                      "controller_configs": {"type": "OSC_POSE"}, "robots": ["Panda"], "reward_shaping": False,
                      "camera_names": ["agentview", "robot0_eye_in_hand"], "camera_heights": 84,
                      "camera_widths": 84, "render_gpu_device_id": 0})
