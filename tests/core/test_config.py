import dataclasses
import typing

import pytest

from hps_core.config import (
    BodyModelName,
    BvhSkeleton,
    CalibrateSection,
    CalibrationModel,
    Config,
    ExtractorName,
    FitAlgorithm,
    MatcherName,
    MatchPrecision,
    RetrievalName,
    load_config,
)
from hps_core.errors import InputError


def test_defaults():
    config = load_config()
    assert config.body.model == "anny"
    assert config.capture.fps == 30.0
    assert config.body.betas == []


def test_capture_toml_then_cli_overrides(tmp_path):
    toml = tmp_path / "capture.toml"
    toml.write_text('[capture]\nfps = 25\nsubject = "P03"\n[body]\nmodel = "smpl"\nheight = 0.8\n')
    config = load_config(toml, ["body.height=0.3", "capture.subject=P04", "body.betas=[0.5, -1]"])
    assert config.capture.fps == 25.0 and isinstance(config.capture.fps, float)
    assert config.body.model == "smpl"
    assert config.body.height == 0.3  # the CLI wins over capture.toml
    assert config.capture.subject == "P04"  # a bare word reads as a string
    assert config.body.betas == [0.5, -1.0]


def test_missing_capture_toml_gives_defaults(tmp_path):
    assert load_config(tmp_path / "capture.toml") == Config()


@pytest.mark.parametrize(
    "text, problem",
    [
        ("[nosuch]\na = 1\n", "unknown config section"),
        ("[body]\nnosuch = 1\n", "unknown key body.nosuch"),
        ('[capture]\nfps = "fast"\n', "expected a number"),
        ("[capture\n", "not valid TOML"),
        ("capture = 3\n", r"must be a \[table\]"),
    ],
)
def test_bad_capture_toml_names_the_file(tmp_path, text, problem):
    toml = tmp_path / "capture.toml"
    toml.write_text(text)
    with pytest.raises(InputError, match=problem) as info:
        load_config(toml)
    assert str(toml) in str(info.value)


@pytest.mark.parametrize(
    "override, problem",
    [
        ("body.model", "expected section.key=value"),
        ("model=anny", "expected section.key=value"),
        ("body.nosuch=1", "unknown key"),
        ("capture.fps=true", "expected a number"),
        ("body.betas=3", "expected a list"),
    ],
)
def test_bad_overrides(override, problem):
    with pytest.raises(InputError, match=problem) as info:
        load_config(None, [override])
    assert "--set" in str(info.value)


def test_digest_tracks_the_named_sections():
    a, b = Config(), Config()
    b.capture.fps = 60.0
    assert a.digest("body") == b.digest("body")
    assert a.digest("capture") != b.digest("capture")
    assert a.digest() != b.digest()


# --- choice fields: typing.Literal, checked by the loader ----------------------------------------

CHOICES = [
    ("body", "model", ("anny", "smpl", "capsule")),
    ("imu", "bvh_skeleton", ("auto", "cmu", "xsens")),
    ("calibrate", "model", ("OPENCV", "FULL_OPENCV", "PINHOLE")),
    ("map", "extractor", ("sift", "superpoint", "disk", "aliked")),
    ("map", "matcher", ("mutual_ratio", "lightglue")),
    ("map", "retrieval", ("vlad", "netvlad")),
    ("localize", "extractor", ("sift", "superpoint", "disk", "aliked", "")),
    ("localize", "matcher", ("mutual_ratio", "lightglue")),
    ("localize", "retrieval", ("vlad", "netvlad", "")),
    ("localize", "match_precision", ("auto", "float32", "bfloat16")),
    ("fit", "algorithm", ("main", "modified")),
]


@pytest.mark.parametrize("section, key, allowed", CHOICES)
def test_choice_fields_are_literals(section, key, allowed):
    hint = typing.get_type_hints(type(Config().section(section)))[key]
    assert typing.get_origin(hint) is typing.Literal
    assert typing.get_args(hint) == allowed
    assert getattr(Config().section(section), key) in allowed


