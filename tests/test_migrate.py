"""The one migration (interactron.migrate): layout-1 configs and checkpoints read as layout 2,
options removed as ties refused unless at the paper's value, and a migrated run unchanged."""

import shutil
from pathlib import Path

import pytest
import torch
import yaml
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from interactron.checkpoint import CheckpointError, read_checkpoint
from interactron.cli import app
from interactron.config import CONFIG_VERSION, Config, ConfigError, build, load_config
from interactron.integrity import read_json, sealed_json, sha256_bytes
from interactron.migrate import REMOVED_AT, migrate, upgrade
from interactron.verify import verify

from .conftest import SMOKE, error_line, files_of

LAYOUT_1 = {  # the sections of a checkpoint written before the options section existed
    "seed": 3,
    "train": {"epochs": 5, "adapted": "decoder_and_heads", "alpha": 0.2, "inner_clip": 0.01,
              "theta_frames": "random", "trajectory_cost": "reach", "second_order": True,
              "phi_frames": "all", "align_loss": 0.0, "align_target": "class_matched",
              "first_order_steps": 0, "lr_alpha": 0.5},
    "adapt": {"at_test": False, "view_prior": 0.1, "learned_alpha": False, "steps": 1},
    "test_time": {"tent_lr": 0.5},
    "supervisor": {"loss_form": "norm", "target_frames": "first", "pose_tokens": False},
}


def test_a_layout_1_config_moves_every_key_to_its_place_and_drops_paper_defaults() -> None:
    data = upgrade(LAYOUT_1, "old.yaml")
    cfg = build(Config, data, "new")
    assert data["version"] == cfg.version == CONFIG_VERSION
    assert (cfg.seed, cfg.train.epochs, cfg.adapt.theta, cfg.adapt.alpha, cfg.adapt.at_test,
            cfg.tent.lr) == (3, 5, "decoder_and_heads", 0.2, False, 0.5)
    o = cfg.options
    assert (o.inner_clip, o.theta_frame, o.trajectory_cost, o.view_prior,
            o.theta_first_order) == (0.01, "random", "reach", 0.1, False)
    assert "test_time" not in data and "supervisor" not in data  # emptied, so gone
    assert upgrade(data, "new.yaml") is data  # the current layout is left as it is
    assert LAYOUT_1["train"]["adapted"] == "decoder_and_heads", "the input is not changed"


@pytest.mark.parametrize("key, value", [("supervisor", {"loss_form": "target"}),
                                        ("adapt", {"learned_alpha": True}),
                                        ("adapt", {"steps": 2}),
                                        ("train", {"align_loss": 1.0}),
                                        ("train", {"second_order": False}),
                                        ("train", {"supervisor_init": "runs/x"})])
def test_an_option_removed_as_a_tie_is_refused_unless_at_the_papers_value(key, value) -> None:
    with pytest.raises(ConfigError, match=f"removed .*commit {REMOVED_AT}"):
        upgrade({key: value}, "old.yaml")


def test_first_order_steps_become_theta_first_order_only_for_the_whole_run() -> None:
    data = {"train": {"first_order_steps": 375}}
    assert build(Config, upgrade(data, "a", total_steps=375), "a").options.theta_first_order
    with pytest.raises(ConfigError, match="warm-up"):
        upgrade(data, "a", total_steps=1000)
    assert not build(Config, upgrade({"train": {"first_order_steps": 0}}, "a"),
                     "a").options.theta_first_order


def test_a_layout_1_checkpoint_is_refused_then_migrated_and_reads_the_same(
        finished_run: Path, tmp_path: Path) -> None:
    """A run as layout 1 wrote it (old keys, no version, the heads its method does not use
    saved too): reading it names the command; after `migrate` it loads, its weights are what
    its method holds, and they equal the run's own."""
    old = tmp_path / "old"
    shutil.copytree(finished_run, old)
    raw = yaml.safe_load((old / "config.yaml").read_text())
    raw.pop("version")
    raw["train"]["alpha"] = raw["adapt"].pop("alpha")
    raw["adapt"]["inner_clip"] = raw["options"].pop("inner_clip")
    text = yaml.safe_dump(raw).encode()
    (old / "config.yaml").write_bytes(text)
    meta = read_json(old / "meta.json", "")
    (old / "meta.json").write_bytes(sealed_json({**meta, "config_sha256": sha256_bytes(text)}))
    meta = (old / "meta.json").read_text()
    weights = load_file(old / "model.safetensors")
    extra = {"supervisor.loss_head.0.weight": torch.zeros(2, 2)}  # a head multi-frame lacks
    save_file({**weights, **extra}, old / "model.safetensors")
    with pytest.raises(CheckpointError, match="interactron migrate"):
        read_checkpoint(old)
    done = migrate(tmp_path)
    assert old / "config.yaml" in done and migrate(tmp_path) == []  # once only
    got, cfg, _ = read_checkpoint(old)
    want, cfg0, _ = read_checkpoint(finished_run)
    assert cfg == cfg0
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)
    assert (old / "meta.json").read_text() != meta  # its digest of config.yaml follows


