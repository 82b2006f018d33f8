"""TFRecord export: framing vs known vectors, exact round trip against the COCO files,
shards, label map, pipeline.config, and (when TensorFlow is installed) TF's own parser and
writer on the same shards."""

from __future__ import annotations

import glob
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
from export_helpers import INFO, STANDARD_FRAMES, Built, build_dataset, run_exporters
from pycocotools.coco import COCO
from pydantic import ValidationError

from robcompose.dataset import annotation_file, image_path
from robcompose.errors import InputError
from robcompose.export.tfrecord import (
    EXAMPLE_KINDS,
    TFRecordExporter,
    TFRecordOptions,
    frame_record,
    iter_records,
    label_map_text,
    masked_crc32c,
    read_tfrecord,
    shard_name,
)

pytest.importorskip("crc32c")
pytest.importorskip("google.protobuf")

# Bytes that tf.io.TFRecordWriter wrote for the records b"hello" and b"" (TensorFlow 2.22).
TF_WRITER_HELLO_EMPTY = bytes.fromhex(
    "0500000000000000eab2043e68656c6c6fbb1f1c19000000000000000029039807d8ea82a2"
)
DECODER_KEYS = {  # TfExampleDecoder keys (object_detection/data_decoders/tf_example_decoder.py)
    "image/encoded",
    "image/format",
    "image/filename",
    "image/key/sha256",
    "image/source_id",
    "image/height",
    "image/width",
    "image/object/bbox/xmin",
    "image/object/bbox/xmax",
    "image/object/bbox/ymin",
    "image/object/bbox/ymax",
    "image/object/class/label",
    "image/object/class/text",
    "image/object/area",
    "image/object/is_crowd",
}


def export(built: Built, **options: object) -> Path:
    exporter = TFRecordExporter(built.root, built.info, TFRecordOptions(**options))  # type: ignore[arg-type]
    run_exporters(built.root, built.info, built.samples, [exporter])
    return built.root / "tfrecord"


@pytest.fixture
def built(tmp_path: Path) -> Built:
    return build_dataset(tmp_path / "ds", STANDARD_FRAMES)


def examples_by_id(folder: Path, split: str) -> dict[int, dict]:
    out = {}
    for path in sorted(folder.glob(f"{split}-*-of-*.tfrecord")):
        for ex in read_tfrecord(path):
            out[int(ex["image/source_id"][0])] = ex
    return out


# ---- framing ---------------------------------------------------------------------------


def test_framing_equals_tensorflow_writer_bytes() -> None:
    assert frame_record(b"hello") + frame_record(b"") == TF_WRITER_HELLO_EMPTY


def test_masked_crc_of_known_data() -> None:
    # CRC-32C check value of "123456789" is 0xE3069283; masked by hand below.
    crc = 0xE3069283
    rotated = ((crc >> 15) | (crc << 17)) & 0xFFFFFFFF
    assert masked_crc32c(b"123456789") == (rotated + 0xA282EAD8) & 0xFFFFFFFF == 0xC78AB0E5
    assert masked_crc32c(b"") == 0xA282EAD8  # crc32c("") = 0


def test_reader_rejects_corrupt_and_truncated(tmp_path: Path) -> None:
    good = frame_record(b"abc") + frame_record(b"defg")
    path = tmp_path / "x.tfrecord"
    path.write_bytes(good)
    assert list(iter_records(path)) == [b"abc", b"defg"]
    bad = bytearray(good)
    bad[13] ^= 0x01  # inside the first record's data
    path.write_bytes(bytes(bad))
    with pytest.raises(InputError, match="bad data CRC") as err:
        list(iter_records(path))
    assert str(path) in str(err.value)
    path.write_bytes(good[:-3])
    with pytest.raises(InputError, match="truncated"):
        list(iter_records(path))


# ---- round trip against the COCO annotations --------------------------------------------


def test_round_trip_exact_against_coco(built: Built) -> None:
    folder = export(built, num_shards=2)
    for split in built.info.splits:
        coco = COCO(str(annotation_file(built.root, split)))
        examples = examples_by_id(folder, split)
        assert sorted(examples) == sorted(coco.getImgIds())
        for image_id, ex in examples.items():
            check_example(built, coco, split, image_id, ex)


