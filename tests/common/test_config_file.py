"""The YAML configuration file: estimator sections, service options, errors naming the key."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest
import yaml

from graspstate.cli import config as config_cli
from graspstate.common.config_file import (
    ConfigError,
    GraspstateConfig,
    apply_section,
    config_flag_value,
    dump,
    estimator_sections,
    load_config,
)
from graspstate.common.estimation.config import PARAMETERS, EkfConfig, MeasurementModel


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "graspstate.yaml"
    path.write_text(text)
    return path


def test_every_estimator_parameter_is_in_exactly_one_section() -> None:
    fields = [f.name for f in dataclasses.fields(EkfConfig)]
    listed = [name for names in estimator_sections().values() for name in names]
    assert sorted(listed) == sorted(fields)
    assert all(PARAMETERS[n].doc for n in fields)


def test_estimator_values_by_section(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, """
estimator:
  joints: {sigma_contact_m: 0.003, measurement: normal, contact_noise_period_s: null}
  torque: {force_threshold_N: 5, torque_kinematic_first: false}
  stepping: {update_rate_hz: 50}
"""))
    assert cfg.estimator == EkfConfig(sigma_contact_m=0.003, measurement=MeasurementModel.NORMAL,
                                      contact_noise_period_s=None, force_threshold_N=5,
                                      torque_kinematic_first=False, update_rate_hz=50)


@pytest.mark.parametrize(("text", "named"), [
    ("estimator: {joints: {sigma_contact_m: -0.001}}", "estimator.joints.sigma_contact_m"),
    ("estimator: {joints: {sigma_contact_m: fast}}", "estimator.joints.sigma_contact_m"),
    ("estimator: {update: {iterations: 2.5}}", "estimator.update.iterations"),
    ("estimator: {torque: {torque_kinematic_first: 1}}", "estimator.torque.torque_kinematic_first"),
    ("estimator: {torque: {friction_angle_rad: 2.0}}", "estimator.torque.friction_angle_rad"),
    ("estimator: {joints: {measurement: half}}", "estimator.joints.measurement"),
    ("estimator: {joints: {sigma_contakt_m: 0.001}}", "estimator.joints.sigma_contakt_m"),
    ("estimator: {sigma_contact_m: 0.001}", "belongs under estimator.joints"),
    ("estimatr: {}", "estimatr"),
    ("estimator: [1, 2]", "estimator"),
    ("estimator: {joints: {sigma_contact_m: 0.001}", "line"),
])
def test_bad_values_name_the_file_and_key(tmp_path: Path, text: str, named: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value)
    assert named in str(info.value)


def service_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("output")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed")
    p.add_argument("--compression", choices=("zstd", "none"), default="zstd")
    p.add_argument("--with-ground-truth", action="store_true")
    p.add_argument("--connect", action="append", default=[])
    return p


def test_a_service_section_sets_defaults_the_command_line_overrides() -> None:
    p = service_parser()
    apply_section(p, {"speed": 2, "compression": "none", "with_ground_truth": True,
                      "connect": ["tcp/10.0.0.2:7447"]}, "f.yaml", "services.player")
    args = p.parse_args(["out.mcap"])
    assert (args.speed, args.compression, args.with_ground_truth, args.connect) == (
        2.0, "none", True, ["tcp/10.0.0.2:7447"])
    assert p.parse_args(["out.mcap", "--speed", "0.5"]).speed == 0.5


@pytest.mark.parametrize(("values", "named"), [
    ({"speeed": 2.0}, "services.player.speeed: unknown key"),
    ({"speed": "fast"}, "services.player.speed: 'fast'"),
    ({"speed": [1, 2]}, "services.player.speed"),
    ({"compression": "gzip"}, "expected one of ['zstd', 'none']"),
    ({"with_ground_truth": "yes please"}, "services.player.with_ground_truth"),
    ({"output": "x.mcap"}, "positional argument"),
])
def test_bad_service_values_name_the_key(values: dict, named: str) -> None:
    with pytest.raises(ConfigError, match=None) as info:
        apply_section(service_parser(), values, "f.yaml", "services.player")
    assert named in str(info.value)


def test_config_flag_is_found_before_parsing() -> None:
    assert config_flag_value(["x", "--config", "a.yaml", "--speed", "2"]) == "a.yaml"
    assert config_flag_value(["--config=b.yaml"]) == "b.yaml"
    assert config_flag_value(["--speed", "2"]) is None


def test_dump_lists_every_key_and_reads_back_as_the_same_config(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "estimator: {joints: {sigma_contact_m: 0.004}}\n"
                                      "features: {extracted: {canny_virtual: [25, 75]}}\n"
                                      "services: {recorder: {compression: lz4}}\n"))
    text = dump(cfg, config_cli.transport_parser(), config_cli.service_parsers())
    for name, spec in PARAMETERS.items():
        line = next(s for s in text.splitlines() if s.strip().startswith(f"{name}:"))
        assert spec.doc in line
    from graspstate.common.vision.feature_config import DOCS, FeatureConfigs

    for section, values in dataclasses.asdict(FeatureConfigs()).items():
        assert set(DOCS[section]) == set(values)  # a line for every field, none for others
        for name in values:
            assert f"{name}: " in text and DOCS[section][name] in text
    assert "sigma_contact_m: 0.004" in text
    assert "compression: lz4" in text
    again = load_config(write(tmp_path, text))
    assert again.estimator == cfg.estimator
    assert again.features == cfg.features and again.features.extracted.canny_virtual == (25, 75)
    assert again.services["recorder"]["compression"] == "lz4"
    assert yaml.safe_load(text)["transport"]["namespace"] == "graspstate"


def test_config_command_dumps_defaults_and_rejects_an_unknown_service(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from graspstate.cli import main

    assert main(["config", "--dump"]) == 0
    out = capsys.readouterr().out
    assert load_config(write(tmp_path, out)).estimator == GraspstateConfig().estimator
    bad = write(tmp_path, "services: {plyer: {speed: 2}}\n")
    assert main(["config", "--dump", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "services.plyer: unknown service" in err and str(bad) in err


def test_readme_example_is_a_valid_file(tmp_path: Path) -> None:
    """The configuration file shown in the README loads as it stands."""
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    blocks = [b.split("```", 1)[0] for b in readme.split("```yaml\n")[1:]]
    examples = [b for b in blocks if b.startswith("estimator:")]
    assert examples, "the README shows no configuration file"
    for text in examples:
        path = tmp_path / "readme.yaml"
        path.write_text(text)
        config = load_config(path)
        assert config.services and config.transport
