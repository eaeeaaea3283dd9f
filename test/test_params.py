"""Parameters: YAML in the ROS params layout, typed and validated on load."""

import dataclasses

import pytest

from orca_estimator.core.params import (
    EstimatorParams,
    ParameterError,
    default_params_path,
    field_specs,
    load_params,
    to_flat,
)


def test_shipped_configs_load_and_validate():
    for name in ("dnano.yaml", "thesis.yaml"):
        p = load_params(default_params_path(name))
        assert p.vehicle.mass_kg == pytest.approx(0.041)
    # thesis.yaml is the thesis' noise model: the code defaults
    assert load_params(default_params_path("thesis.yaml")) == EstimatorParams()


def test_every_field_has_a_doc_and_numbers_have_a_range():
    for key, f in field_specs().items():
        assert f.metadata.get("doc"), key
        if not isinstance(f.default, bool):
            assert f.metadata["min"] <= f.default <= f.metadata["max"], key


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("vehicle.mass_kg", -1.0, "outside"),
        ("vehicle.mass_kg", "heavy", "number"),
        ("vehicle.mass_kg", float("nan"), "finite"),
        ("filter.substeps", 2.5, "integer"),
        ("tyres.rear_force_degradation", 1, "bool"),
        ("vehicle.wheels", 4, "unknown"),
    ],
)
def test_bad_values_are_refused_with_a_reason(tmp_path, key, value, match):
    sec, name = key.split(".")
    path = tmp_path / "p.yaml"
    import yaml

    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {sec: {name: value}}}}))
    with pytest.raises(ParameterError, match=match):
        load_params(path)


def test_node_only_keys_are_ignored_and_node_section_wins(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("estimator_node:\n  ros__parameters:\n    cars: [car1]\n"
                    "    vehicle: {mass_kg: 0.05}\n")
    p = load_params(path, node_name="estimator_node")
    assert p.vehicle.mass_kg == 0.05


def test_replace_validates():
    p = EstimatorParams()
    assert p.replace(**{"vehicle.lf_m": 0.03}).vehicle.lf_m == 0.03
    with pytest.raises(ParameterError):
        p.replace(**{"vehicle.lf_m": 0.0})
    assert set(to_flat(p)) == set(field_specs())
    assert dataclasses.is_dataclass(p)
