"""The loader and both protocols on the real ETH/UCY files, packaged or in the standard layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sattn.model.data import (
    FOLDS,
    DataRoot,
    Scene,
    collate,
    data_dir,
    load_scene,
    load_split,
    make_windows,
    packaged_dir,
    regrid_scene,
    scene_text,
    split_windows,
)
from sattn.model.download import expected_files

ROOT = Path(__file__).resolve().parents[1]

SGAN_TEST_PEDS = {"eth": 181, "hotel": 1053, "univ": 24334, "zara1": 2253, "zara2": 5833}


@pytest.mark.parametrize("fold", FOLDS)
def test_sgan_test_split_pedestrian_counts(fold: str) -> None:
    windows = split_windows(fold, "test", "sgan")
    assert sum(int(w.scored.sum()) for w in windows) == SGAN_TEST_PEDS[fold]
    assert all(w.present.all() and w.positions.shape[1] >= 2 for w in windows)


def test_loader_parses_integer_and_float_frame_ids() -> None:
    root = data_dir()
    eth = load_scene("eth/test/biwi_eth.txt", root)  # integer frame ids
    train = load_scene("hotel/train/biwi_eth_train.txt", root)  # float frame ids
    assert eth.positions.shape == (876, 360, 2)
    assert int(eth.present.sum()) == 5492
    assert (np.diff(eth.frames) % 10 == 0).all()  # steps of 0.4 s; empty frames are skipped
    assert train.frames[0] == 780.0


def test_paper_protocol_scores_partially_observed_pedestrians() -> None:
    scene = load_scene("zara1/test/crowds_zara01.txt", data_dir())
    paper = make_windows(scene, "paper")
    sgan = make_windows(scene, "sgan")
    assert sum(w.scored.sum() for w in paper) > sum(w.scored.sum() for w in sgan)
    short = 0
    for w in paper:
        obs, fut = w.present[:8], w.present[8:]
        # scored: seen at least once before and once after the present
        np.testing.assert_array_equal(w.scored, obs.any(0) & fut.any(0))
        short += int((w.scored & ~obs.all(0)).sum())
        assert (w.positions[~w.present] == 0).all()
    assert short > 0  # pedestrians observed fewer than 8 steps are scored


def test_collate_pads_with_absent_agents() -> None:
    ws = split_windows("eth", "test", "sgan")[:5]
    b = collate(ws)
    n = max(w.positions.shape[1] for w in ws)
    assert b.positions.shape == (5, 20, n, 2)
    for i, w in enumerate(ws):
        k = w.positions.shape[1]
        assert b.present[i, :, :k].all() and not b.present[i, :, k:].any()


def test_missing_data_dir_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    with pytest.raises(FileNotFoundError, match="SATTN_DATA"):
        data_dir(tmp_path / "nowhere")
    monkeypatch.setenv("SATTN_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match=r"not found at .*nowhere \(\$SATTN_DATA\)"):
        load_split("eth", "test")
    with pytest.raises(ValueError, match="unknown fold"):
        split_windows("mars", "test")


def test_sattn_data_pointing_to_an_empty_folder_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("SATTN_DATA", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"no .txt files in eth/test .*\(\$SATTN_DATA\)"):
        load_split("eth", "test")


def test_sattn_data_environment_variable_is_used(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "eth" / "test").mkdir(parents=True)
    monkeypatch.setenv("SATTN_DATA", str(tmp_path))
    assert data_dir() == tmp_path
    with pytest.raises(FileNotFoundError, match="no .txt files"):
        split_windows("eth", "test")


def test_fold_all_is_every_scene_once() -> None:
    train = load_split("all", "train")
    names = [s.name for s in train]
    assert names == sorted(set(names))
    assert len(names) == 8  # eth, hotel, zara01-03, students001/003, uni_examples
    assert {s.name for s in load_split("eth", "train")} < set(names)


def test_the_default_is_the_compact_copy_in_the_package() -> None:
    root = DataRoot.open()
    assert root.path == packaged_dir() == data_dir()
    assert root.path.is_relative_to(ROOT)  # in the checkout, not beside it
    assert root.manifest is not None and sorted(root.manifest) == sorted(expected_files())
    assert str(root).startswith("compact copy at ") and str(root).endswith("(the packaged copy)")


def _assert_same_scenes(a: list[Scene], b: list[Scene]) -> None:
    assert [s.name for s in a] == [s.name for s in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.frames, y.frames)
        np.testing.assert_array_equal(x.ped_ids, y.ped_ids)
        np.testing.assert_array_equal(x.positions, y.positions)  # NaN where absent, in both


def test_compact_and_standard_layouts_give_identical_scenes(standard_copy: Path) -> None:
    # (the standard copy's files match the source's SHA-256 sums: test_download checks that)
    compact = DataRoot.open(packaged_dir())
    other = DataRoot.open(standard_copy)
    assert compact.manifest is not None and other.manifest is None
    for fold in FOLDS:
        for split in ("train", "val", "test"):
            assert compact.files(fold, split) == other.files(fold, split)
            _assert_same_scenes(load_split(fold, split, compact), load_split(fold, split, other))
    raw = sorted(r for r in expected_files() if r.startswith("raw/"))
    assert len(raw) == 8
    _assert_same_scenes([load_scene(r, compact) for r in raw], [load_scene(r, other) for r in raw])


def test_a_scene_file_on_disk_loads_as_the_same_path_in_a_root(standard_copy: Path) -> None:
    rel = "univ/test/students003.txt"
    _assert_same_scenes([load_scene(standard_copy / rel)], [load_scene(rel, data_dir())])


def test_scene_files_of_other_crowds_load_with_spaces_commas_or_a_header(tmp_path: Path) -> None:
    hotel = load_scene("hotel/test/biwi_hotel.txt", data_dir())
    text = scene_text(hotel)
    for name, variant in (("spaces.txt", text.replace("\t", "  ")),
                          ("commas.csv", "frame,ped,x,y\n" + text.replace("\t", ","))):
        (tmp_path / name).write_text(variant)
        again = load_scene(tmp_path / name)
        np.testing.assert_array_equal(again.frames, hotel.frames)
        np.testing.assert_allclose(again.positions, hotel.positions, atol=1e-4)
    (tmp_path / "bad.txt").write_text("0 1 2.0\n")
    with pytest.raises(ValueError, match="4 columns"):
        load_scene(tmp_path / "bad.txt")
    (tmp_path / "nan.txt").write_text("0 1 nan 2\n")
    with pytest.raises(ValueError, match="finite"):
        load_scene(tmp_path / "nan.txt")


def test_a_25_fps_file_regridded_by_time_gives_back_the_04_s_steps() -> None:
    """Hotel's 0.4 s annotations, interpolated to every frame id (0.04 s, a 25 fps video),
    come back on the model's grid by their time; taken frame by frame they would be 0.04 s
    steps read as 0.4 s ones. Empty frames between annotations stay empty steps."""
    hotel = load_scene("hotel/test/biwi_hotel.txt", data_dir())
    start = next(i for i in range(len(hotel.frames))  # 120 frames with no gap between
                 if (np.diff(hotel.frames[i:i + 120]) == 10).all())
    sub = Scene(hotel.name, hotel.frames[start:start + 120], hotel.ped_ids,
                hotel.positions[start:start + 120])
    fine_frames = np.arange(sub.frames[0], sub.frames[-1] + 1)
    fine = np.full((len(fine_frames), len(sub.ped_ids), 2), np.nan)
    for k in range(len(sub.frames) - 1):
        a, b = sub.positions[k], sub.positions[k + 1]
        fine[10 * k] = a
        for j in range(1, 10):  # linear between two annotations, where both are there
            fine[10 * k + j] = a + (b - a) * j / 10
    fine[-1] = sub.positions[-1]
    seen = ~np.isnan(fine[..., 0]).all(axis=0)
    grid = regrid_scene(Scene("fine", fine_frames, sub.ped_ids[seen], fine[:, seen]), 0.04)
    keep = ~np.isnan(sub.positions[..., 0]).all(axis=0)
    assert len(grid.frames) == len(sub.frames)
    want = sub.positions[:, keep]
    present = ~np.isnan(want[..., 0])
    np.testing.assert_allclose(grid.positions[present], want[present], atol=1e-9)
    bridged = grid.present & ~present  # a step missed between two annotations 0.8 s apart
    assert bridged.sum() < 0.01 * present.sum()
    gap = regrid_scene(Scene("gap", np.array([0.0, 10.0, 50.0]), np.array([1.0]),
                             np.array([[[0.0, 0.0]], [[0.4, 0.0]], [[2.0, 0.0]]])), 0.04)
    assert len(gap.frames) == 6 and int(gap.present.sum()) == 3  # 0, 0.4 and 2.0 s


def test_files_from_other_tools_load_or_are_refused_naming_the_row(
        tmp_path: Path, recwarn: pytest.WarningsRecorder) -> None:
    """A spreadsheet's CSV (a byte-order mark, no header) keeps its first row; a (frame, ped)
    given twice, ids past float64's integers and an empty file are refused, and say where."""
    rows = "".join(f"{10 * k},1,{0.5 * k},0\n" for k in range(5))
    (tmp_path / "excel.csv").write_text("\ufeff" + rows, encoding="utf-8")
    assert load_scene(tmp_path / "excel.csv").present.sum() == 5
    (tmp_path / "twice.txt").write_text(rows + "20,1,9,9\n")
    with pytest.raises(ValueError, match="frame 20 has pedestrian 1 more than once"):
        load_scene(tmp_path / "twice.txt")
    (tmp_path / "ids.txt").write_text(f"0 {2**60} 1 1\n0 {2**60 + 1} 2 2\n")
    with pytest.raises(ValueError, match="2\\^53"):
        load_scene(tmp_path / "ids.txt")
    (tmp_path / "nan.txt").write_text(rows + "50,1,nan,2\n")
    with pytest.raises(ValueError, match="data row 6"):
        load_scene(tmp_path / "nan.txt")
    for text in ("", "frame ped x y\n\n"):
        (tmp_path / "empty.txt").write_text(text)
        with pytest.raises(ValueError, match="no rows"):
            load_scene(tmp_path / "empty.txt")
    assert not [w for w in recwarn if "loadtxt" in str(w.message)]