@pytest.mark.parametrize("section, key, allowed", CHOICES)
def test_a_choice_outside_the_list_names_the_file_and_the_choices(tmp_path, section, key, allowed):
    toml = tmp_path / "capture.toml"
    toml.write_text(f'[{section}]\n{key} = "nosuch"\n')
    with pytest.raises(InputError, match="expected one of") as info:
        load_config(toml)
    message = str(info.value)
    assert str(toml) in message and f"{section}.{key}" in message and "'nosuch'" in message
    assert all(choice in message for choice in allowed)


@pytest.mark.parametrize("section, key, allowed", CHOICES)
def test_a_choice_outside_the_list_in_set_names_set_and_the_choices(section, key, allowed):
    with pytest.raises(InputError, match="expected one of") as info:
        load_config(None, [f"{section}.{key}=nosuch"])
    message = str(info.value)
    assert f"--set {section}.{key}=nosuch" in message
    assert all(choice in message for choice in allowed)


def test_a_choice_must_be_a_string_of_the_list(tmp_path):
    toml = tmp_path / "capture.toml"
    toml.write_text("[fit]\nalgorithm = 3\n")
    with pytest.raises(InputError, match="expected one of main, modified, got 3"):
        load_config(toml)


def test_choices_load_from_toml_and_set_and_digest(tmp_path):
    toml = tmp_path / "capture.toml"
    toml.write_text('[body]\nmodel = "capsule"\n[calibrate]\nmodel = "PINHOLE"\nreject_factor = inf\n')
    config = load_config(toml, ["fit.algorithm=main", 'localize.match_precision="float32"'])
    assert (config.body.model, config.calibrate.model) == ("capsule", "PINHOLE")
    assert (config.fit.algorithm, config.localize.match_precision) == ("main", "float32")
    assert config.calibrate.reject_factor == float("inf")
    assert config.digest("fit") != Config().digest("fit")
    assert config.digest("fit") == load_config(None, ["fit.algorithm=main"]).digest("fit")


def test_the_library_registries_agree_with_the_config_choices():
    from hps_core.body import BODY_MODELS
    from hps_core.calibration.checkerboard import CALIBRATION_MODELS
    from hps_core.imu.retarget import BVH_JOINT_MAPS
    from hps_core.localization.features import EXTRACTORS
    from hps_core.localization.matching import MATCHERS, match_dtype
    from hps_core.localization.retrieval import RETRIEVALS
    from hps_core.stages.fit import ALGORITHMS

    assert typing.get_args(BodyModelName) == BODY_MODELS
    assert typing.get_args(BvhSkeleton) == ("auto", *BVH_JOINT_MAPS)
    assert typing.get_args(CalibrationModel) == CALIBRATION_MODELS
    assert set(typing.get_args(ExtractorName)) == set(EXTRACTORS)
    assert set(typing.get_args(MatcherName)) == set(MATCHERS)
    assert set(typing.get_args(RetrievalName)) == set(RETRIEVALS)
    assert typing.get_args(FitAlgorithm) == ALGORITHMS
    for precision in typing.get_args(MatchPrecision):
        match_dtype(precision)  # each is accepted
    with pytest.raises(InputError):
        match_dtype("float16")


# --- calibration: every setting lives in CalibrateSection -----------------------------------------


def test_calibration_options_come_from_the_config():
    from hps_core.calibration import checkerboard as cal

    fields = {f.name for f in dataclasses.fields(CalibrateSection)}
    assert set(cal.options()) == fields - {"board", "square_m"}
    assert cal.options() == {k: getattr(CalibrateSection(), k) for k in cal.options()}
    config = load_config(None, ["calibrate.stride=4", "calibrate.subpix_eps=0.1", "calibrate.model=PINHOLE"])
    conf = cal.options(config.calibrate, max_views=7)
    assert (conf["stride"], conf["subpix_eps"], conf["model"], conf["max_views"]) == (4, 0.1, "PINHOLE", 7)
    assert not hasattr(cal, "DEFAULTS")