def test_the_shipped_checkpoints_and_configs_are_of_this_layout() -> None:
    root = Path(__file__).resolve().parents[1]
    for d in sorted((root / "checkpoints").rglob("config.yaml")):
        assert yaml.safe_load(d.read_text())["version"] == CONFIG_VERSION, d
    assert yaml.safe_load((root / "configs" / "cpu.yaml").read_text())["version"] == \
        CONFIG_VERSION


def _layout_1(run: Path, to: Path) -> Path:
    """A copy of ``run`` as layout 1 wrote it (old keys, no version), its meta sealing it."""
    shutil.copytree(run, to)
    raw = yaml.safe_load((to / "config.yaml").read_text())
    raw.pop("version")
    raw["train"]["alpha"] = raw["adapt"].pop("alpha")
    text = yaml.safe_dump(raw).encode()
    (to / "config.yaml").write_bytes(text)
    meta = read_json(to / "meta.json", "")
    (to / "meta.json").write_bytes(sealed_json({**meta, "config_sha256": sha256_bytes(text)}))
    return to


def test_a_cut_config_is_refused_and_never_resealed(finished_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    text = (run / "config.yaml").read_text()
    (run / "config.yaml").write_text(text[:text.index("adapt:")])  # version is cut off too
    before = files_of(run)
    with pytest.raises(CheckpointError, match=r"config.yaml is damaged .*SHA-256"):
        migrate(run)
    assert files_of(run) == before


def test_a_config_that_does_not_validate_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"adapt\.alpha must be >= 0"):
        upgrade({"train": {"alpha": -1.0}}, "old.yaml")
    path = tmp_path / "old.yaml"
    path.write_text("train:\n  alpha: -1.0\n")
    with pytest.raises(ConfigError, match=r"adapt\.alpha"):
        migrate(path)
    assert path.read_text() == "train:\n  alpha: -1.0\n"


