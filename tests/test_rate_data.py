"""Frame-rate augmentation (data.resample_scene, research/time_base/rate_data.py): a scene seen
at steps of 10 / 6 of its own, as the sgan split's biwi_eth is, and the data root the shipped
recipe trains and selects on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sattn.model.data import (
    FOLDS,
    DataRoot,
    Scene,
    load_scene,
    resample_scene,
    scene_text,
    split_windows,
)

from tests.script_loader import load_script

ROOT = Path(__file__).resolve().parent.parent


def _script():  # type: ignore[no-untyped-def]
    return load_script("research/time_base/rate_data.py")


def _scene() -> Scene:
    """Pedestrian 1 walks 0.3 m per step along x for 10 steps; 2 is seen at steps 0-3 only;
    3 is seen at step 9 alone, 4 at step 5 alone (a step the new ones fall on)."""
    pos = np.full((10, 4, 2), np.nan)
    pos[:, 0] = np.stack([0.3 * np.arange(10), np.full(10, 2.0)], axis=-1)
    pos[:4, 1] = [[5.0, 5.0], [5.0, 6.0], [5.0, 7.0], [5.0, 8.0]]
    pos[9, 2] = [1.0, 1.0]
    pos[5, 3] = [3.0, 4.0]
    return Scene("toy", 10.0 * np.arange(10), np.array([1.0, 2.0, 3.0, 4.0]), pos)


def test_resampling_interpolates_at_the_new_steps_and_scales_the_speed() -> None:
    out = resample_scene(_scene(), 10 / 6)
    t = np.arange(0, 9 + 1e-9, 10 / 6)  # 0, 1.67, 3.33, 5, 6.67, 8.33
    assert list(out.frames) == [10.0 * k for k in range(len(t))]
    walker = out.positions[:, list(out.ped_ids).index(1.0)]
    np.testing.assert_allclose(walker[:, 0], 0.3 * t, atol=1e-12)
    np.testing.assert_allclose(np.diff(walker[:, 0]), 0.5, atol=1e-12)  # 0.3 m x 10 / 6
    # seen at steps 0-3: placed at 0 and 1.67 (both neighbours seen), not at 3.33 (step 4 absent)
    short = out.present[:, list(out.ped_ids).index(2.0)]
    assert list(short) == [True, True] + [False] * (len(t) - 2)
    np.testing.assert_allclose(out.positions[1, 1], [5.0, 6.0 + 2 / 3], atol=1e-12)
    assert 3.0 not in out.ped_ids  # its one step is never between two steps it is seen at
    lone = out.present[:, list(out.ped_ids).index(4.0)]  # t = 5 is a new step: kept there
    assert list(np.flatnonzero(lone)) == [3]
    np.testing.assert_array_equal(out.positions[3, list(out.ped_ids).index(4.0)], [3.0, 4.0])
    same = resample_scene(_scene(), 1.0)  # every original step, as it was
    assert list(same.frames) == list(_scene().frames) and list(same.ped_ids) == [1, 2, 3, 4]
    np.testing.assert_array_equal(same.positions, _scene().positions)  # NaN alike
    with pytest.raises(ValueError, match="positive"):
        resample_scene(_scene(), 0.0)


def test_scene_text_reads_back_as_the_same_scene(tmp_path: Path) -> None:
    out = resample_scene(_scene(), 10 / 6)
    path = tmp_path / "toy_r.txt"
    path.write_text(scene_text(out))
    back = load_scene(path)
    assert list(back.frames) == list(out.frames) and list(back.ped_ids) == list(out.ped_ids)
    np.testing.assert_allclose(back.positions, out.positions, atol=5e-5)  # 0.1 mm, NaN alike


def test_the_root_adds_resampled_copies_and_never_touches_test(tmp_path: Path) -> None:
    rd = _script()
    both, only = tmp_path / "both", tmp_path / "only"
    rd.build(both, splits=("train", "val"))
    rd.build(only, splits=("val",), only=True)
    src = DataRoot.open()

    def again(rels: list[str]) -> set[str]:  # biwi_eth's files are at that time base already
        return {f"{Path(r).stem}_r1p667.txt" for r in rels
                if not Path(r).name.startswith("biwi_eth")}

    for fold in FOLDS:
        train, val = src.files(fold, "train"), src.files(fold, "val")
        assert {p.name for p in (both / fold / "train").iterdir()} == (
            {Path(r).name for r in train} | again(train))
        assert {p.name for p in (only / fold / "val").iterdir()} == again(val) | {
            Path(r).name for r in val if Path(r).name.startswith("biwi_eth")}
        for root in (both, only):  # test copied as it is
            assert {p.name: p.read_bytes() for p in (root / fold / "test").iterdir()} == {
                Path(r).name: src.read_bytes(r) for r in src.files(fold, "test")}
    assert "biwi_eth_val.txt" in {p.name for p in (only / "hotel" / "val").iterdir()}
    with pytest.raises(ValueError, match="test"):
        rd.build(tmp_path / "t", splits=("test",))
    with pytest.raises(ValueError, match="source"):  # never written over the data it reads
        rd.build(both / "eth", root=str(both), splits=("val",))
    assert (both / "eth" / "train").is_dir()
    # the resampled val: fewer windows, since a track needs 33 of its steps, not 20
    plain, fast = split_windows("eth", "val"), split_windows("eth", "val", root=only)
    assert 0 < len(fast) < len(plain)
