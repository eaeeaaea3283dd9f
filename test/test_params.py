"""Parameters: YAML in the ROS params layout, typed and validated on load."""

import dataclasses

import pytest
import yaml

from orca_estimator.core.params import (
    EstimatorParams,
    ParameterError,
    default_params_path,
    field_specs,
    load_params,
    to_flat,
)


def test_the_defaults_are_config_dnano_yaml_exactly():
    assert load_params(default_params_path("dnano.yaml")) == EstimatorParams()


def test_thesis_yaml_differs_from_the_defaults_only_in_its_noise_model():
    thesis = to_flat(load_params(default_params_path("thesis.yaml")))
    default = to_flat(EstimatorParams())
    differ = {k for k in default if thesis[k] != default[k]}
    assert differ == {"noise.q_px_m2", "noise.q_vx_m2_s2", "noise.q_py_m2", "noise.q_vy_m2_s2",
                      "noise.q_yaw_rad2", "noise.q_yaw_rate_rad2_s2", "filter.gate_chi2",
                      "noise.camera_noise_tau_s"}
    assert thesis["noise.q_yaw_rad2"] == pytest.approx(0.045e-3)  # eq. 3.11


def test_node_defaults_are_the_yaml_node_keys():
    """The node without a params file runs config/dnano.yaml's pipeline and node settings."""
    from orca_estimator.nodes.estimator_params import NODE_PARAMS
    from orca_estimator.pipeline import PipelineConfig

    doc = yaml.safe_load(default_params_path("dnano.yaml").read_text())["/**"]["ros__parameters"]
    node_keys = {k: v for k, v in doc.items() if not isinstance(v, dict)}
    defaults = {**{k: v[0] for k, v in NODE_PARAMS.items()},
                **dataclasses.asdict(PipelineConfig())}
    assert set(node_keys) <= set(defaults), set(node_keys) - set(defaults)
    for key, value in node_keys.items():
        assert defaults[key] == value, key


def test_every_field_has_a_doc_and_numbers_have_a_range():
    for key, f in field_specs().items():
        assert f.metadata.get("doc"), key
        if isinstance(f.default, str):
            assert f.default in f.metadata["choices"], key
        elif not isinstance(f.default, bool):
            assert f.metadata["min"] <= f.default <= f.metadata["max"], key


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("vehicle.mass_kg", -1.0, "outside"),
        ("vehicle.mass_kg", "heavy", "number"),
        ("vehicle.mass_kg", float("nan"), "finite"),
        ("filter.substeps", 2.5, "integer"),
        ("tyres.rear_force_degradation", 1, "bool"),
        ("tyres.lateral_force_law", "pacejka", "one of"),
        ("vehicle.wheels", 4, "unknown"),
        ("filter.imm_sigma_accel_mps2", 0.5, "is now filter.imm_sigma_accel_x_mps2 and"),
    ],
)
def test_bad_values_are_refused_with_a_reason(tmp_path, key, value, match):
    sec, name = key.split(".")
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {sec: {name: value}}}}))
    with pytest.raises(ParameterError, match=match):
        load_params(path)


def test_node_only_keys_are_ignored_and_node_section_wins(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    vehicle: {mass_kg: 0.07}\n"
                    "estimator_node:\n  ros__parameters:\n    cars: [car1]\n"
                    "    vehicle: {mass_kg: 0.05}\n")
    assert load_params(path, node_name="estimator_node").vehicle.mass_kg == 0.05
    assert load_params(path, node_name="other_node").vehicle.mass_kg == 0.07
    assert load_params(path).vehicle.mass_kg == 0.07


def test_a_misspelt_section_and_broken_yaml_are_refused_with_where(tmp_path):
    path = tmp_path / "p.yaml"
    # another node's section is left alone; one within a letter or two of ours is a typo
    path.write_text("/**:\n  ros__parameters:\n    mpc: {horizon_steps: 30}\n"
                    "    vehicle: {mass_kg: 0.07}\n")
    assert load_params(path).vehicle.mass_kg == 0.07
    path.write_text("/**:\n  ros__parameters:\n    vehicel: {mass_kg: 0.07}\n")
    with pytest.raises(ParameterError, match=r"vehicel \(did you mean vehicle\?\)"):
        load_params(path)
    path.write_text("/**:\n  ros__parameters:\n    vehicle: {mass_kg: [0.07}\n")
    with pytest.raises(ParameterError, match=r"not valid YAML \(.*line 3\)"):
        load_params(path)


def test_numbers_ros_reads_as_doubles_load_too(tmp_path):
    """YAML 1.1 reads 1e-7 (no dot) as a string; ROS's parameter parser reads a double."""
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    noise: {q_px_m2: 1e-7, r_px_m2: 2E-8}\n"
                    "    filter: {substeps: 2}\n")
    p = load_params(path)
    assert p.noise.q_px_m2 == 1e-7 and p.noise.r_px_m2 == 2e-8 and p.filter.substeps == 2
    path.write_text("/**:\n  ros__parameters:\n    noise: {q_px_m2: 1e-7x}\n")
    with pytest.raises(ParameterError, match="number"):
        load_params(path)


def test_cross_field_checks_live_in_the_params_object():
    with pytest.raises(ParameterError, match="duty_min"):
        EstimatorParams().replace(**{"limits.duty_min": 0.0, "limits.duty_max": 0.0})


def test_replace_validates():
    p = EstimatorParams()
    assert p.replace(**{"vehicle.lf_m": 0.03}).vehicle.lf_m == 0.03
    with pytest.raises(ParameterError):
        p.replace(**{"vehicle.lf_m": 0.0})
    assert set(to_flat(p)) == set(field_specs())
