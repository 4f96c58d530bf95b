"""``--config FILE`` on `graspstate service NAME` and `graspstate eval`: the file's sections
become defaults, the command line wins, a bad key stops the command with one line naming it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from graspstate.cli import main
from graspstate.cli.eval import parse_params
from graspstate.cli.service import build_service_parser
from graspstate.common.config_file import load_config

KETCHUP = Path(__file__).resolve().parents[2] / "recordings" / "ketchup.mcap"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "graspstate.yaml"
    path.write_text(text)
    return path


def test_service_takes_transport_and_its_own_section(tmp_path: Path) -> None:
    cfg = _write(tmp_path, "transport: {namespace: lab_a, connect: [tcp/10.0.0.2:7447]}\n"
                           "services:\n  recorder: {with_ground_truth: true, chunk_size: 4096}\n"
                           "  player: {speed: 2.0}\n"
                           "estimator:\n  joints: {sigma_contact_m: 0.003}\n")
    args = build_service_parser("recorder").parse_args(["out.mcap", "--config", str(cfg)])
    assert (args.namespace, args.connect) == ("lab_a", ["tcp/10.0.0.2:7447"])
    assert args.with_ground_truth is True and args.chunk_size == 4096
    assert args.estimator_config.sigma_contact_m == 0.003
    # the command line wins over the file
    args = build_service_parser("recorder").parse_args(
        ["out.mcap", "--config", str(cfg), "--namespace", "lab_b", "--chunk-size", "8192"])
    assert (args.namespace, args.chunk_size) == ("lab_b", 8192)
    # without a file: the parsers' own defaults
    args = build_service_parser("recorder").parse_args(["out.mcap"])
    assert args.with_ground_truth is False and args.estimator_config is None


@pytest.mark.parametrize(("text", "named"), [
    ("services:\n  recorder: {with_ground_truth: 3}\n", "services.recorder.with_ground_truth"),
    ("services:\n  recorder: {namespace: x}\n", "services.recorder.namespace"),
    ("transport: {nmespace: x}\n", "transport.nmespace"),
    ("services:\n  recorder: {output: x.mcap}\n", "services.recorder.output"),
    ("estimator:\n  joints: {sigma_contact_m: -1}\n", "estimator.joints.sigma_contact_m"),
])
def test_bad_file_is_one_line_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             text: str, named: str) -> None:
    cfg = _write(tmp_path, text)
    with pytest.raises(SystemExit) as exit_info:
        main(["service", "recorder", str(tmp_path / "o.mcap"), "--config", str(cfg)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err and str(cfg) in err
    assert not (tmp_path / "o.mcap").exists()


def test_param_overrides_the_file_estimator(tmp_path: Path) -> None:
    cfg = load_config(_write(tmp_path, "estimator:\n  joints: {sigma_contact_m: 0.004}\n"
                                       "  process_noise: {sigma_pos_rw_m: 0.02}\n"))
    merged = parse_params(["sigma_contact_m=0.001"], cfg.estimator)
    assert merged.sigma_contact_m == 0.001 and merged.sigma_pos_rw_m == 0.02


def _eval(args: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    assert main(["eval", str(KETCHUP), "--modes", "joints", "--duration", "6", "--json",
                 *args]) == 0
    return json.loads(capsys.readouterr().out)["recordings"][0]["results"][0]


def test_eval_uses_the_file_and_param_wins(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    cfg = _write(tmp_path, "estimator:\n  joints: {sigma_contact_m: 0.01}\n")
    default = _eval([], capsys)
    from_file = _eval(["--config", str(cfg)], capsys)
    from_param = _eval(["--param", "sigma_contact_m=0.01"], capsys)
    overridden = _eval(["--config", str(cfg), "--param", "sigma_contact_m=0.003"], capsys)
    key = "terminal_pos_err_mm"
    assert from_file[key] == from_param[key] != default[key]
    assert overridden[key] == _eval(["--param", "sigma_contact_m=0.003"], capsys)[key]


def test_eval_bad_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = _write(tmp_path, "estimator:\n  jonts: {}\n")
    assert main(["eval", str(KETCHUP), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "estimator.jonts" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("text", "named"), [
    ("features:\n  extracted: {min_matches: 0}\n", "features.extracted.min_matches"),
    ("features:\n  extracted: {canny_virtual: [30]}\n", "features.extracted.canny_virtual"),
    ("features:\n  apriltag: {quad_decimat: 2}\n", "features.apriltag.quad_decimat"),
    ("features:\n  apriltag: {sigma_px: 0}\n", "features.apriltag.sigma_px"),
    ("features:\n  contours: {}\n", "features.contours"),
])
def test_bad_feature_parameters_name_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             text: str, named: str) -> None:
    cfg = _write(tmp_path, text)
    assert main(["eval", str(KETCHUP), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err and str(cfg) in err, err


def test_feature_parameters_reach_the_vision_service_and_eval(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = _write(tmp_path, "features:\n  apriltag: {min_quad_area_px: 1.0e9}\n"
                           "  extracted: {min_matches: 12, canny_virtual: [20, 70]}\n")
    args = build_service_parser("vision").parse_args(["--config", str(cfg)])
    assert args.features_config.apriltag.min_quad_area_px == 1e9
    assert args.features_config.extracted.canny_virtual == (20.0, 70.0)
    assert args.features_config.extracted.min_matches == 12
    # eval: no tag is that large, so no AprilTag set is fused; the defaults fuse them
    run = ["eval", str(KETCHUP), "--modes", "joints+torque+apriltag", "--duration", "2", "--json"]
    assert main(run) == 0
    assert json.loads(capsys.readouterr().out)["recordings"][0]["results"][0]["feature_sets"] > 5
    assert main([*run, "--config", str(cfg)]) == 0
    assert json.loads(capsys.readouterr().out)["recordings"][0]["results"][0]["feature_sets"] == 0
