from pathlib import Path

import pytest

from interactron.config import Config, ConfigError, load_config, parse_override

from .conftest import ROOT, SMOKE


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
    assert cfg.collect.n_test_tasks == 7
    assert parse_override("a.b.c=[1, 2]") == {"a": {"b": {"c": [1, 2]}}}
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        parse_override("collect.depth")


def test_missing_file_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")