def check_example(built: Built, coco: COCO, split: str, image_id: int, ex: dict) -> None:
    """Every field of one Example against the COCO record and the frame file."""
    image = coco.loadImgs([image_id])[0]
    w, h = image["width"], image["height"]
    encoded = (built.root / "images" / split / image["file_name"]).read_bytes()
    assert set(ex) == set(EXAMPLE_KINDS)
    assert set(ex) >= DECODER_KEYS
    assert ex["image/encoded"] == [encoded]
    assert ex["image/format"] == [b"png" if image["file_name"].endswith(".png") else b"jpeg"]
    assert ex["image/filename"] == [image["file_name"].encode()]
    assert ex["image/source_id"] == [str(image_id).encode()]
    assert ex["image/key/sha256"] == [hashlib.sha256(encoded).hexdigest().encode()]
    assert ex["image/height"] == [h]
    assert ex["image/width"] == [w]
    anns = sorted(coco.loadAnns(coco.getAnnIds(imgIds=[image_id])), key=lambda a: a["id"])
    anns = [a for a in anns if a["bbox"][2] > 0 and a["bbox"][3] > 0]
    f32 = np.float32
    x, y, bw, bh = (np.array([a["bbox"][k] for a in anns], float) for k in range(4))
    np.testing.assert_array_equal(f32(ex["image/object/bbox/xmin"]), f32(x / w))
    np.testing.assert_array_equal(f32(ex["image/object/bbox/xmax"]), f32((x + bw) / w))
    np.testing.assert_array_equal(f32(ex["image/object/bbox/ymin"]), f32(y / h))
    np.testing.assert_array_equal(f32(ex["image/object/bbox/ymax"]), f32((y + bh) / h))
    for lo, hi in (("xmin", "xmax"), ("ymin", "ymax")):
        a, b = (np.array(ex[f"image/object/bbox/{k}"]) for k in (lo, hi))
        assert np.all(a >= 0)
        assert np.all(a < b)
        assert np.all(b <= 1)
    names = {c["id"]: c["name"] for c in coco.loadCats(coco.getCatIds())}
    assert ex["image/object/class/label"] == [a["category_id"] for a in anns]
    assert ex["image/object/class/text"] == [names[a["category_id"]].encode() for a in anns]
    assert ex["image/object/area"] == [float(f32(a["area"])) for a in anns]
    assert ex["image/object/is_crowd"] == [0] * len(anns)
    assert ex["image/object/robot/identity"] == [a["attributes"]["identity"].encode() for a in anns]
    np.testing.assert_array_equal(
        f32(ex["image/object/robot/heading_deg"]),
        f32([a["attributes"]["heading_deg"] for a in anns]),
    )


def test_label_map_matches_class_text(built: Built) -> None:
    folder = export(built)
    text = (folder / "label_map.pbtxt").read_text()
    assert text == "item {\n  id: 1\n  name: 'sphero'\n}\n\nitem {\n  id: 2\n  name: 'copter'\n}\n"
    assert "display_name" not in text
    label_map = dict(re.findall(r"id: (\d+)\s+name: '([^']*)'", text))
    for ex in examples_by_id(folder, "train").values():
        for label, name in zip(
            ex["image/object/class/label"], ex["image/object/class/text"], strict=True
        ):
            assert label_map[str(label)] == name.decode()


def test_label_map_escapes_quotes() -> None:
    info = type(INFO)(**{**INFO.__dict__, "categories": ("it's",), "identities": {"it's": ("a",)}})
    assert "name: 'it\\'s'" in label_map_text(info)


# ---- shards and files --------------------------------------------------------------------


def test_shards_by_images_per_shard(built: Built) -> None:
    folder = export(built, images_per_shard=2)
    names = sorted(p.name for p in folder.glob("*.tfrecord"))
    assert names == [
        "train-00000-of-00002.tfrecord",
        "train-00001-of-00002.tfrecord",
        "val-00000-of-00001.tfrecord",
    ]
    counts = [len(read_tfrecord(folder / n)) for n in names]
    assert counts == [2, 1, 2]
    assert not list(folder.glob(".*"))  # no partial files left