def test_the_paper_protocol_scores_only_pedestrians_seen_at_the_present() -> None:
    """One who leaves and comes back has no present position to predict from: not scored (the
    evaluation asserted every scored pedestrian had one)."""
    frames = 10.0 * np.arange(20)
    pos = np.stack([np.stack([0.4 * np.arange(20), np.zeros(20)], -1),
                    np.stack([0.4 * np.arange(20), np.ones(20)], -1)], 1)
    pos[5:9, 1] = np.nan  # the second is away from step 5 to step 8 (the present is step 7)
    (w,) = make_windows(Scene("gap", frames, np.array([1.0, 2.0]), pos), "paper")
    assert w.scored.tolist() == [True, False]


def test_a_header_in_another_order_is_read_by_its_names(tmp_path: Path) -> None:
    hotel = load_scene("hotel/test/biwi_hotel.txt", data_dir())
    swapped = "".join(f"{p}, {f}, {y}, {x}\n" for f, p, x, y in
                      (line.split("\t") for line in scene_text(hotel).splitlines()))
    (tmp_path / "named.csv").write_text("Track_ID, Frame, y, x\n" + swapped)
    again = load_scene(tmp_path / "named.csv")
    np.testing.assert_array_equal(again.frames, hotel.frames)
    np.testing.assert_allclose(again.positions, hotel.positions, atol=1e-4)
    (tmp_path / "half.csv").write_text("frame,id,a,b\n" + swapped)
    with pytest.raises(ValueError, match="not x, y"):
        load_scene(tmp_path / "half.csv")
