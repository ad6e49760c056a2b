"""``mix``: extra training sources beside the main dataset (qfaap.training.mix and the spec parser)."""

from collections import Counter

import pytest
import torch

from helpers import write_toy_ocid
from qfaap.errors import ConfigError
from qfaap.training.config import TrainConfig, parse_mix_spec, validate_config
from qfaap.training.mix import build_train_set

# 0.75 of 16 OCID scenes: 12 train / 4 held out; of 10 Cornell scenes: 7 train / 3 held out
RATIO = 0.75
COMMON = dict(modality="rgb", input_size=48, split_mode="image", split_ratio=RATIO, seed=123)


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    return write_toy_ocid(tmp_path_factory.mktemp("sim") / "ocid", 16, size=80, seed=1)


@pytest.fixture(scope="module")
def real_root(tmp_path_factory):
    from qfaap.data.synthetic import write_toy_cornell

    return write_toy_cornell(tmp_path_factory.mktemp("real") / "cornell", 10, size=64, seed=2)


def _ids(ds) -> list[str]:
    return [ds[i]["id"] for i in range(len(ds))]


@pytest.mark.parametrize("spec, dataset, root, repeat", [
    ("cornell:data/cornell", "cornell", "data/cornell", 1),
    ("cornell:data/cornell:8", "cornell", "data/cornell", 8),
    ("ocid:/mnt/a:b/sim", "ocid", "/mnt/a:b/sim", 1),          # a ':' inside the root stays in the root
    ("ocid:/mnt/a:b/sim:3", "ocid", "/mnt/a:b/sim", 3),
    ("jacquard:runs/v:2:1", "jacquard", "runs/v:2", 1),        # a root ending in :<number> takes an explicit :1
    ("cornell:data/c:real", "cornell", "data/c:real", 1),      # a last field that is no number is part of the root
])
def test_a_spec_is_parsed_from_the_right(spec, dataset, root, repeat):
    s = parse_mix_spec(spec)
    assert (s.dataset, s.root, s.repeat, s.spec) == (dataset, root, repeat, spec)


def test_spelling_does_not_change_the_source():
    assert parse_mix_spec("cornell:data/c/").key() == parse_mix_spec("cornell:data/c:1").key()
    assert parse_mix_spec("cornell:data/c:2").key() != parse_mix_spec("cornell:data/c:1").key()


def test_mix_is_a_yaml_key_and_a_flag(tmp_path):
    from qfaap.cli import build_parser
    from qfaap.config import config_from_args, load_config

    (tmp_path / "t.yaml").write_text("dataset: ocid\nmix: [cornell:data/cornell:8, ocid:data/other]\n")
    cfg = load_config(TrainConfig, tmp_path / "t.yaml", {"root": "."})
    assert cfg.mix == ["cornell:data/cornell:8", "ocid:data/other"]
    assert TrainConfig().mix == [] and TrainConfig().mix is not TrainConfig().mix
    args = build_parser().parse_args(["train-model", "--root", ".", "--mix", "cornell:a:2", "ocid:b"])
    assert config_from_args(TrainConfig, args).mix == ["cornell:a:2", "ocid:b"]


def test_validation_refuses_a_bad_spec_before_any_data():
    with pytest.raises(ConfigError, match="mix spec 'cornel:data'.*unknown dataset"):
        validate_config(TrainConfig(root=".", mix=["cornell:data", "cornel:data"]))
    validate_config(TrainConfig(root=".", mix=["cornell:no/such/folder:2"]))  # folders are checked at build time


def test_the_training_set_is_the_main_split_then_each_source_split_repeated(sim_root, real_root):
    from torch.utils.data import DataLoader

    from qfaap.data import build_dataset, collate_grasp_batch

    cfg = TrainConfig(dataset="ocid", root=str(sim_root), mix=[f"cornell:{real_root}:3"], split_ratio=RATIO)
    train, parts = build_train_set(cfg, augment=False, **COMMON)
    main_train = build_dataset("ocid", sim_root, split="train", augment=False, **COMMON)
    real_train = build_dataset("cornell", real_root, split="train", augment=False, **COMMON)
    real_val = build_dataset("cornell", real_root, split="val", augment=False, **COMMON)
    assert (len(main_train), len(real_train), len(real_val)) == (12, 7, 3)
    assert len(train) == len(main_train) + 3 * len(real_train) == 33
    assert [(p.source.dataset, p.images, p.source.repeat, p.per_pass) for p in parts] == [("ocid", 12, 1, 12),
                                                                           ("cornell", 7, 3, 21)]
    # every main training image once, every real training image 3 times, no real held-out image at all
    ids = Counter(_ids(train))
    assert ids == Counter(_ids(main_train) + 3 * _ids(real_train))
    assert not set(ids) & set(_ids(real_val))
    # a batch across both sources (80 px OCID, 64 px Cornell, different rectangle counts) collates
    batches = list(DataLoader(train, batch_size=11, collate_fn=collate_grasp_batch))
    assert [b["rgb"].shape for b in batches] == [torch.Size([11, 3, 48, 48])] * 3
    assert all(b["target"].shape == (11, 4, 48, 48) for b in batches)
    assert len({len(r) for b in batches for r in b["rects"]}) > 1
    # without a mix the set is the dataset itself: such runs sample exactly as before
    alone, parts = build_train_set(TrainConfig(dataset="ocid", root=str(sim_root)), augment=False, **COMMON)
    assert alone.__class__ is main_train.__class__ and len(parts) == 1