def test_fixed_shard_count_round_robin(built: Built) -> None:
    folder = export(built, num_shards=3)
    val = [read_tfrecord(folder / shard_name("val", k, 3)) for k in range(3)]
    assert [len(v) for v in val] == [1, 1, 0]  # 2 images round-robin, one empty shard
    assert [int(v[0]["image/source_id"][0]) for v in val[:2]] == [3, 4]


def test_pipeline_config_stage1_settings(built: Built) -> None:
    folder = export(built, images_per_shard=2, fine_tune_checkpoint="ckpt/ckpt-0")
    text = (folder / "pipeline.config").read_text()
    body = re.sub(r"#.*", "", text)
    assert body.count("{") == body.count("}")
    for needle in (
        "num_classes: 2",
        'type: "ssd_mobilenet_v2_keras"',  # TF2 OD API by default
        "override_base_feature_extractor_hyperparams: true",
        "fixed_shape_resizer {\n        height: 300\n        width: 400",
        "batch_size: 16",
        "rms_prop_optimizer",
        "initial_learning_rate: 0.004",
        "step: 15000\n            learning_rate: 0.0004",
        "random_horizontal_flip",
        "random_vertical_flip",
        "ssd_random_crop",
        'fine_tune_checkpoint: "ckpt/ckpt-0"',
        "fine_tune_checkpoint_version: V2",
        'label_map_path: "tfrecord/label_map.pbtxt"',
        "num_examples: 2",
    ):
        assert needle in body, needle
    inputs = re.findall(r'input_path: "([^"]+)"', body)
    assert [sorted(Path(p).name for p in glob.glob(str(built.root / i))) for i in inputs] == [
        ["train-00000-of-00002.tfrecord", "train-00001-of-00002.tfrecord"],
        ["val-00000-of-00001.tfrecord"],
    ]
    no_ckpt = export(build_dataset(built.root.parent / "b", STANDARD_FRAMES)) / "pipeline.config"
    assert "fine_tune_checkpoint:" not in re.sub(r"#.*", "", no_ckpt.read_text())
    tf1 = build_dataset(built.root.parent / "tf1", STANDARD_FRAMES)
    tf1_text = (export(tf1, od_api_version=1) / "pipeline.config").read_text()
    assert 'type: "ssd_mobilenet_v2"\n' in tf1_text
    assert "use_depthwise: true" in tf1_text
    assert "override_base_feature_extractor_hyperparams" not in tf1_text


def test_same_input_same_bytes(tmp_path: Path) -> None:
    a = export(build_dataset(tmp_path / "a", STANDARD_FRAMES), num_shards=2)
    b = export(build_dataset(tmp_path / "b", STANDARD_FRAMES), num_shards=2)
    files = sorted(p.name for p in a.iterdir())
    assert files == sorted(p.name for p in b.iterdir())
    for name in files:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_jpeg_frames_keep_their_bytes(tmp_path: Path) -> None:
    built = build_dataset(tmp_path / "j", STANDARD_FRAMES[:1], suffix=".jpg")
    ex = next(iter(examples_by_id(export(built), "train").values()))
    assert ex["image/format"] == [b"jpeg"]
    assert ex["image/encoded"] == [(built.root / "images/train/000000.jpg").read_bytes()]


def test_bad_options() -> None:
    with pytest.raises(ValidationError, match="either num_shards or images_per_shard"):
        TFRecordOptions(num_shards=2, images_per_shard=10)
    with pytest.raises(ValidationError, match="extra"):
        TFRecordOptions.model_validate({"shards": 2})
    with pytest.raises(ValidationError):
        TFRecordOptions(num_shards=0)


def test_missing_frame_names_the_file(built: Built) -> None:
    image_path(built.root, built.samples[0].split, built.samples[0].file_name).unlink()
    exporter = TFRecordExporter(built.root, built.info)
    with pytest.raises(InputError, match=r"000000\.png"):
        run_exporters(built.root, built.info, built.samples, [exporter])


