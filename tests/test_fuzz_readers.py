"""Every reader of outside files, fuzzed from a seed: it accepts the file or raises its documented error.

The table :data:`ROWS` has one row per reader: how to write a valid input, how qfaap reads it, the error
types it documents, the format-specific mutations and the wrong dtypes / shapes to try (:mod:`fuzzing`).
A reader added later is one more row, as the intrinsics files of ``--intrinsics`` are
(``Row("intrinsics-json", make=..., read=..., errors=(ConfigError,), formats=("json",), variants=...)``).

The whole table runs in one child process (``python tests/test_fuzz_readers.py``) in a fresh folder, with its
address space capped, so a reader that asks for gigabytes gets a ``MemoryError`` (a finding) instead of the
machine's memory, and a hang in C code is cut by the child's timeout. Each case has a :data:`CASE_LIMIT_S`
alarm, and the child checks the canary and the folder listings after each. ``QFAAP_FUZZ_SEED`` picks another
seed (the default is fixed, so CI is reproducible); the seed is printed.
"""

from __future__ import annotations

import argparse
import gzip
import io
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Iterator

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))   # fuzzing and helpers, also when run as a script

from fuzzing import CANARY, CASE_LIMIT_S, SEED, Row, fuzz_row  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL_GRCONVNET = REPO.parent / "shared" / "data" / "real-samples" / "upstream-grconvnet" / "epoch_30_iou_0.97"
PUBLISHED_RUN = REPO / "docs" / "results" / "grconvnet" / "runs" / "nd_acc_margin0"
ADDRESS_SPACE = 6 << 30   # the child's cap: torch itself maps about 1 GiB


class RunsACommand:
    """A pickled object whose unpickling would run ``touch CANARY`` (torch's weights-only load must refuse it)."""

    def __reduce__(self):
        return (os.system, (f"touch {CANARY}",))


def _torch_bytes(obj: Any, legacy: bool = False) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf, _use_new_zipfile_serialization=not legacy)
    return buf.getvalue()


# --------------------------------------------------------------------------- checkpoints and published weights


def _make_checkpoint(folder: Path) -> Path:
    from helpers import write_tiny_assets

    return write_tiny_assets(folder, input_size=48)[0]


def _checkpoint_variants(folder: Path) -> Iterator[tuple[str, bytes]]:
    import torch

    good = torch.load(folder / "model.pt", weights_only=True)
    sd = good["state_dict"]
    first = next(iter(sd))
    for name, change in (
            ("a weight of the wrong shape", {"state_dict": {**sd, first: torch.zeros(2, 2)}}),
            ("integer weights", {"state_dict": {k: v.long() for k, v in sd.items()}}),
            ("complex weights", {"state_dict": {k: v.to(torch.complex64) for k, v in sd.items()}}),
            ("a state dict that is a list", {"state_dict": list(sd.values())}),
            ("100 000 channels claimed", {"model_kwargs": {**good["model_kwargs"], "channel_size": 100_000}}),
            ("3 000 channels claimed", {"model_kwargs": {**good["model_kwargs"], "channel_size": 3000}}),
            ("model_kwargs with a number as key", {"model_kwargs": {1: 2}}),
            ("model_kwargs a list", {"model_kwargs": [1, 2]}),
            ("an unknown model name", {"model_name": "../../etc/passwd"}),
            ("model_name a tensor", {"model_name": torch.zeros(3)}),
            ("format_version a string", {"format_version": "1"}),
            ("a pickled object that runs a command", {"state_dict": RunsACommand()})):
        yield name, _torch_bytes({**good, **change})
    laughs: list = [1]
    for _ in range(40):   # one list shared twice at each of 40 levels: 2**40 leaves through the memo
        laughs = [laughs, laughs]
    yield "model_kwargs holding 2**40 shared lists", _torch_bytes({**good, "model_kwargs": {"channel_size": laughs}})
    yield "a plain tensor", _torch_bytes(torch.zeros(3))
    yield "a legacy-format file", _torch_bytes(good, legacy=True)


#: upstream GG-CNN layer names of qfaap's GG-CNN layers (the inverse of qfaap.models.upstream._ggcnn)
_GGCNN_UPSTREAM = {"features.0": "conv1", "features.2": "conv2", "features.4": "conv3", "features.6": "convt1",
                   "features.8": "convt2", "features.10": "convt3"}
