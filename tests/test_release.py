"""`interactron import-release`: a tiny synthetic release in the authors' exact layout becomes
a store that caches, trains the smoke methods and evaluates."""

from __future__ import annotations

import json
import math
import shutil
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image, ImageDraw
from typer.testing import CliRunner

from interactron.cli import app
from interactron.config import load_config
from interactron.data.release import RELEASE_VOCABULARY
from interactron.data.store import Store, decode_image

from .conftest import SMOKE, error_line, files_of

runner = CliRunner()

ACTIONS = ["MoveAhead", "MoveBack", "RotateLeft", "RotateRight"]
STEPS, ANGLE, GRID, BOUND, SIZE = 2, 30, 0.25, 0.3, 300  # a room of +-0.3 m: moves get blocked
# (object id, category_id): ids into the 1,235-name vocabulary, as the release's are
OBJECTS = [("Mug|+01.00|+00.90|-00.45", 3), ("Apple|+00.20|+01.00|+00.10", 11),
           ("Sofa|-01.50|+00.00|+02.00", 1040), ("Bed|+02.10|+00.00|-01.20", 76),
           ("Television|+00.00|+01.20|+02.50", 1230)]
SCENES = {"train": ["FloorPlan1_00000", "FloorPlan1_00001", "FloorPlan201_00000"],
          "test": ["FloorPlan26_00000", "FloorPlan227_00000"]}


def name_of(state: dict[str, Any]) -> str:
    """A state's name as the release spells it."""
    p, r = state["pos"], state["rot"]
    return f"pos=[{p['x']:.2f},{p['y']:.2f},{p['z']:.2f}]_rot=[{int(r['y'])}deg]"


def moved(state: dict[str, Any], action: str) -> dict[str, Any]:
    """THOR's pose after ``action`` (rot.y clockwise from +z); a move out of the room is
    blocked and leaves the agent where it was."""
    x, z, yaw = state["pos"]["x"], state["pos"]["z"], state["rot"]["y"]
    if action in ("RotateLeft", "RotateRight"):
        yaw = (yaw + (ANGLE if action == "RotateRight" else -ANGLE)) % 360
    else:
        sign = 1 if action == "MoveAhead" else -1
        nx = round(x + sign * GRID * math.sin(math.radians(yaw)), 4)
        nz = round(z + sign * GRID * math.cos(math.radians(yaw)), 4)
        if max(abs(nx), abs(nz)) <= BOUND:
            x, z = nx, nz
    return {"pos": {"x": x, "y": 0.9, "z": z}, "rot": {"x": 0.0, "y": yaw, "z": 0.0}}


def detections(name: str) -> dict[str, Any]:
    """A few objects a state sees (a function of its name), x, y, w, h in a 300 px frame."""
    out = {}
    for k, (oid, cat) in enumerate(OBJECTS):
        h = zlib.crc32(f"{name}/{k}".encode())
        if h % 5 == 0 and k > 1:  # the first two are always seen: every root has >= 2
            continue
        x, y = h % 200, (h >> 8) % 200
        out[oid] = {"category_id": cat, "bbox": [x, y, 30 + h % 70, 30 + (h >> 16) % 70]}
    return out


def make_task(scene_name: str, start: dict[str, Any]) -> dict[str, Any]:
    """A task as the authors' collection stores it: every state within STEPS actions."""
    root = name_of(start)
    table = {root: {**start, "hor": 0, "stand": True}}
    frontier = [root]
    for _ in range(STEPS):
        reached = []
        for name in frontier:
            steps = {}
            for action in ACTIONS:
                nxt = moved(table[name], action)
                key = name_of(nxt)
                if key not in table:
                    table[key] = {**nxt, "hor": 0, "stand": True}
                    reached.append(key)
                steps[action] = key
            table[name]["actions"] = steps
        frontier = reached
    for name, state in table.items():
        state.setdefault("actions", {})
        state["detections"] = detections(name)
    return {"scene_name": scene_name, "state_table": table, "root": root}


