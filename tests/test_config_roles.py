"""Each config field declares its role on itself (interactron.config.fields_of_role), and the
stage keys read the roles: moving the baselines' knobs into sections of their own (layout 3)
moved no key."""

import types
from pathlib import Path

import pytest

from interactron.config import (
    BASELINE_SECTIONS,
    WHERE_AND_HOW_OFTEN,
    Config,
    ConfigError,
    added_at,
    fields_of_role,
    load_config,
    trained_under,
)
from interactron.data.store import SIM_ADDED
from interactron.reproduce import Study, identity, train_key

from .conftest import SMOKE

ROLES = ("identity", "where", "test_time", "baseline")


def test_every_field_has_one_role_declared_on_it() -> None:
    named = [name for role in ROLES for name in fields_of_role(role)]
    assert len(named) == len(set(named))  # one role each, and every leaf has one
    assert "seed" in named and "detector.d_model" in fields_of_role("identity")
    assert set(WHERE_AND_HOW_OFTEN) == set(fields_of_role("where")) >= {
        "store", "train.out", "collect.workers", "pretrain.log_every"}
    assert fields_of_role("test_time") == ("adapt.at_test",)
    assert set(fields_of_role("baseline")) == {
        "pseudo_label.threshold", "pseudo_label.lr", "tent.lr", "view_teacher.threshold",
        "view_teacher.floor", "view_teacher.background", "view_teacher.lr"}
    assert BASELINE_SECTIONS == ("pseudo_label", "tent", "view_teacher")
    assert set(trained_under()) == {"view_teacher.threshold", "view_teacher.floor",
                                    "view_teacher.background"}
    assert added_at()["supervisor.policy_causal"] is True
    assert SIM_ADDED == {"world": "shared", "twin_pairs": 0, "extra_categories": 0,
                         "detail_pairs": 0, "occluders": 0}


def test_a_where_or_baseline_field_moves_no_training_key() -> None:
    base = identity(load_config(SMOKE))
    assert identity(load_config(SMOKE, ["train.threads=3", "store=elsewhere", "tent.lr=0.7",
                                        "view_teacher.floor=0.2", "adapt.at_test=false"])) == base
    assert identity(load_config(SMOKE, ["adapt.alpha=0.07"])) != base


def test_the_keys_are_those_of_layout_2() -> None:
    """The keys a layout-2 config had (computed at the commit before the move, with
    adapt.view_threshold and adapt.tent_lr): the view teacher's knobs keyed where the view
    prior trains on them, and the evaluations' keys by the knobs' layout-2 names."""
    cfg = load_config(SMOKE, ["options.view_prior=0.1", "view_teacher.threshold=0.3",
                              "tent.lr=0.2"])
    assert train_key(cfg, "interactron-rand", "x") == "665b4dc218d564d6"
    assert Study.eval_key(types.SimpleNamespace(cfg=cfg), "row") == "5e32fb2c6568f53d"
    assert identity(cfg)["adapt"]["view_threshold"] == 0.3
    assert not set(BASELINE_SECTIONS) & set(identity(Config()))


def test_a_config_file_of_an_older_layout_names_the_migration(tmp_path: Path) -> None:
    path = tmp_path / "old.yaml"
    path.write_text("version: 2\nadapt:\n  tent_lr: 0.2\n")
    with pytest.raises(ConfigError, match=r"written in an older layout .*interactron migrate"):
        load_config(path)