_HEADS = ("pos_output", "cos_output", "sin_output", "width_output")


def _upstream_state() -> dict:
    """A state dict in dougsm/ggcnn's layout (what its ``*_statedict.pt`` files hold), random weights."""
    import torch

    from qfaap.models import create_model

    torch.manual_seed(0)
    out = {}
    for key, value in create_model("ggcnn", in_channels=1, input_size=48).state_dict().items():
        layer, _, leaf = key.rpartition(".")
        if layer == "heads.conv":
            for i, head in enumerate(_HEADS):
                out[f"{head}.{leaf}"] = value[i:i + 1].clone()
        else:
            out[f"{_GGCNN_UPSTREAM[layer]}.{leaf}"] = value
    return out


def _make_upstream(folder: Path, legacy: bool) -> Path:
    path = folder / "ggcnn_statedict.pt"
    path.write_bytes(_torch_bytes(_upstream_state(), legacy))
    return path


def _upstream_variants(legacy: bool) -> Any:
    def variants(folder: Path) -> Iterator[tuple[str, bytes]]:
        import torch

        sd = _upstream_state()
        for name, change in (
                ("conv1 with 100 000 channels", {"conv1.weight": torch.zeros(100_000, 1, 1, 1)}),
                ("conv1 with 4 000 channels", {"conv1.weight": torch.zeros(4000, 1, 9, 9)}),
                ("a 1-D first layer", {"conv1.weight": torch.zeros(4)}),
                ("heads of different shapes", {"pos_output.weight": torch.zeros(1, 5, 3, 3)}),
                ("a head without its bias", {"cos_output.bias": None}),
                ("integer weights", {k: v.long() for k, v in sd.items()}),
                ("complex weights", {k: v.to(torch.complex64) for k, v in sd.items()}),
                ("weights of NaN", {k: torch.full_like(v, float("nan")) for k, v in sd.items()}),
                ("a number as a key", {7: torch.zeros(1)}),
                ("a string where a weight belongs", {"conv2.weight": "weights"})):
            state = {k: v for k, v in {**sd, **change}.items() if v is not None}
            yield name, _torch_bytes(state, legacy)
        yield "a whole pickled object that runs a command", _torch_bytes({"x": RunsACommand()}, legacy)
    return variants


def _make_whole_model(folder: Path) -> Path:
    """A small whole pickled network (torch.nn classes only, legacy format): read as stand-ins, layout unknown."""
    import torch
    from torch import nn

    torch.manual_seed(0)
    path = folder / "model.pt"
    torch.save(nn.Sequential(nn.Conv2d(1, 2, 3), nn.BatchNorm2d(2), nn.ReLU()), path,
               _use_new_zipfile_serialization=False)
    return path


def _make_real_grconvnet(folder: Path) -> Path:
    path = folder / REAL_GRCONVNET.name
    path.write_bytes(REAL_GRCONVNET.read_bytes())
    return path


def _read_upstream(path: Path) -> Any:
    from qfaap.models.upstream import import_weights

    return import_weights(path, path.parent / "out.pt")


def _read_whole_model(path: Path) -> Any:
    """``read_torch_file`` and the state dict of the pickled module (the part of import-weights it fuzzes)."""
    from qfaap.errors import CheckpointError
    from qfaap.models.torchfile import StandIn, module_state_dict, read_torch_file

    obj = read_torch_file(path)
    if not isinstance(obj, StandIn):
        raise CheckpointError(f"{path}: not a pickled module")   # the fuzz's own verdict, as read_upstream's
    return module_state_dict(obj)


# --------------------------------------------------------------------------- patches and depth images


def _make_patch(folder: Path, suffix: str) -> Path:
    import torch

    from qfaap.attack.patch import save_patch

    save_patch(folder / "aqp", torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(1)))
    return folder / f"aqp{suffix}"


def _patch_pt_variants(folder: Path) -> Iterator[tuple[str, bytes]]:
    import torch

    for name, patch in (("integer", torch.ones(3, 8, 8, dtype=torch.int64)), ("complex", torch.ones(3, 8, 8) * 1j),
                        ("4 channels", torch.rand(4, 8, 8)), ("3x0x0", torch.rand(3, 0, 0)),
                        ("not square", torch.rand(3, 8, 4)), ("NaN", torch.full((3, 8, 8), float("nan"))),
                        ("2-D", torch.rand(8, 8)), ("bool", torch.ones(3, 8, 8, dtype=torch.bool))):
        yield f"a {name} patch", _torch_bytes({"format": "qfaap-aqp/1", "patch": patch})
    yield "a list", _torch_bytes([1, 2, 3])
    yield "a dict without patch", _torch_bytes({"format": "qfaap-aqp/1"})
    yield "a pickled object that runs a command", _torch_bytes({"patch": RunsACommand()})