def draw(state: dict[str, Any], path: Path) -> None:
    """A frame: a pose-tinted background with a block per object."""
    h = zlib.crc32(name_of(state).encode())
    im = Image.new("RGB", (SIZE, SIZE), (h % 256, (h >> 8) % 256, 90))
    pen = ImageDraw.Draw(im)
    for det in state["detections"].values():
        x, y, w, hh = det["bbox"]
        c = det["category_id"]
        pen.rectangle([x, y, x + w - 1, y + hh - 1], fill=(c % 256, (7 * c) % 256, 200))
    path.parent.mkdir(parents=True, exist_ok=True)
    im.save(path, quality=90)


def make_release(root: Path) -> Path:
    """A release in the authors' layout: annotations/, train/ and test/ images."""
    for split, scenes in SCENES.items():
        data = []
        for i, scene in enumerate(scenes):
            start = {"pos": {"x": 0.0, "y": 0.9, "z": 0.25 * (i % 2)},
                     "rot": {"x": 0.0, "y": 90.0 * i, "z": 0.0}}
            data.append(make_task(scene, start))
            for name, state in data[-1]["state_table"].items():
                draw(state, root / split / scene / f"{name}.jpg")
        ann = {"data": data, "metadata": {"actions": ACTIONS, "max_steps": STEPS,
                                          "rotation_angle": ANGLE, "scenes": scenes}}
        (root / "annotations").mkdir(parents=True, exist_ok=True)
        (root / "annotations" / f"interactron_v1_{split}.json").write_text(json.dumps(ann))
    return root


