"""Config files: every setting is checked at load time; a bad file gives one line naming it."""

import re

import pytest

from equivreg.errors import InputError
from equivreg.train import StageConfig, load_config


@pytest.mark.parametrize(
    "text,message",
    [
        ("[stage2]\nlr = nan", "stage2.lr = nan: must be a number > 0"),
        ("[stage2]\nlr = inf", "stage2.lr = inf: must be a number > 0"),
        ("[stage1]\nsteps = 2.5", "stage1.steps = 2.5: must be an integer >= 0"),
        ("[stage1]\nbatch_size = 1e12", "stage1.batch_size = 1000000000000.0: must be an integer in [1, 4096]"),
        ("[stage1]\nbatch_size = 5000", "stage1.batch_size = 5000: must be an integer in [1, 4096]"),
        ("[stage2]\nbatch_size = true", "stage2.batch_size = True: must be an integer in [1, 4096]"),
        ("[stage1]\npoints = [100]", "stage1.points = [100]: must be a list of 2 integers in [21, 100000]"),
        ("[stage1]\npoints = [200, 100]", "stage1.points = [200, 100]: must be [low, high] with low <= high"),
        ("[stage1]\nnoise = -0.5", "stage1.noise = -0.5: must be a number >= 0"),
        ("[stage2]\nlr = 1e-3\nlr_min = 1e-2", "stage2.lr_min = 0.01: must lie in [0, lr] = [0, 0.001]"),
        ("seed = -1", "seed = -1: must be an integer in [0, 4294967295]"),
        ("compile = 1", "compile = 1: must be true or false"),
        ("[stage2]\noccupancy_balanced = 'yes'", "stage2.occupancy_balanced = 'yes': must be true or false"),
        ("[data]\nsources = 'procedural:8'", "data.sources = 'procedural:8': must be a list of strings"),
        ("[data]\nsources = []", "data.sources = []: name at least one source"),
        ("[val]\npoints = 20", "val.points = 20: must be an integer in [21, 100000]"),
        ("[stage1]\nbatch_size = 4000", "stage1: one step needs about 500 GiB"),
    ],
)
def test_bad_settings_name_the_file_the_field_and_the_range(tmp_path, text, message):
    path = tmp_path / "cfg.toml"
    path.write_text(f"preset = 'tiny'\n{text}\n")
    with pytest.raises(InputError, match=f"^{re.escape(f'{path}: {message}')}"):
        load_config(path)


def test_the_training_recipes_kept_under_training_load():
    from pathlib import Path

    configs = sorted((Path(__file__).resolve().parents[2] / "training").glob("*/config.toml"))
    assert configs, "no recipe configs under training/"
    loaded = {p.parent.name: load_config(p) for p in configs}
    assert loaded["tiny-bal"].stage2.occupancy_balanced and not loaded["tiny-lite"].stage2.occupancy_balanced


def test_numbers_of_the_right_kind_are_taken():
    assert StageConfig(lr=1, noise=0).lr == 1  # an integer is a number
    with pytest.raises(InputError, match=re.escape("queries = 0: must be an integer in [1, 100000]")):
        StageConfig(queries=0)


@pytest.mark.parametrize(
    "name,data",
    [
        ("latin1.toml", b"preset = 'tiny'\n# caf\xe9\n"),
        ("latin1.yaml", b"preset: caf\xe9\n"),
        ("bad.yaml", b"preset: [tiny\n"),
        ("bad.toml", b"[stage1\n"),
        ("list.yaml", b"- 1\n- 2\n"),
        ("keys.yaml", b"1: 2\nx: 3\n"),
    ],
)
def test_unreadable_config_files_give_one_line_naming_the_file(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(InputError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


def test_yaml_reads_exponents_without_a_dot_as_numbers(tmp_path):
    """PyYAML (YAML 1.1) reads ``1e-4`` as text; configs mean the number, as TOML does."""
    from equivreg.train.config import load_config

    path = tmp_path / "c.yaml"
    path.write_text("preset: tiny\nstage2:\n  lr: 1e-4\n  steps: 5\n  noise: 2E-2\n")
    cfg = load_config(path)
    assert cfg.stage2.lr == 1e-4 and cfg.stage2.noise == 0.02 and cfg.stage2.steps == 5 and isinstance(cfg.stage2.steps, int)