def _encoded(suffix: str, img: Any) -> bytes:
    import cv2

    ok, buf = cv2.imencode(suffix, img)
    assert ok, suffix
    return buf.tobytes()


def _image_variants(suffix: str) -> Any:
    """The same container holding other dtypes, channel counts and sizes (what a depth or patch reader meets)."""
    def variants(folder: Path) -> Iterator[tuple[str, bytes]]:
        import numpy as np

        rng = np.random.default_rng(0)
        imgs = {"uint8 gray": rng.integers(0, 255, (12, 16), dtype=np.uint8),
                "uint16 gray": rng.integers(0, 65535, (12, 16), dtype=np.uint16),
                "uint8 RGB": rng.integers(0, 255, (12, 16, 3), dtype=np.uint8),
                "uint8 RGBA": rng.integers(0, 255, (12, 16, 4), dtype=np.uint8),
                "uint16 RGB": rng.integers(0, 65535, (12, 16, 3), dtype=np.uint16),
                "1x1": np.full((1, 1), 7, np.uint16), "1x5000": np.full((1, 5000), 7, np.uint16),
                "all zero": np.zeros((12, 16), np.uint16)}
        if suffix == ".tiff":
            imgs |= {"float32": rng.random((12, 16), dtype=np.float32),
                     "float32 NaN": np.full((12, 16), np.nan, np.float32),
                     "float64": rng.random((12, 16)), "float32 4-channel": rng.random((12, 16, 4), dtype=np.float32),
                     "int32": rng.integers(-5, 5, (12, 16), dtype=np.int32)}
        for name, img in imgs.items():
            yield f"{suffix} {name}", _encoded(suffix, img)
        yield f"a JPEG named {suffix}", _encoded(".jpg", imgs["uint8 RGB"])
        yield f"a {'PNG' if suffix != '.png' else 'TIFF'} named {suffix}", \
            _encoded(".png" if suffix != ".png" else ".tiff", imgs["uint16 gray"])
    return variants


def _make_depth(folder: Path, suffix: str, name: str = "pcd0100d") -> Path:
    import cv2
    import numpy as np

    depth = np.linspace(0.5, 0.8, 24 * 32, dtype=np.float32).reshape(24, 32)
    path = folder / f"{name}{suffix}"
    if suffix == ".npy":
        np.save(path, depth)
    elif suffix == ".png":
        cv2.imwrite(str(path), (depth * 1000).astype(np.uint16))
    else:
        cv2.imwrite(str(path), depth)
    return path


def _npy_variants(folder: Path) -> Iterator[tuple[str, bytes]]:
    import numpy as np

    for name, arr in (("strings", np.array([["1", "x"], ["2", "3"]])), ("complex", np.ones((4, 4)) * 1j),
                      ("bool", np.ones((4, 4), bool)), ("3-D", np.ones((2, 4, 4), np.float32)),
                      ("0-D", np.float32(1.0)), ("0x5", np.ones((0, 5), np.float32)),
                      ("datetimes", np.array([["2024-01-01"] * 2] * 2, dtype="datetime64[D]")),
                      ("structured", np.ones((4, 4), dtype=[("a", "<f4"), ("b", "<i4")])),
                      ("all NaN", np.full((4, 4), np.nan, np.float32)), ("int64 mm", np.full((4, 4), 700))):
        buf = io.BytesIO()
        np.save(buf, arr)
        yield f"an array of {name}", buf.getvalue()
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    yield "a pickled object array", buf.getvalue()


def _read_frames_depth(path: Path) -> Any:
    from qfaap.policy.frames import read_depth

    return read_depth(path.parent, path.stem)


def _make_exr(folder: Path) -> Path:
    """An OpenEXR-looking file: this OpenCV build reads no EXR at all (built without OpenEXR), so every case,
    the 'valid' one too, must be the reader's own one-line refusal."""
    path = folder / "000000.exr"
    path.write_bytes(b"v/1\x01\x02\x00\x00\x00channels\x00chlist\x00" + bytes(64))
    return path