def test_scoring_uses_the_main_held_out_split_only(sim_root, real_root, tmp_path):
    from qfaap.data import build_dataset
    from qfaap.training.loop import setup_training

    cfg = TrainConfig(dataset="ocid", root=str(sim_root), mix=[f"cornell:{real_root}:2"], split_ratio=RATIO,
                      model="ggcnn", channel_size=8, input_size=48, epochs=1, batches_per_epoch=1, num_workers=0,
                      device="cpu", progress=False, out=str(tmp_path / "run"))
    run = setup_training(cfg)
    assert run.n_train == 12 + 2 * 7 and run.sampler.n == run.n_train
    assert run.n_val == 4
    scored = [run.val_loader.dataset[i]["id"] for i in range(len(run.val_loader.dataset))]
    assert scored == _ids(build_dataset("ocid", sim_root, split="val", augment=False, **COMMON))


def test_mix_split_all_trains_every_image_of_the_fold(sim_root, real_root):
    cfg = TrainConfig(dataset="ocid", root=str(sim_root), mix=[f"cornell:{real_root}:2"])
    _, parts = build_train_set(cfg, augment=False, **COMMON)
    assert parts[1].images == 7
    whole = TrainConfig(dataset="ocid", root=str(sim_root), mix=[f"cornell:{real_root}:2"], mix_split="all")
    ds, parts = build_train_set(whole, augment=False, **COMMON)
    assert parts[1].images == 10 and len(ds) == 12 + 2 * 10
    counts = Counter(_ids(ds))
    assert sum(n == 2 for i, n in counts.items() if i.startswith("pcd")) == 10


@pytest.mark.parametrize("spec, root, repeat, grid", [
    ("cornell:data/c:12:3x3", "data/c", 12, 3),
    ("cornell:data/c:2X2", "data/c", 1, 2),
    ("cornell:data/c:4", "data/c", 4, 1),
    ("cornell:data/3x3/c:2", "data/3x3/c", 2, 1),             # only a last field is a grid
])
def test_a_last_field_gxg_is_a_mosaic_grid(spec, root, repeat, grid):
    s = parse_mix_spec(spec)
    assert (s.root, s.repeat, s.grid) == (root, repeat, grid)


@pytest.mark.parametrize("spec", ["cornell:data/c:2x3", "cornell:data/c:1x1", "cornell::3x3"])
def test_a_bad_grid_is_refused(spec):
    with pytest.raises(ConfigError, match="mix spec"):
        parse_mix_spec(spec)


def test_the_grid_is_part_of_the_source():
    assert parse_mix_spec("cornell:data/c:2:3x3").key() != parse_mix_spec("cornell:data/c:2").key()
    from qfaap.shipped.cards import mix_by_folder

    assert mix_by_folder(["cornell:data/sim/real:24", "cornell:$DATA/real:12:3x3"]) == [
        "cornell:real:24", "cornell:real:12:3x3"]


def test_a_mosaic_source_tiles_its_own_training_images(sim_root, real_root):
    from qfaap.data import build_dataset
    from qfaap.training.mosaic import MosaicTiles

    cfg = TrainConfig(dataset="ocid", root=str(sim_root), mix=[f"cornell:{real_root}:2:2x2"], split_ratio=RATIO)
    train, parts = build_train_set(cfg, augment=False, **COMMON)
    assert isinstance(train.datasets[1], MosaicTiles) and train.datasets[1] is train.datasets[2]
    assert (parts[1].images, parts[1].per_pass, len(train)) == (7, 14, 12 + 14)
    real_train = _ids(build_dataset("cornell", real_root, split="train", augment=False, **COMMON))
    torch.manual_seed(0)
    item = train[12]                                # the mosaic source's first item: its first image, top left
    assert item["rgb"].shape == (3, 48, 48) and item["target"].shape == (4, 48, 48)
    tiles = item["id"].removeprefix("mosaic(").removesuffix(")").split(",")
    assert len(tiles) == 4 and tiles[0] == real_train[0] and set(tiles) <= set(real_train)
