"""research/nested_val/nested_data.py: each nested fold trains on its fold's train split less one
scene and is scored on that scene whole; every scene is held out once; no test file is copied."""

from __future__ import annotations

from pathlib import Path

from sattn.model.data import FOLDS, DataRoot, split_windows

from tests.script_loader import load_script

ROOT = Path(__file__).resolve().parent.parent


def _script():  # type: ignore[no-untyped-def]
    return load_script("research/nested_val/nested_data.py")


def test_each_nested_fold_holds_one_more_scene_out_and_scores_on_it(tmp_path):
    nd = _script()
    layout = nd.build(tmp_path)
    src = DataRoot.open()
    assert sorted(nd.HELD_OUT.values()) == sorted(set(nd.HELD_OUT.values()))  # each once
    for fold in FOLDS:
        train, val = layout[fold]
        scene = nd.HELD_OUT[fold]
        assert val and all(n.startswith(scene) for n in val)
        assert not any(n.startswith(scene) for n in train)
        ours = {Path(r).name for r in src.files(fold, "train")}
        assert set(train) == {n for n in ours if not n.startswith(scene)}
        assert {p.name for p in (tmp_path / fold / "val").iterdir()} == set(val)
        assert not (tmp_path / fold / "test").exists()
        test_names = {Path(r).name.removesuffix(".txt") for r in src.files(fold, "test")}
        assert not any(n.startswith(tuple(test_names)) for n in train + val)
    # scored on the held-out scene whole: more of its windows than the fold's own val has
    nested = split_windows("hotel", "val", root=tmp_path)
    own = [w for w in split_windows("hotel", "val") if w.scene.startswith("biwi_eth")]
    assert {w.scene for w in nested} == {"biwi_eth_train", "biwi_eth_val"}
    assert len(nested) > len(own) > 0