# --------------------------------------------------------------------------- label files


def _make_text(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_bytes(text.encode())
    return path


CORNELL_RECTS = "253.00 319.70\r\n309.00 324.00\r\n307.00 350.00\r\n251.00 345.70\r\n" * 2 + \
    "NaN NaN\r\n1 2\r\n3 4\r\n5 6\r\n"
JACQUARD_RECTS = "510.2;493.8;-12.5;40.1;20.0\n510.2;493.8;-12.5;40.1;40.0\n300;300;90;30;10\n"
PCD = ("# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\nTYPE F F F F U\n"
       "COUNT 1 1 1 1 1\nWIDTH 6\nHEIGHT 1\nPOINTS 6\nDATA ascii\n"
       + "".join(f"{1.0 + i} {2.0 + i} {600.0 + i} 4.2108e+06 {i * 70 + 5}\n" for i in range(6)))


def _read_pcd(path: Path) -> Any:
    from qfaap.data.pointcloud import pcd_to_depth

    return pcd_to_depth(path, shape=(12, 40))


def _make_ocid(folder: Path) -> Path:
    from helpers import write_toy_ocid

    from qfaap.data import write_ocid_split

    write_toy_ocid(folder / "ocid", 2, size=48, seqs=1)
    write_ocid_split(folder / "ocid", "validation_0", [("seq00", "scene0000"), ("seq00", "scene0001")])
    return folder / "ocid" / "data_split" / "validation_0.txt"


def _make_ocid_annotation(folder: Path) -> Path:
    _make_ocid(folder)
    return folder / "ocid" / "seq00" / "Annotations" / "scene0000.txt"


def _read_ocid(path: Path) -> Any:
    from qfaap.data import build_dataset

    root = next(p for p in path.parents if p.name == "ocid")
    ds = build_dataset("ocid", root, split="val", split_mode="official", modality="rgbd", input_size=32)
    return [ds[i]["id"] for i in range(len(ds))]


# --------------------------------------------------------------------------- configs, poses, logs, models


EVAL_YAML = "seed: 3\npqgd_iters: [1, 5]\nmask_shape: square\nscale_min: 0.1\nscale_max: 0.3\nsplit: val\n"
RANDOMIZE_YAML = "table_plain_prob: 0.3\ntable_hue: [0.0, 0.1]\n"


def _load_eval_config(path: Path) -> Any:
    from qfaap.attack.evaluate import EvalConfig
    from qfaap.config import load_config

    return load_config(EvalConfig, path)


def _make_aqp_yaml(folder: Path) -> Path:
    from qfaap.attack.config import AQPConfig
    from qfaap.config import config_to_yaml

    return _make_text(folder, "config.yaml", config_to_yaml(AQPConfig()))


def _make_pose(folder: Path, suffix: str) -> Path:
    import numpy as np

    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.5]
    path = folder / f"camera_pose{suffix}"
    if suffix == ".npy":
        np.save(path, pose)
    else:
        path.write_text("[" + ", ".join(map(str, pose.reshape(-1))) + "]\n")
    return path


def _pose_variants(folder: Path) -> Iterator[tuple[str, bytes]]:
    import numpy as np

    for name, arr in (("3x3", np.eye(3)), ("strings", np.array(["1"] * 15 + ["x"])), ("complex", np.eye(4) * 1j),
                      ("NaN", np.full((4, 4), np.nan)), ("0-D", np.float64(1)), ("bool", np.eye(4, dtype=bool))):
        buf = io.BytesIO()
        np.save(buf, arr)
        yield f"a pose of {name}", buf.getvalue()


INTRINSICS_JSON = '{"fx": 605.757, "fy": 605.76, "cx": 328.244, "cy": 243.962}\n'   # as dexycb-dev's
INTRINSICS_YAML = "color:\n  fx: 604.018\n  fy: 604.082\n  ppx: 325.111\n  ppy: 249.987\n  width: 640\n" \
    "  height: 480\ndepth:\n  fx: 386.65\n  fy: 386.65\n  ppx: 325.288\n  ppy: 236.473\n"   # RealSense-style