# ---- TensorFlow itself (optional) --------------------------------------------------------


@pytest.mark.slow
def test_tensorflow_parses_shards_and_writes_the_same_bytes(built: Built, tmp_path: Path) -> None:
    tf = pytest.importorskip("tensorflow")
    folder = export(built, num_shards=2)
    spec = {  # the OD API TfExampleDecoder's keys_to_features (+ the robot keys)
        "image/encoded": tf.io.FixedLenFeature((), tf.string, default_value=""),
        "image/format": tf.io.FixedLenFeature((), tf.string, default_value="jpeg"),
        "image/filename": tf.io.FixedLenFeature((), tf.string, default_value=""),
        "image/key/sha256": tf.io.FixedLenFeature((), tf.string, default_value=""),
        "image/source_id": tf.io.FixedLenFeature((), tf.string, default_value=""),
        "image/height": tf.io.FixedLenFeature((), tf.int64, default_value=1),
        "image/width": tf.io.FixedLenFeature((), tf.int64, default_value=1),
        "image/object/bbox/xmin": tf.io.VarLenFeature(tf.float32),
        "image/object/bbox/xmax": tf.io.VarLenFeature(tf.float32),
        "image/object/bbox/ymin": tf.io.VarLenFeature(tf.float32),
        "image/object/bbox/ymax": tf.io.VarLenFeature(tf.float32),
        "image/object/class/label": tf.io.VarLenFeature(tf.int64),
        "image/object/class/text": tf.io.VarLenFeature(tf.string),
        "image/object/area": tf.io.VarLenFeature(tf.float32),
        "image/object/is_crowd": tf.io.VarLenFeature(tf.int64),
        "image/object/difficult": tf.io.VarLenFeature(tf.int64),
        "image/object/group_of": tf.io.VarLenFeature(tf.int64),
        "image/object/weight": tf.io.VarLenFeature(tf.float32),
        "image/object/robot/identity": tf.io.VarLenFeature(tf.string),
        "image/object/robot/heading_deg": tf.io.VarLenFeature(tf.float32),
    }
    kinds = {"bytes": "bytes_list", "float": "float_list", "int64": "int64_list"}
    lists = {"bytes_list": tf.train.BytesList, "float_list": tf.train.FloatList}
    lists["int64_list"] = tf.train.Int64List
    for split in built.info.splits:
        coco = COCO(str(annotation_file(built.root, split)))
        seen = 0
        for shard in sorted(folder.glob(f"{split}-*.tfrecord")):
            ours = read_tfrecord(shard)
            parsed = []
            for record in tf.data.TFRecordDataset(str(shard)):
                feats = tf.io.parse_single_example(record, spec)
                ex = {}
                for key, value in feats.items():
                    if isinstance(value, tf.SparseTensor):
                        value = tf.sparse.to_dense(value)
                    arr = np.asarray(
                        value.numpy(), dtype=object if value.dtype == tf.string else None
                    )
                    ex[key] = arr.reshape(-1).tolist()  # scalars and lists alike
                parsed.append(ex)
            assert len(parsed) == len(ours)
            rebuilt = tmp_path / shard.name
            with tf.io.TFRecordWriter(str(rebuilt)) as writer:
                for ex_tf, ex_ours in zip(parsed, ours, strict=True):
                    assert ex_tf["image/object/difficult"] == []  # absent keys: defaults
                    tf_view = {k: ex_tf[k] for k in EXAMPLE_KINDS}
                    assert tf_view == ex_ours  # TF and our reader agree on every field
                    check_example(built, coco, split, int(ex_tf["image/source_id"][0]), tf_view)
                    features = {
                        key: tf.train.Feature(**{kinds[kind]: lists[kinds[kind]](value=ex_tf[key])})
                        for key, kind in EXAMPLE_KINDS.items()
                    }
                    example = tf.train.Example(features=tf.train.Features(feature=features))
                    writer.write(example.SerializeToString(deterministic=True))
                    seen += 1
            assert rebuilt.read_bytes() == shard.read_bytes()
        assert seen == len(coco.getImgIds())
