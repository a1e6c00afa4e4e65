"""Scenario files: every one loads, round-trips through yaml_dump_typed, and bad input gives one clear line."""

import pytest
from pydrake.common.yaml import yaml_load_typed

from h2a_drake.config import Scenario, dump_scenario, load_scenario, scenario_names
from h2a_drake.errors import H2AError
from h2a_drake.paths import DIAGRAMS_DIR
from tests.conftest import SCENARIO_FILES, all_scenarios


def test_every_task_has_a_scenarios_file_with_three_variants():
    stems = {f.name for f in SCENARIO_FILES}
    assert "pour_in_bowl.scenarios.yaml" in stems
    for f in SCENARIO_FILES:
        if f.name.startswith(("pour_in_bowl", "hang_mug_tree", "prepare_table")):
            assert {"S1", "S2", "OOD"} <= set(scenario_names(f)), f


@pytest.mark.parametrize("file,name", all_scenarios(), ids=lambda x: getattr(x, "name", x))
def test_scenario_loads_and_round_trips(file, name):
    scenario = load_scenario(file, name)
    assert scenario.variant == name
    assert scenario.objects, "a scenario without objects"
    text = dump_scenario(scenario)
    again = yaml_load_typed(schema=Scenario, data=text)
    assert dump_scenario(again) == text


def test_variants_differ(pour_s1):
    from h2a_drake.paths import DIAGRAMS_DIR

    s2 = load_scenario(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml", "S2")
    ood = load_scenario(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml", "OOD")
    layouts = {tuple((o.model, o.x, o.y) for o in s.objects) for s in (pour_s1, s2, ood)}
    assert len(layouts) == 3


def test_unknown_name_is_one_clear_line(tmp_path):
    from h2a_drake.paths import DIAGRAMS_DIR

    with pytest.raises(H2AError, match=r"unknown scenario name 'S9'.*S1, S2, OOD"):
        load_scenario(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml", "S9")


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(H2AError, match="scenario file not found"):
        load_scenario(tmp_path / "nope.yaml", "S1")
    bad = tmp_path / "bad.scenarios.yaml"
    bad.write_text("S1: [unclosed\n")
    with pytest.raises(H2AError, match="not valid YAML"):
        load_scenario(bad, "S1")
    wrong_task = tmp_path / "wrong.scenarios.yaml"
    wrong_task.write_text("S1:\n  task: juggling\n  objects: [{name: a, model: cup}]\n")
    with pytest.raises(H2AError, match="unknown task 'juggling'"):
        load_scenario(wrong_task, "S1")
    wrong_field = tmp_path / "field.scenarios.yaml"
    wrong_field.write_text("S1:\n  task: pour_in_bowl\n  objectz: []\n")
    with pytest.raises(H2AError, match="cannot read scenario 'S1'"):
        load_scenario(wrong_field, "S1")


@pytest.mark.parametrize("file,threshold", [("hang_mug_tree", 0.1), ("tiago_hang_mug_tree", 0.1),
                                            ("prepare_table", 0.1), ("pour_in_bowl", 1.0),
                                            ("tiago_pour_in_bowl", 1.0)])
def test_scenario_files_set_sap_near_rigid_threshold_and_keep_the_rest_of_the_plant_config(file, threshold):
    # A partial plant_config in a file keeps the defaults it does not name (SAP, 2 ms, hydroelastic).
    for name in ("S1", "S2", "OOD"):
        c = load_scenario(DIAGRAMS_DIR / f"{file}.scenarios.yaml", name).plant_config
        assert c.sap_near_rigid_threshold == threshold
        assert (c.time_step, c.discrete_contact_approximation, c.contact_model) == (
            0.002, "sap", "hydroelastic_with_fallback")