def _intrinsics_variants(folder: Path) -> Iterator[tuple[str, bytes]]:
    """Well-formed JSON with wrong keys, types and values."""
    base = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0}
    for name, change in (("fx negative", {"fx": -600}), ("fx zero", {"fx": 0}), ("fx a string", {"fx": "six"}),
                         ("fx a list", {"fx": [600]}), ("fx true", {"fx": True}), ("cx null", {"cx": None}),
                         ("fx 1e999 as text", {"fx": "1e999"}), ("width 0", {"width": 0, "height": 480}),
                         ("width 1.5", {"width": 1.5, "height": 480}), ("width without height", {"width": 640}),
                         ("color a list", {"color": [1, 2]})):
        yield name, json.dumps({**base, **change}).encode()
    yield "fy missing", json.dumps({k: v for k, v in base.items() if k != "fy"}).encode()
    yield "a 5000-digit cy", b'{"fx": 1, "fy": 1, "cx": 1, "cy": ' + b"9" * 5000 + b"}"
    yield "a list at the top", b"[600, 600, 320, 240]"
    yield "a color block without fx", b'{"color": {"fy": 1, "ppx": 1, "ppy": 1}}'


def _read_intrinsics(path: Path) -> Any:
    from qfaap.policy.frames import read_intrinsics

    return read_intrinsics(path)


def _published_records(n: int = 3) -> list[bytes]:
    return gzip.decompress((PUBLISHED_RUN / "trials.jsonl.gz").read_bytes()).splitlines()[:n]


def _make_trials(folder: Path, compressed: bool) -> Path:
    run = folder / "run"
    run.mkdir()
    (run / "run.json").write_bytes((PUBLISHED_RUN / "run.json").read_bytes())
    text = b"\n".join(_published_records()) + b"\n"
    path = run / ("trials.jsonl.gz" if compressed else "trials.jsonl")
    path.write_bytes(gzip.compress(text, mtime=0) if compressed else text)
    return path


def _make_run_json(folder: Path) -> Path:
    return _make_trials(folder, False).parent / "run.json"


def _load_run(path: Path) -> Any:
    from qfaap.trials.report import load_run

    return load_run(path.parent)


def _read_record_log(path: Path) -> Any:
    from qfaap.records import RecordLog

    return RecordLog(path, repair=False).records()


def _onnx_model(side: int = 8) -> bytes:
    """A one-node ONNX model (Sigmoid of a 1x3xSxS input) written as protobuf by hand: no onnx package needed."""
    def varint(n: int) -> bytes:
        out = bytearray()
        while True:
            low, n = n & 0x7F, n >> 7
            out.append(low | (0x80 if n else 0))
            if not n:
                return bytes(out)

    def fld(num: int, value: int | str | bytes) -> bytes:
        if isinstance(value, int):
            return varint(num << 3) + varint(value)
        raw = value.encode() if isinstance(value, str) else value
        return varint(num << 3 | 2) + varint(len(raw)) + raw

    def tensor(name: str) -> bytes:   # ValueInfoProto: name, TypeProto.tensor_type (FLOAT, shape)
        dims = b"".join(fld(1, fld(1, d)) for d in (1, 3, side, side))
        return fld(1, name) + fld(2, fld(1, fld(1, 1) + fld(2, dims)))

    graph = fld(1, fld(1, "x") + fld(2, "y") + fld(4, "Sigmoid")) + fld(2, "g") + fld(11, tensor("x")) \
        + fld(12, tensor("y"))
    return fld(1, 8) + fld(8, fld(1, "") + fld(2, 13)) + fld(7, graph)


def _make_onnx(folder: Path) -> Path:
    path = folder / "hands.onnx"
    path.write_bytes(_onnx_model())
    return path


def _run_onnx(path: Path) -> Any:
    import numpy as np

    from qfaap.sim.segment import make_segmenter

    return make_segmenter("onnx", path).segment(np.zeros((20, 30, 3), np.uint8))


def _read_card_yaml(path: Path) -> Any:
    from qfaap.shipped import cards

    return cards._yaml(path)


def _read_card_results(path: Path) -> Any:
    from qfaap.shipped.cards import eval_o_acc

    return eval_o_acc(path.parent)


def _read_card_manifest(path: Path) -> Any:
    from qfaap.shipped.cards import dataset_entry

    return dataset_entry(path.parent)


def _read_csv(path: Path) -> Any:
    from qfaap.fileio import read_csv

    return read_csv(path)


# --------------------------------------------------------------------------- the table