def test_a_migrate_killed_between_its_writes_is_finished_by_a_rerun(
        finished_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Killed after config.yaml is written, before meta.json: readers name the rerun (not a
    damaged run), and the rerun completes the run."""
    import interactron.migrate as mig

    old = _layout_1(finished_run, tmp_path / "old")
    write = mig.atomic.write_bytes

    def killed(path: Path, data: bytes) -> None:
        if path.name == "meta.json":
            raise KeyboardInterrupt  # as a kill between the two writes
        write(path, data)

    monkeypatch.setattr(mig.atomic, "write_bytes", killed)
    with pytest.raises(KeyboardInterrupt):
        migrate(old)
    monkeypatch.setattr(mig.atomic, "write_bytes", write)
    with pytest.raises(CheckpointError, match="rerun `interactron migrate") as err:
        read_checkpoint(old)
    assert "damaged" not in str(err.value)
    assert migrate(old) == [old / "config.yaml", old / "meta.json"] and migrate(old) == []
    assert read_checkpoint(old)[1] == read_checkpoint(finished_run)[1]
    assert verify(old).startswith("run ")


def test_a_file_of_this_layout_is_left_as_it_is(tmp_path: Path) -> None:
    """A file without ``version`` whose parent gives it (configs/smoke.yaml) is of this layout."""
    path = tmp_path / "child.yaml"
    text = f"# a comment\nextends: {SMOKE}\nseed: 1\n"
    path.write_text(text)
    assert migrate(path) == [] and path.read_text() == text
    old = tmp_path / "old.yaml"
    old.write_text(f"extends: {SMOKE}\ntrain:\n  alpha: 0.1\n")  # a layout-1 key
    assert migrate(old) == [old]
    assert load_config(old).adapt.alpha == 0.1


def test_links_are_followed_and_the_link_kept(finished_run: Path, tmp_path: Path) -> None:
    target = tmp_path / "target.yaml"
    target.write_text("train:\n  alpha: 0.1\n")
    link = tmp_path / "link.yaml"
    link.symlink_to(target.name)
    assert migrate(link) == [target]
    assert link.is_symlink() and yaml.safe_load(target.read_text())["adapt"]["alpha"] == 0.1
    old = _layout_1(finished_run, tmp_path / "elsewhere" / "old")
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "linked").symlink_to(old)
    assert migrate(tmp_path / "runs") == [old / "config.yaml", old / "meta.json"]
    assert (tmp_path / "runs" / "linked").is_symlink() and read_checkpoint(old)


@pytest.mark.parametrize("text, says", [(b"seed: \xff\n", "not UTF-8"),
                                        (b"seed: [1\n", "not valid YAML")])
def test_a_file_that_is_no_yaml_is_one_line(tmp_path: Path, text: bytes, says: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_bytes(text)
    res = CliRunner().invoke(app, ["migrate", str(path)])
    line = error_line(res.exit_code, res.output, res.output)
    assert str(path) in line and says in line
    assert path.read_bytes() == text


def test_a_layout_2_checkpoint_has_its_baseline_knobs_moved_to_their_sections(
        finished_run: Path, tmp_path: Path) -> None:
    """Layout 2 kept the baselines' knobs in ``adapt`` (adapt.tent_lr, ...): such a run is
    refused with the command, and `migrate` moves each to its section, once."""
    old = tmp_path / "old"
    shutil.copytree(finished_run, old)
    raw = yaml.safe_load((old / "config.yaml").read_text())
    raw["version"] = 2
    raw["adapt"]["tent_lr"] = 0.25
    raw["adapt"]["view_lr"] = raw.pop("view_teacher")["lr"]
    del raw["tent"]
    text = yaml.safe_dump(raw).encode()
    (old / "config.yaml").write_bytes(text)
    meta = read_json(old / "meta.json", "")
    (old / "meta.json").write_bytes(sealed_json({**meta, "config_sha256": sha256_bytes(text)}))
    with pytest.raises(CheckpointError, match="interactron migrate"):
        read_checkpoint(old)
    res = CliRunner().invoke(app, ["migrate", str(tmp_path)])
    assert res.exit_code == 0 and "2 file(s) upgraded" in res.output, res.output  # + meta
    moved = yaml.safe_load((old / "config.yaml").read_text())
    assert "tent_lr" not in moved["adapt"] and "view_lr" not in moved["adapt"]
    cfg = read_checkpoint(old)[1]
    assert cfg.tent.lr == 0.25 and cfg.view_teacher == read_checkpoint(finished_run)[1].view_teacher
    again = CliRunner().invoke(app, ["migrate", str(tmp_path)])
    assert again.exit_code == 0 and "0 file(s) upgraded" in again.output, again.output


def _resealed_meta(run: Path, **change: object) -> None:
    meta = read_json(run / "meta.json", "")
    meta.update(change)
    (run / "meta.json").write_bytes(sealed_json({k: v for k, v in meta.items()
                                                 if v is not None}))


def test_a_run_without_its_detector_digest_is_refused_then_given_it(
        finished_run: Path, smoke_detector: Path, tmp_path: Path) -> None:
    from interactron.checkpoint import detector_of
    from interactron.integrity import sha256
    from interactron.reproduce import run_key

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    want = run_key(finished_run, "multi-frame")
    _resealed_meta(run, detector_sha256=None)  # as runs recorded before the digest
    for read in (lambda: run_key(run, "multi-frame"), lambda: detector_of(run)):
        with pytest.raises(CheckpointError, match=f"lacks detector_sha256.*migrate {run}`"):
            read()
    assert migrate(run) == [run / "meta.json"] and migrate(run) == []
    assert read_json(run / "meta.json", "")["detector_sha256"] == sha256(
        smoke_detector / "model.safetensors")
    assert run_key(run, "multi-frame") == want


def test_a_training_state_without_its_config_is_refused_then_given_it(
        finished_run: Path, tmp_path: Path) -> None:
    import io

    from interactron.checkpoint import read_state
    from interactron.integrity import seal_bytes

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    state = read_state(run / "state.pt")
    state.pop("config")  # as states were written before they held it
    buf = io.BytesIO()
    torch.save(state, buf)
    (run / "state.pt").write_bytes(seal_bytes(buf.getvalue()))
    with pytest.raises(CheckpointError, match=f"holds no config.*migrate {run}`"):
        read_state(run / "state.pt")
    assert migrate(run) == [run / "state.pt"] and migrate(run) == []
    assert read_state(run / "state.pt")["config"] == read_checkpoint(run)[1].to_dict()


def test_files_written_before_seals_are_refused_then_sealed_leaving_the_weights_bytes(
        finished_run: Path, tmp_path: Path) -> None:
    """Unsealed meta.json, test_metrics.json, log lines, state.pt and weights (as written
    before seals): readers name the command; `migrate` seals all but the weights, whose file
    it keeps byte for byte (their SHA-256 goes into the sealed meta.json), and verify then
    finds every file whole."""
    import io
    import json

    from interactron.checkpoint import read_state
    from interactron.integrity import unseal_bytes
    from interactron.runlog import read_log

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    for name in ("meta.json", "test_metrics.json"):
        (run / name).write_text(json.dumps(read_json(run / name, "")))
    lines = [json.dumps(e) for e in read_log(run / "log.jsonl")]
    (run / "log.jsonl").write_text("\n".join(lines) + "\n")
    body = unseal_bytes((run / "state.pt").read_bytes(), "state.pt", "")
    (run / "state.pt").write_bytes(body)
    save_file(load_file(run / "model.safetensors"), run / "model.safetensors")  # no seal
    weights = (run / "model.safetensors").read_bytes()
    for read in (lambda: read_checkpoint(run), lambda: read_state(run / "state.pt"),
                 lambda: read_json(run / "test_metrics.json", ""),
                 lambda: read_log(run / "log.jsonl"), lambda: verify(run)):
        with pytest.raises(Exception, match=f"older layout.*`interactron migrate {run}`"):
            read()
    assert sorted(p.name for p in migrate(run)) == ["log.jsonl", "meta.json", "state.pt",
                                                    "test_metrics.json"]
    assert migrate(run) == []
    assert (run / "model.safetensors").read_bytes() == weights
    line = verify(run)
    assert "model.safetensors, meta.json, config.yaml, state.pt" in line, line
    assert "not verified" not in line
    assert torch.load(io.BytesIO(body), weights_only=False)["step"] == read_state(
        run / "state.pt")["step"]
    (run / "model.safetensors").write_bytes(weights[:-1] + bytes([weights[-1] ^ 1]))
    with pytest.raises(CheckpointError, match=r"differs from the SHA-256 in meta\.json"):
        read_checkpoint(run)


def test_a_checkpoint_that_never_recorded_finishing_is_given_it_from_its_files(
        smoke_detector: Path, tmp_path: Path) -> None:
    """Checkpoints written before ``finished`` and ``total_steps`` were recorded (the CPU
    preset's shipped ones): a reader takes a meta without ``finished`` as no final checkpoint
    and names migrate for the steps; migrate records both as the files say (an exported copy,
    without a training state, is final)."""
    from interactron.checkpoint import is_finished, require_finished

    copy = tmp_path / "copy"
    shutil.copytree(smoke_detector, copy)
    (copy / "state.pt").unlink(missing_ok=True)
    _resealed_meta(copy, finished=None, total_steps=None)
    assert not is_finished(copy)
    with pytest.raises(CheckpointError, match=f"lacks total_steps.*migrate {copy}`"):
        require_finished(copy)
    assert migrate(copy) == [copy / "meta.json"] and migrate(copy) == []
    meta = read_json(copy / "meta.json", "")
    assert meta["finished"] is True
    assert meta["total_steps"] == read_checkpoint(copy)[1].pretrain.iterations
    require_finished(copy)


def test_a_store_without_its_coco_checksums_is_refused_then_given_them(
        smoke_store: Path, tmp_path: Path) -> None:
    from interactron.data.store import Store, StoreError

    store = tmp_path / "store"
    shutil.copytree(smoke_store, store)
    manifest = read_json(store / "manifest.json", "")
    listed = manifest.pop("coco_checksums")
    (store / "manifest.json").write_bytes(sealed_json(manifest))
    with pytest.raises(StoreError, match=f"no checksums of its COCO files.*migrate {store}`"):
        Store(store)
    assert migrate(store) == [store / "manifest.json"] and migrate(store) == []
    assert read_json(store / "manifest.json", "")["coco_checksums"] == listed
    assert Store(store).manifest["coco_checksums"] == listed


def test_a_feature_cache_without_file_checksums_is_stale_and_refused(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """A cache made before it listed its files' checksums is built again, never read."""
    from interactron.checkpoint import load_detector
    from interactron.data.features import FeatureCache, build_cache, cache_is_fresh
    from interactron.data.store import Store, StoreError

    det = tmp_path / "det"
    shutil.copytree(smoke_detector, det)
    model = load_detector(det)[0]
    cache = build_cache(model, det, Store(smoke_store), "test", progress=False)
    meta = dict(cache.meta)
    identity = meta["identity"]
    meta.pop("files")
    (cache.dir / "meta.json").write_bytes(sealed_json(meta))
    assert not cache_is_fresh(cache.dir, identity)
    with pytest.raises(StoreError, match="no checksums of its files"):
        FeatureCache(cache.dir)
    rebuilt = build_cache(model, det, Store(smoke_store), "test", progress=False)
    assert "files" in rebuilt.meta
