import pytest

from hps_core.config import Config, load_config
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