def _rows() -> list[Row]:
    from qfaap.attack.config import load_aqp_config
    from qfaap.data.io import read_corner_rects, read_depth, read_jacquard_rects
    from qfaap.errors import AttackError, CheckpointError, ConfigError, DatasetError
    from qfaap.models.checkpoint import load_checkpoint
    from qfaap.policy.frames import read_pose
    from qfaap.records import RecordsError
    from qfaap.sim._bullet import SimError
    from qfaap.sim.randomize import load_randomization
    from qfaap.trials.store import TrialsError

    rows = [
        Row("checkpoint", _make_checkpoint, load_checkpoint, (CheckpointError,), ("zip",), _checkpoint_variants),
        Row("upstream-zip", lambda f: _make_upstream(f, False), _read_upstream, (CheckpointError,), ("zip",),
            _upstream_variants(False), writes=("out.pt",)),
        Row("upstream-legacy", lambda f: _make_upstream(f, True), _read_upstream, (CheckpointError,), (),
            _upstream_variants(True), writes=("out.pt",), cases=24),
        Row("upstream-whole-model", _make_whole_model, _read_whole_model, (CheckpointError,), cases=48),
        Row("patch-pt", lambda f: _make_patch(f, ".pt"), load_patch_quiet, (AttackError,), ("zip",),
            _patch_pt_variants),
        Row("patch-png", lambda f: _make_patch(f, ".png"), load_patch_quiet, (AttackError,), ("png",),
            _image_variants(".png")),
        Row("depth-tiff", lambda f: _make_depth(f, ".tiff"), read_depth, (DatasetError,), ("tiff",),
            _image_variants(".tiff")),
        Row("depth-png", lambda f: _make_depth(f, ".png"), read_depth, (DatasetError,), ("png",),
            _image_variants(".png")),
        Row("frames-depth-npy", lambda f: _make_depth(f, ".npy", "000000"), _read_frames_depth, (DatasetError,),
            ("npy",), _npy_variants),
        Row("frames-depth-tiff", lambda f: _make_depth(f, ".tiff", "000000"), _read_frames_depth, (DatasetError,),
            ("tiff",), _image_variants(".tiff")),
        Row("frames-depth-png", lambda f: _make_depth(f, ".png", "000000"), _read_frames_depth, (DatasetError,),
            ("png",), _image_variants(".png")),
        Row("frames-depth-exr", _make_exr, _read_frames_depth, (DatasetError,), valid_reads=False),
        Row("cornell-rects", lambda f: _make_text(f, "pcd0100cpos.txt", CORNELL_RECTS), read_corner_rects,
            (DatasetError,), ("text",)),
        Row("jacquard-rects", lambda f: _make_text(f, "0_a_grasps.txt", JACQUARD_RECTS), read_jacquard_rects,
            (DatasetError,), ("text",)),
        Row("ocid-split", _make_ocid, _read_ocid, (DatasetError,), ("text",)),
        Row("ocid-annotations", _make_ocid_annotation, _read_ocid, (DatasetError,), ("text",)),
        Row("cornell-pcd", lambda f: _make_text(f, "pcd0100.txt", PCD), _read_pcd, (DatasetError,), ("text",)),
        Row("eval-config", lambda f: _make_text(f, "eval.yaml", EVAL_YAML), _load_eval_config, (ConfigError,),
            ("yaml", "yaml-deep")),
        Row("aqp-config", _make_aqp_yaml, load_aqp_config, (ConfigError,), ("yaml",)),
        Row("randomize-config", lambda f: _make_text(f, "randomize.yaml", RANDOMIZE_YAML), load_randomization,
            (ConfigError,), ("yaml",)),
        Row("card-config", lambda f: _make_text(f, "config.yaml", EVAL_YAML), _read_card_yaml, (ConfigError,),
            ("yaml",)),
        Row("card-results-csv", lambda f: _make_text(f, "results.csv", "method,o_acc,images\noriginal,0.91,10\n"),
            _read_card_results, (ConfigError,), ("text",)),
        Row("card-manifest", lambda f: _make_text(f, "qfaap_sim_dataset.json", '{"kind": "single", "size": 96}'),
            _read_card_manifest, (ConfigError,), ("json",)),
        Row("metrics-csv", lambda f: _make_text(f, "metrics.csv", "epoch,loss,o_acc\n1,0.5,0.7\n2,0.4,0.8\n"),
            _read_csv, (ConfigError,), ("text",)),
        Row("pose-txt", lambda f: _make_pose(f, ".txt"), read_pose, (ConfigError,), ("text",)),
        Row("pose-npy", lambda f: _make_pose(f, ".npy"), read_pose, (ConfigError,), ("npy",), _pose_variants),
        Row("intrinsics-json", lambda f: _make_text(f, "intrinsics.json", INTRINSICS_JSON), _read_intrinsics,
            (ConfigError,), ("json", "text"), _intrinsics_variants),
        Row("intrinsics-yaml", lambda f: _make_text(f, "640x480.yml", INTRINSICS_YAML), _read_intrinsics,
            (ConfigError,), ("yaml", "text")),
        Row("record-log", lambda f: _make_trials(f, False), _read_record_log, (RecordsError,), ("json",)),
        Row("record-log-gz", lambda f: _make_trials(f, True), _read_record_log, (RecordsError,), ("gz",)),
        Row("trials-jsonl", lambda f: _make_trials(f, False), _load_run, (TrialsError,), ("json",)),
        Row("trials-jsonl-gz", lambda f: _make_trials(f, True), _load_run, (TrialsError,), ("gz",)),
        Row("trials-run-json", _make_run_json, _load_run, (TrialsError,), ("json",)),
        # onnxruntime's telemetry writes a 51-byte session file, $TMPDIR/.ses, on its first session: not qfaap's
        Row("onnx-segmenter", _make_onnx, _run_onnx, (SimError, ConfigError), cases=16, writes=(".ses",)),
    ]
    if REAL_GRCONVNET.is_file():
        rows.append(Row("upstream-grconvnet-authors", _make_real_grconvnet, _read_upstream, (CheckpointError,),
                        writes=("out.pt",)))
    return [replace(row, pending=PENDING.get(row.name)) for row in rows]