@pytest.fixture(scope="module")
def release(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_release(tmp_path_factory.mktemp("release") / "interactron")


@pytest.fixture(scope="module")
def imported(release: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The release imported with the smoke preset (64 px frames: resized), by the command."""
    out = tmp_path_factory.mktemp("stores") / "release"
    result = runner.invoke(app, ["import-release", str(release), "--out", str(out), "-c",
                                 str(SMOKE)])
    assert result.exit_code == 0, result.output
    assert "3 train / 2 test tasks" in result.output and "resized from 300x300 to 64" in (
        result.output)
    return out


def reachable(task: dict[str, Any], depth: int) -> list[str]:
    """The release's states within ``depth`` actions of the root, breadth first."""
    seen, frontier = [task["root"]], [task["root"]]
    for _ in range(depth):
        frontier = [n for s in frontier for n in task["state_table"][s]["actions"].values()]
        frontier = [n for n in dict.fromkeys(frontier) if n not in seen]
        seen += frontier
    return seen


def test_import_maps_trees_truth_and_categories(release: Path, imported: Path) -> None:
    cfg = load_config(imported / "config.yaml")
    st = Store(imported, expect=cfg.to_dict())
    assert cfg.sim.backend == "thor" and cfg.collect.depth == STEPS
    assert cfg.sim.rotate_step_deg == ANGLE and cfg.sim.camera_pitch_deg == 0.0
    assert st.num_tasks("train") == 3 and st.num_tasks("test") == 2
    assert len(st.categories) == RELEASE_VOCABULARY and st.categories[3] == "category_0003"
    assert st.manifest["release"]["evaluated_categories"] == sorted(c for _, c in OBJECTS)
    assert st.counts["pretrain_frames"] == 3  # each training task's start frame
    scale = 64 / SIZE
    blocked = 0
    for split, scenes in SCENES.items():
        ann = json.loads((release / "annotations" /
                          f"interactron_v1_{split}.json").read_text())
        for i, task in enumerate(ann["data"]):
            rec = st.task(split, i)
            names = [n.decode() for n in rec.file.array("state_names")]
            assert names == reachable(task, STEPS) and rec.attrs["scene_name"] == scenes[i]
            assert rec.attrs["scene"] == int(scenes[i][9:].split("_")[0])
            for s, name in enumerate(names[: 1 + 4]):  # the root and its children
                for a, action in enumerate(ACTIONS):
                    nxt = task["state_table"][name]["actions"].get(action)
                    if nxt is None:
                        assert rec.transitions[s, a] == -1
                        continue
                    assert names[rec.transitions[s, a]] == nxt
                    assert rec.success[s, a] == (nxt != name)
                    blocked += nxt == name
            assert rec.depth.max() == STEPS and (rec.transitions[rec.depth == STEPS] == -1).all()
            for s in (0, len(names) - 1):
                fr, dets = rec.frame(s), task["state_table"][names[s]]["detections"]
                assert fr.rgb.shape == (64, 64, 3)
                order = sorted(dets)
                assert fr.categories.tolist() == [dets[o]["category_id"] for o in order]
                want = [[x, y, x + w, y + h] for x, y, w, h in (dets[o]["bbox"] for o in order)]
                np.testing.assert_allclose(fr.boxes, np.array(want) * scale, rtol=1e-6)
    assert blocked > 0  # the room's walls block some moves
    coco = json.loads(st.coco_path("test_frame0").read_text())
    assert [c["id"] for c in coco["categories"]] == [c + 1 for c in sorted(c for _, c in OBJECTS)]
    assert len(coco["images"]) == 2
    result = runner.invoke(app, ["verify", str(imported)])
    assert result.exit_code == 0 and "files match its manifest" in result.output


def test_importing_twice_gives_the_same_bytes(release: Path, imported: Path,
                                              tmp_path: Path) -> None:
    """A second import into the same --out (its config names it) writes the same bytes."""
    from interactron.data.release import import_release

    out = tmp_path / "again" / imported.name
    import_release(release, out, load_config(SMOKE, [f"store={out}"]), progress=False)
    first = files_of(out)
    shutil.rmtree(out)
    import_release(release, out, load_config(SMOKE), progress=False)
    assert files_of(out) == first
    mine = {k: v for k, v in files_of(imported).items() if k != "config.yaml"}
    theirs = {k: v for k, v in first.items() if k != "config.yaml"}
    assert mine.keys() == theirs.keys() and all(  # elsewhere only the config (and manifest)
        mine[k] == theirs[k] for k in mine if k != "manifest.json")
    assert not list(out.parent.glob(".*"))


def test_same_size_keeps_boxes_and_pixels(release: Path, tmp_path: Path) -> None:
    """At the release's 300 px and lossless PNG nothing is resized: pixels and boxes are the
    release's own."""
    from interactron.data.release import import_release

    cfg = load_config(SMOKE, ["sim.image_size=300", "collect.image_format=png"])
    vocab = tmp_path / "names.json"
    vocab.write_text(json.dumps([f"thing{i}" for i in range(RELEASE_VOCABULARY)]))
    manifest = import_release(release, tmp_path / "s", cfg, vocab, "none", progress=False)
    assert not manifest["release"]["resized"] and manifest["counts"]["pretrain_frames"] == 0
    st = Store(tmp_path / "s")
    assert st.categories[1040] == "thing1040"
    rec = st.task("test", 1)
    name = rec.file.array("state_names")[0].decode()
    with Image.open(release / "test" / SCENES["test"][1] / f"{name}.jpg") as im:
        assert np.array_equal(rec.frame(0).rgb, np.asarray(im.convert("RGB")))
    ann = json.loads((release / "annotations" / "interactron_v1_test.json").read_text())
    dets = ann["data"][1]["state_table"][name]["detections"]
    x, y, w, h = dets[sorted(dets)[0]]["bbox"]
    assert rec.frame(0).boxes[0].tolist() == [x, y, x + w, y + h]
    assert decode_image(rec.file.array("images")[0]).shape == (SIZE, SIZE, 3)


def test_every_state_can_pretrain(release: Path, tmp_path: Path) -> None:
    """--pretrain-frames states: every state of the training trees, in shards of one scene."""
    from interactron.data.datasets import PretrainFrames
    from interactron.data.release import import_release

    cfg = load_config(SMOKE)
    manifest = import_release(release, tmp_path / "s", cfg, pretrain="states", progress=False)
    c = manifest["counts"]
    assert c["pretrain_frames"] == c["train_frames"] == sum(manifest["pretrain_shards"])
    assert max(manifest["pretrain_shards"]) <= cfg.collect.pretrain_shard_frames
    frames = PretrainFrames(Store(tmp_path / "s"))
    image, target = frames[len(frames) - 1]
    assert image.shape == (64, 64, 3) and len(target["labels"]) >= 2


def _break(release: Path, how: str) -> str:
    """Damage a copy of the release one way; returns the text its error must hold."""
    path = release / "annotations" / "interactron_v1_train.json"
    ann = json.loads(path.read_text())
    task = ann["data"][1]
    table = task["state_table"]
    root = table[task["root"]]
    if how == "missing image":
        (release / "train" / task["scene_name"] / f"{task['root']}.jpg").unlink()
        return "lacks its image"
    if how == "dangling action":
        root["actions"]["MoveBack"] = "pos=[9.00,0.90,9.00]_rot=[0deg]"
        text = "which is not in its state_table; add that state or drop the task"
    elif how == "box outside":
        first = sorted(root["detections"])[0]
        root["detections"][first]["bbox"] = [280, 10, 40, 20]
        text = "lies outside the 300x300 image"
    elif how == "unknown category":
        root["detections"][sorted(root["detections"])[0]]["category_id"] = RELEASE_VOCABULARY
        text = "is not in the 1235-name vocabulary; pass --vocabulary"
    elif how == "no root":
        del task["root"]
        text = "has no root"
    else:  # a state above full depth without all four actions
        del root["actions"]["RotateLeft"]
        text = "has no action RotateLeft"
    path.write_text(json.dumps(ann))
    return text


@pytest.mark.parametrize("how", ["missing image", "dangling action", "box outside",
                                 "unknown category", "no root", "missing action"])
def test_bad_release_gives_one_line_naming_the_fix(release: Path, tmp_path: Path,
                                                   how: str) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(release, bad)
    text = _break(bad, how)
    out = tmp_path / "store"
    result = runner.invoke(app, ["import-release", str(bad), "--out", str(out), "-c",
                                 str(SMOKE)])
    line = error_line(result.exit_code, result.output)
    assert text in line and "task 1 (FloorPlan1_00001)" in line, line
    assert not out.exists() and not list(tmp_path.glob(".*"))  # nothing half-written


def test_bad_layout_and_out_are_refused(release: Path, tmp_path: Path) -> None:
    cases = [
        ([str(tmp_path / "nothing"), "--out", str(tmp_path / "s")],
         "lacks annotations/interactron_v1_train.json; point import-release at the folder"),
        ([str(release), "--out", str(release / "store")], "own input (DIR"),
        ([str(release), "--out", str(tmp_path / "s"), "--pretrain-frames", "all"],
         "choose one of roots, states, none"),
        ([str(release), "--out", str(tmp_path / "s"), "--vocabulary", str(SMOKE)],
         "is not JSON; give a JSON list of distinct names"),
    ]
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    cases.append(([str(release), "--out", str(tmp_path / "full")], "is not an empty folder"))
    for args, text in cases:
        result = runner.invoke(app, ["import-release", *args, "-c", str(SMOKE)])
        assert text in error_line(result.exit_code, result.output), (args, result.output)
    assert not (tmp_path / "s").exists()


def test_imported_store_caches_trains_and_evaluates(imported: Path, tmp_path: Path) -> None:
    """The smoke pipeline on the imported store, with its own config: a detector pretrained
    on its start frames, the feature caches, the three trained methods, evaluation and the
    report."""
    from interactron.evaluation import evaluate_checkpoint

    from .conftest import train_overrides

    config = str(imported / "config.yaml")
    detector, runs = tmp_path / "detector", tmp_path / "runs"
    sets = [a for kv in train_overrides(imported, detector, runs) for a in ("--set", kv)]
    result = runner.invoke(app, ["pretrain", "-c", config, "--out", str(detector), *sets,
                                 "--set", "pretrain.batch_size=3"])  # its 3 start frames
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["cache", "-c", config, *sets])
    assert result.exit_code == 0, result.output
    assert "train: 3 tasks" in result.output and "test: 2 tasks" in result.output
    for method in ("multi-frame", "interactron-rand", "interactron"):
        result = runner.invoke(app, ["train", "--method", method, "-c", config, *sets])
        assert result.exit_code == 0, (method, result.output)
        assert "AP50" in result.output
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["evaluate", "--checkpoint", str(runs / "interactron" / "seed0"),
                                 "--out", str(out)])
    assert result.exit_code == 0, result.output
    metrics = json.loads(out.read_text())
    assert 0.0 <= metrics["AP50"] <= 1.0
    assert sorted(metrics["per_class"]) == sorted(f"category_{c:04d}" for _, c in OBJECTS)
    direct = evaluate_checkpoint(runs / "multi-frame" / "seed0")
    assert set(direct) >= {"AP", "AP50", "AP75", "APs", "APm", "APl"}
    result = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path / "r"),
                                 "--detector", str(detector)])
    assert result.exit_code == 0, result.output
    assert all(f"| {m} | 1 |" in result.output for m in ("single-frame", "interactron"))
