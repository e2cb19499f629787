import dataclasses
from pathlib import Path

import pytest

from interactron.config import Config, ConfigError, load_config, parse_override

from .conftest import ROOT, SHIPPED_METHODS, SHIPPED_PRESETS, SMOKE


def test_cpu_preset_spells_out_the_defaults() -> None:
    assert load_config(ROOT / "configs" / "cpu.yaml") == Config()


def test_extends_merges_over_parent() -> None:
    cfg = load_config(SMOKE)
    assert cfg.sim.image_size == 64 and cfg.collect.depth == 2
    assert cfg.sim.fov_deg == 90.0  # inherited from cpu.yaml
    assert load_config(ROOT / "configs" / "cpu_alt.yaml").sim.domain == "alt"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(text)
    return path


def test_unknown_key_names_key_and_file(tmp_path: Path) -> None:
    path = _write(tmp_path, "sim:\n  image_sise: 64\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: unknown key 'sim\.image_sise'"):
        load_config(path)


@pytest.mark.parametrize(("text", "pattern"), [
    ("sim:\n  image_size: big\n", r"'sim\.image_size' must be int, got str"),
    ("sim:\n  image_size: 1.5\n", r"'sim\.image_size' must be int"),
    ("sim:\n  shadows: 3\n", r"'sim\.shadows' must be bool"),
    ("sim:\n  domain: moon\n", r"'sim\.domain' is 'moon'; choose one of default, alt"),
    ("collect: 3\n", r"'collect' must be a mapping"),
    ("collect:\n  depth: 0\n", r"collect\.depth must lie in 1\.\.10"),
    ("sim: [1\n", r"not valid YAML"),
])
def test_bad_values_fail_with_one_line(tmp_path: Path, text: str, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(_write(tmp_path, text))
    assert "\n" not in str(info.value)


def test_float_fields_accept_ints_and_overrides_apply() -> None:
    cfg = load_config(SMOKE, ["sim.fov_deg=60", "collect.n_test_tasks=7"])
    assert cfg.sim.fov_deg == 60.0 and isinstance(cfg.sim.fov_deg, float)
    assert load_config(SMOKE, ["adapt.alpha=1e-3"]).adapt.alpha == 1e-3  # YAML: a string
    assert cfg.collect.n_test_tasks == 7
    assert parse_override("a.b.c=[1, 2]") == {"a": {"b": {"c": [1, 2]}}}
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        parse_override("collect.depth")


def test_missing_file_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")


@pytest.mark.parametrize(("override", "message"), [
    ("train.batch_size=0", "train.epochs and train.batch_size must be >= 1"),
    ("supervisor.image_pool=5", "supervisor.image_pool must lie in 0..4 (the detector's 4x4"),
    ("adapt.alpha=.nan", "adapt.alpha is nan; it must be a finite number"),
    ("sim.fov_deg=.inf", "sim.fov_deg is inf; it must be a finite number"),
    ("detector.n_heads=3", "detector.d_model (32) must be a multiple of 4 (sine positions) and "
                           "of detector.n_heads (3)"),
    ("supervisor.n_heads=3", "supervisor.width (32) must be a multiple of supervisor.n_heads"),
    ("detector.dropout=1.0", "detector.dropout must lie in [0, 1)"),
    ("pretrain.hflip=1.5", "pretrain.hflip and colour_jitter must lie in [0, 1]"),
    ("pretrain.lr=0", "pretrain.lr and grad_clip must be > 0"),
    ("train.grad_clip=0", "train.grad_clip > 0"),
    ("train.explore_per_step=0", "train.explore_per_step, max_bad_steps"),
    ("pseudo_label.threshold=2", "pseudo_label.threshold must lie in [0, 1]"),
    ("tent.lr=-1", "pseudo_label.lr and tent.lr must be >= 0"),
    ("collect.max_pose_tries=0", "collect.max_pose_tries must be >= 1"),
    ("sim.rotate_step_deg=0", "sim.rotate_step_deg must lie in (0, 360)"),
    ("adapt.alpha=1e30", "adapt.alpha is 1e+30; it must be <= 100 (a step size"),
    ("pretrain.batch_size=100000", "a pretraining batch of 100000 frames of 64 px takes 4.9 "
                                   "GB"),
    ("sim.image_size=2048", "the detector's encoder attends over 16384 tokens (128x128 at "
                            "2048 px): 4.3 GB an image"),
    ("sim.min_box_area=100000", "sim.min_box_area must lie in 1..4096"),
])
def test_every_section_is_validated(override: str, message: str) -> None:
    load_config(SMOKE)  # valid without the override
    with pytest.raises(ConfigError) as info:
        load_config(SMOKE, [override])
    text = str(info.value)
    assert text.startswith(f"--set {override}: ") and message in text and "\n" not in text


def test_an_unknown_or_ill_typed_set_key_is_blamed_on_the_set() -> None:
    with pytest.raises(ConfigError, match=r"^--set collect\.dpth=1: unknown key 'collect\.dpth'"):
        load_config(SMOKE, ["collect.dpth=1"])
    with pytest.raises(ConfigError, match=r"^--set sim\.image_size=big: 'sim\.image_size' must be"):
        load_config(SMOKE, ["sim.image_size=big"])


def test_the_feature_grid_is_the_detectors() -> None:
    from interactron.config import feature_grid
    from interactron.models.detr.detector import Detector

    for name in ("cpu", "smoke", "paper"):
        cfg = load_config(ROOT / "configs" / f"{name}.yaml")
        assert feature_grid(cfg) == Detector(cfg.detector, 25, cfg.sim.image_size).grid, name


@pytest.mark.parametrize("name", SHIPPED_PRESETS)
def test_the_shipped_checkpoints_hold_their_presets_config(name: str) -> None:
    from interactron.checkpoint import SHIPPED, read_checkpoint

    preset = load_config(ROOT / "configs" / f"{name}.yaml")
    for method in SHIPPED_METHODS:
        cfg = read_checkpoint(SHIPPED / name / method)[1]
        assert dataclasses.replace(cfg, train=dataclasses.replace(
            cfg.train, detector=preset.train.detector)) == preset, method


def test_every_numeric_field_has_an_upper_bound() -> None:
    """A value no run could use (1e30, 10**12) is refused up front, never met as a NaN score
    or an allocation that grows without limit."""
    from .test_hardening import _numeric_fields

    for key, tp in _numeric_fields():
        value = "1e30" if tp is float else str(10**12)
        with pytest.raises(ConfigError, match=rf"^--set {key}={value}: .* must "):
            load_config(SMOKE, [f"{key}={value}"])