def load_patch_quiet(path: Path) -> Any:
    """``load_patch`` with its conversion warnings silenced (they are messages, not errors)."""
    import warnings

    from qfaap.attack.patch import load_patch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_patch(path)


#: rows with known findings in files this change may not edit: the test xfails (strictly) and the row says why
PENDING: dict[str, str] = {}
#: rows whose reader needs an optional package, and the package
OPTIONAL = {"onnx-segmenter": "onnxruntime"}
ROW_NAMES = ["checkpoint", "upstream-zip", "upstream-legacy", "upstream-whole-model", "patch-pt", "patch-png",
             "depth-tiff", "depth-png", "frames-depth-npy", "frames-depth-tiff", "frames-depth-png", "frames-depth-exr",
             "cornell-rects", "jacquard-rects", "ocid-split", "ocid-annotations", "cornell-pcd", "eval-config",
             "aqp-config", "randomize-config", "card-config", "card-results-csv", "card-manifest", "metrics-csv",
             "pose-txt", "pose-npy", "intrinsics-json", "intrinsics-yaml", "record-log", "record-log-gz",
             "trials-jsonl", "trials-jsonl-gz", "trials-run-json", "onnx-segmenter", "upstream-grconvnet-authors"]


# --------------------------------------------------------------------------- the child


def child(argv: list[str]) -> int:
    """Fuzz every row into ``--out`` (one JSON line per row), in the working folder, under an address-space cap."""
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=SEED)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--progress", type=Path, required=True)
    p.add_argument("--rows", nargs="*", default=None, help="only these rows (by name)")
    args = p.parse_args(argv)
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))
    import importlib.util

    import torch

    torch.set_num_threads(1)
    work, watch = Path.cwd() / "rows", (Path.cwd(), Path(os.environ["TMPDIR"]))
    from qfaap import records

    records.MAX_LOG_BYTES = 8 << 20   # below the 24 MiB gzip bomb, far above the published logs (2 MiB)
    with open(args.progress, "w") as progress, open(args.out, "w") as out:
        def log(line: str) -> None:
            progress.write(line + "\n")
            progress.flush()

        for row in _rows():
            if args.rows is not None and row.name not in args.rows:
                continue
            need = OPTIONAL.get(row.name)
            if need and importlib.util.find_spec(need) is None:
                out.write(json.dumps({"row": row.name, "skipped": f"{need} is not installed"}) + "\n")
                continue
            report = fuzz_row(row, work, args.seed, watch, log)
            out.write(json.dumps({**asdict(report), "findings": [str(f) for f in report.findings]}) + "\n")
            out.flush()
    return 0


@pytest.fixture(scope="module")
def fuzz_reports(tmp_path_factory) -> dict[str, dict]:
    """Run the child once for the whole table; ``{row name: its report}``."""
    work = tmp_path_factory.mktemp("fuzz")
    (work / "tmp").mkdir()
    (work / "home").mkdir()
    env = {**os.environ, "TMPDIR": str(work / "tmp"), "HOME": str(work / "home"), "PYTHONPATH": str(REPO)}
    print(f"fuzz seed {SEED} (QFAAP_FUZZ_SEED overrides it)")
    start = time.monotonic()
    try:
        done = subprocess.run([sys.executable, __file__, "--seed", str(SEED), "--out", str(work / "reports.jsonl"),
                               "--progress", str(work / "progress.txt")], cwd=work, env=env, capture_output=True,
                              text=True, timeout=300)
    except subprocess.TimeoutExpired:
        last = (work / "progress.txt").read_text().splitlines()[-1:]
        pytest.fail(f"the fuzz child hung (seed {SEED}); its last case: {last}")
    assert done.returncode == 0, f"seed {SEED}: {done.stderr[-3000:]}"
    print(f"fuzz: {time.monotonic() - start:.1f} s")
    assert not (work / CANARY).exists()
    return {r["row"]: r for r in map(json.loads, (work / "reports.jsonl").read_text().splitlines())}


def _row_param(name: str) -> Any:
    if name in PENDING:   # strict: once the reader is mended the row passes, and its mark must go
        return pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=PENDING[name]))
    return name


@pytest.mark.parametrize("name", [_row_param(n) for n in ROW_NAMES])
def test_a_reader_accepts_a_file_or_raises_its_documented_error(fuzz_reports, name):
    if name == "upstream-grconvnet-authors" and not REAL_GRCONVNET.is_file():
        pytest.skip("../shared/data/real-samples is absent")
    report = fuzz_reports[name]
    if "skipped" in report:
        pytest.skip(report["skipped"])
    assert report["cases"] >= 10 and report["refused"] >= 1    # the mutations reached the reader
    assert report["findings"] == [], f"seed {SEED}:\n" + "\n".join(report["findings"][:12])
    assert report["seconds"] < 20 * CASE_LIMIT_S


def test_an_onnx_model_that_onnxruntime_refuses_is_a_one_line_sim_error(tmp_path, monkeypatch):
    """Without onnxruntime installed (CI) the fuzz row skips; a stand-in raises what onnxruntime raises."""
    import types

    import numpy as np

    from qfaap.sim._bullet import SimError
    from qfaap.sim.segment import make_segmenter

    class InvalidProtobuf(Exception):   # onnxruntime.capi.onnxruntime_pybind11_state.InvalidProtobuf
        pass

    class Session:
        def __init__(self, path: str, providers: list[str]):
            if Path(path).read_bytes() != _onnx_model():
                raise InvalidProtobuf(f"[ONNXRuntimeError] : 7 : INVALID_PROTOBUF : Load model from {path} failed\n..")

        def get_inputs(self):
            return [types.SimpleNamespace(name="x", shape=[1, 3, 8, 8])]

        def run(self, names, feeds):
            raise InvalidProtobuf("[ONNXRuntimeError] : 2 : INVALID_ARGUMENT : Got invalid dimensions")

    monkeypatch.setitem(sys.modules, "onnxruntime", types.SimpleNamespace(InferenceSession=Session))
    bad, good = tmp_path / "bad.onnx", tmp_path / "good.onnx"
    bad.write_bytes(_onnx_model()[:-5])
    good.write_bytes(_onnx_model())
    with pytest.raises(SimError, match=r"^cannot load the ONNX model .*bad\.onnx: \[ONNXRuntimeError\] : 7 [^\n]*$"):
        make_segmenter("onnx", bad)
    with pytest.raises(SimError, match=r"^the ONNX model .*good\.onnx does not give a hand mask for a 1x3x8x8 frame"):
        make_segmenter("onnx", good).segment(np.zeros((20, 30, 3), np.uint8))


def test_every_row_of_the_table_is_tested():
    assert [r.name for r in _rows()] == [n for n in ROW_NAMES if n != "upstream-grconvnet-authors" or
                                         REAL_GRCONVNET.is_file()]


if __name__ == "__main__":
    sys.exit(child(sys.argv[1:]))
