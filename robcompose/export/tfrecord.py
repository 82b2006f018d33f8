"""TFRecord export for the TF Object Detection API (the paper's stage 1), without TensorFlow.

Writes ``DATASET/tfrecord/``:

- ``<split>-SSSSS-of-NNNNN.tfrecord``: one ``tf.train.Example`` per image with exactly the
  keys the OD API's ``TfExampleDecoder`` reads (see :data:`EXAMPLE_KINDS`) plus two robot keys
  it ignores (``image/object/robot/identity``, ``image/object/robot/heading_deg``). By
  default a split's images fill shards of ``images_per_shard`` (1000) in image order; with
  ``num_shards`` they are assigned round-robin by their position in the split, as the OD
  API's own ``create_coco_tf_record.py`` does. Every split of the dataset gets its shards,
  empty ones included.
- ``label_map.pbtxt``: ``item { id: 1 name: 'sphero' }``, ids from 1 in category order.
- ``pipeline.config``: SSD MobileNet v2 at 400x300 with the paper's stage-1 settings,
  pointing at the shards and the label map by paths relative to the dataset folder.

The Example protobuf is built with ``protobuf`` from descriptors declared here with the
field numbers of ``tensorflow/core/example/{example,feature}.proto``, serialised with
``deterministic=True`` (map keys sorted: the plain ``SerializeToString()`` of a map is in
hash order, which changes between processes). Records are framed as TFRecord files are:
``u64 length (LE) | u32 masked crc32c(length) | data | u32 masked crc32c(data)``.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Iterator, Mapping, Sequence
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Literal

from pydantic import BaseModel, ConfigDict, PositiveInt, model_validator

from robcompose.dataset import split_roles
from robcompose.errors import InputError, OptionalDependencyError, OutputError
from robcompose.export.base import DatasetInfo, Exporter
from robcompose.geometry import BoxFormat, convert_boxes, normalize_boxes
from robcompose.records import Sample

FOLDER = "tfrecord"
LABEL_MAP_NAME = "label_map.pbtxt"
PIPELINE_CONFIG_NAME = "pipeline.config"
DEFAULT_IMAGES_PER_SHARD = 1000

FeatureKind = Literal["bytes", "float", "int64"]

EXAMPLE_KINDS: dict[str, FeatureKind] = {
    "image/encoded": "bytes",
    "image/format": "bytes",
    "image/filename": "bytes",
    "image/source_id": "bytes",
    "image/key/sha256": "bytes",
    "image/height": "int64",
    "image/width": "int64",
    "image/object/bbox/xmin": "float",
    "image/object/bbox/xmax": "float",
    "image/object/bbox/ymin": "float",
    "image/object/bbox/ymax": "float",
    "image/object/class/text": "bytes",
    "image/object/class/label": "int64",
    "image/object/area": "float",
    "image/object/is_crowd": "int64",
    "image/object/robot/identity": "bytes",
    "image/object/robot/heading_deg": "float",
}
"""Every key of each written Example and its list kind: the decoder's keys, then the two
robot keys it ignores."""

_IMAGE_FORMATS = {".jpg": b"jpeg", ".jpeg": b"jpeg", ".png": b"png"}
_MASK_DELTA = 0xA282EAD8

Feature = int | float | bytes
FeatureValues = list[bytes] | list[float] | list[int]


# --------------------------------------------------------------------------------------------
# Record framing
# --------------------------------------------------------------------------------------------


def _crc32c(data: bytes) -> int:
    try:
        import crc32c
    except ImportError as exc:
        raise OptionalDependencyError("crc32c", "tfrecord", "the tfrecord export") from exc
    return int(crc32c.crc32c(data))


def masked_crc32c(data: bytes) -> int:
    """TFRecord's masked CRC-32C of ``data``: rotate right by 15 bits, add 0xa282ead8."""
    crc = _crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def frame_record(data: bytes) -> bytes:
    """One TFRecord record: length, masked crc of the length, data, masked crc of the data."""
    length = struct.pack("<Q", len(data))
    return (
        length
        + struct.pack("<I", masked_crc32c(length))
        + data
        + struct.pack("<I", masked_crc32c(data))
    )


def iter_records(path: str | Path) -> Iterator[bytes]:
    """The records of a TFRecord file, their CRCs checked; :class:`InputError` naming the
    file on a truncated or corrupt file."""
    p = Path(path)
    try:
        blob = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", where=p) from exc
    pos = 0
    while pos < len(blob):
        if pos + 12 > len(blob):
            raise InputError(f"truncated record header at byte {pos}", where=p)
        header = blob[pos : pos + 8]
        (length,) = struct.unpack("<Q", header)
        (length_crc,) = struct.unpack("<I", blob[pos + 8 : pos + 12])
        if length_crc != masked_crc32c(header):
            raise InputError(f"bad length CRC at byte {pos}", where=p)
        end = pos + 12 + length
        if end + 4 > len(blob):
            raise InputError(f"truncated record at byte {pos}", where=p)
        data = blob[pos + 12 : end]
        (data_crc,) = struct.unpack("<I", blob[end : end + 4])
        if data_crc != masked_crc32c(data):
            raise InputError(f"bad data CRC at byte {pos}", where=p)
        yield data
        pos = end + 4


# --------------------------------------------------------------------------------------------
# tf.train.Example without TensorFlow
# --------------------------------------------------------------------------------------------


@cache
def example_class() -> Any:
    """The ``tensorflow.Example`` message class, from descriptors built here.

    Field numbers and packing as in tensorflow/core/example/feature.proto and example.proto:
    ``BytesList.value = 1`` (bytes), ``FloatList.value = 1`` (packed float),
    ``Int64List.value = 1`` (packed int64), ``Feature`` = oneof kind {bytes_list = 1,
    float_list = 2, int64_list = 3}, ``Features.feature = 1`` (map<string, Feature>),
    ``Example.features = 1``. Lives in a private descriptor pool, so it never clashes with
    TensorFlow's own ``tensorflow.Example`` in the same process.
    """
    try:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    except ImportError as exc:
        raise OptionalDependencyError("protobuf", "tfrecord", "the tfrecord export") from exc

    fd = descriptor_pb2.FileDescriptorProto(
        name="robcompose/tensorflow_example.proto", package="tensorflow", syntax="proto3"
    )
    f = descriptor_pb2.FieldDescriptorProto
    repeated, optional = f.LABEL_REPEATED, f.LABEL_OPTIONAL

    def add_list(name: str, value_type: int, packed: bool) -> None:
        msg = fd.message_type.add(name=name)
        field = msg.field.add(name="value", number=1, label=repeated, type=value_type)
        if packed:
            field.options.packed = True

    add_list("BytesList", f.TYPE_BYTES, packed=False)
    add_list("FloatList", f.TYPE_FLOAT, packed=True)
    add_list("Int64List", f.TYPE_INT64, packed=True)

    feature = fd.message_type.add(name="Feature")
    feature.oneof_decl.add(name="kind")
    for number, (name, type_name) in enumerate(
        [("bytes_list", "BytesList"), ("float_list", "FloatList"), ("int64_list", "Int64List")],
        start=1,
    ):
        feature.field.add(
            name=name,
            number=number,
            label=optional,
            type=f.TYPE_MESSAGE,
            type_name=f".tensorflow.{type_name}",
            oneof_index=0,
        )

    features = fd.message_type.add(name="Features")
    entry = features.nested_type.add(name="FeatureEntry")
    entry.options.map_entry = True
    entry.field.add(name="key", number=1, label=optional, type=f.TYPE_STRING)
    entry.field.add(
        name="value", number=2, label=optional, type=f.TYPE_MESSAGE, type_name=".tensorflow.Feature"
    )
    features.field.add(
        name="feature",
        number=1,
        label=repeated,
        type=f.TYPE_MESSAGE,
        type_name=".tensorflow.Features.FeatureEntry",
    )

    example = fd.message_type.add(name="Example")
    example.field.add(
        name="features",
        number=1,
        label=optional,
        type=f.TYPE_MESSAGE,
        type_name=".tensorflow.Features",
    )

    pool = descriptor_pool.DescriptorPool()
    pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("tensorflow.Example"))


def serialize_example(
    features: Mapping[str, Sequence[Feature]], kinds: Mapping[str, FeatureKind]
) -> bytes:
    """Serialise ``{key: values}`` as a ``tf.train.Example``; ``kinds[key]`` picks the list
    (``bytes`` -> BytesList, ``float`` -> FloatList, float32 on the wire, ``int64`` ->
    Int64List), so an empty list keeps its kind as the OD API's dataset_util writes it."""
    example = example_class()()
    feature_map = example.features.feature
    for key, values in features.items():
        feature = feature_map[key]
        kind = kinds[key]
        if kind == "bytes":
            feature.bytes_list.SetInParent()
            feature.bytes_list.value.extend(bytes(v) for v in values)  # type: ignore[arg-type]
        elif kind == "int64":
            feature.int64_list.SetInParent()
            feature.int64_list.value.extend(int(v) for v in values)
        else:
            feature.float_list.SetInParent()
            feature.float_list.value.extend(float(v) for v in values)
    return bytes(example.SerializeToString(deterministic=True))


def parse_example(data: bytes) -> dict[str, FeatureValues]:
    """``{key: list of values}`` of a serialised ``tf.train.Example`` (floats as float32
    widened to Python floats)."""
    example = example_class()()
    example.ParseFromString(data)
    out: dict[str, FeatureValues] = {}
    for key in sorted(example.features.feature):
        feature = example.features.feature[key]
        kind = feature.WhichOneof("kind")
        if kind == "bytes_list":
            out[key] = list(feature.bytes_list.value)
        elif kind == "int64_list":
            out[key] = list(feature.int64_list.value)
        else:
            out[key] = list(feature.float_list.value)
    return out


def read_tfrecord(path: str | Path) -> list[dict[str, FeatureValues]]:
    """Every Example of a TFRecord file, parsed (see :func:`parse_example`)."""
    return [parse_example(record) for record in iter_records(path)]


def shard_name(split: str, shard: int, num_shards: int) -> str:
    """``<split>-SSSSS-of-NNNNN.tfrecord`` (the OD API's sharded naming)."""
    return f"{split}-{shard:05d}-of-{num_shards:05d}.tfrecord"


# --------------------------------------------------------------------------------------------
# The exporter
# --------------------------------------------------------------------------------------------


class TFRecordOptions(BaseModel):
    """``export_options.tfrecord``: sharding and the pipeline.config's user fields.

    Give at most one of ``num_shards`` (fixed count per split) and ``images_per_shard``
    (count follows from the split's size; default 1000).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    num_shards: PositiveInt | None = None
    images_per_shard: PositiveInt | None = None
    fine_tune_checkpoint: str = ""
    """Pre-trained SSD MobileNet v2 checkpoint for pipeline.config; empty: train from scratch."""
    num_steps: PositiveInt = 25000
    """Training steps in pipeline.config (the paper evaluated steps 20k to 25k)."""
    od_api_version: Literal[1, 2] = 2
    """pipeline.config for the TF2 OD API (``model_main_tf2.py``, Keras feature extractor
    ``ssd_mobilenet_v2_keras``) or the TF1 one the paper used (``model_main.py``, slim
    ``ssd_mobilenet_v2``)."""

    @model_validator(mode="after")
    def _one_sharding(self) -> TFRecordOptions:
        if self.num_shards is not None and self.images_per_shard is not None:
            raise ValueError("give either num_shards or images_per_shard, not both")
        return self


class TFRecordExporter(Exporter):
    """Sharded ``tf.train.Example`` records, label map and pipeline.config."""

    name = "tfrecord"
    folder = FOLDER
    Options = TFRecordOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._opts = TFRecordOptions.model_validate(self.options.model_dump())
        # Open shard files per split (written under a partial name, renamed in close()).
        self._files: dict[str, list[IO[bytes]]] = {}
        self._counts: dict[str, int] = {}
        example_class()  # fail at the start, not after the first image, without the extra
        _crc32c(b"")

    # -- per image -------------------------------------------------------------------------

    def add(self, sample: Sample) -> None:
        self.add_part(sample, self.shard_part(sample))

    def shard_part(self, sample: Sample) -> bytes:
        """The sample's framed TFRecord record (reads its frame file)."""
        return frame_record(serialize_example(self.example_features(sample), EXAMPLE_KINDS))

    def add_part(self, sample: Sample, part: bytes) -> None:
        self._accept_in_order(sample)
        position = self._counts.get(sample.split, 0)
        self._shard_file(sample.split, position).write(part)
        self._counts[sample.split] = position + 1

    def example_features(self, sample: Sample) -> dict[str, Sequence[Feature]]:
        """The Example's features of one sample, keys as :data:`EXAMPLE_KINDS`.

        Boxes: the visible box divided by the frame size (0 <= min < max <= 1); objects with
        no visible pixel (zero-size box) are left out, as the OD API rejects empty boxes.
        """
        path = self.image_path(sample)
        fmt = _IMAGE_FORMATS.get(path.suffix.lower())
        if fmt is None:
            raise OutputError(
                f"the tfrecord export supports .jpg and .png frames, not {path.suffix!r}",
                where=path,
            )
        try:
            encoded = path.read_bytes()  # the pipeline's bytes, never re-encoded
        except OSError as exc:
            raise InputError(f"cannot read frame: {exc.strerror or exc}", where=path) from exc
        objects = [inst for inst in sample.instances if inst.bbox[2] > 0 and inst.bbox[3] > 0]
        xmin: list[float] = []
        xmax: list[float] = []
        ymin: list[float] = []
        ymax: list[float] = []
        if objects:
            xyxy = convert_boxes([o.bbox for o in objects], BoxFormat.XYWH, BoxFormat.XYXY)
            norm = normalize_boxes(xyxy, sample.width, sample.height)
            xmin, ymin, xmax, ymax = (norm[:, k].tolist() for k in range(4))
        return {
            "image/encoded": [encoded],
            "image/format": [fmt],
            "image/filename": [sample.file_name.encode("utf-8")],
            # The COCO image id: unique, and what the OD API's COCO evaluation reports.
            "image/source_id": [str(sample.index + 1).encode("ascii")],
            "image/key/sha256": [hashlib.sha256(encoded).hexdigest().encode("ascii")],
            "image/height": [int(sample.height)],
            "image/width": [int(sample.width)],
            "image/object/bbox/xmin": xmin,
            "image/object/bbox/xmax": xmax,
            "image/object/bbox/ymin": ymin,
            "image/object/bbox/ymax": ymax,
            "image/object/class/text": [o.robot_type.encode("utf-8") for o in objects],
            "image/object/class/label": [self.info.category_id(o.robot_type) for o in objects],
            "image/object/area": [float(o.area) for o in objects],
            "image/object/is_crowd": [0 for _ in objects],
            "image/object/robot/identity": [o.identity.encode("utf-8") for o in objects],
            "image/object/robot/heading_deg": [float(o.heading_deg) for o in objects],
        }

    # -- shards ----------------------------------------------------------------------------

    def _partial(self, split: str, shard: int) -> Path:
        return self.out_dir / f".{split}-{shard:05d}.tfrecord.part"

    def _shard_file(self, split: str, position: int) -> IO[bytes]:
        files = self._files.setdefault(split, [])
        if self._opts.num_shards is not None:
            if not files:
                self.out_dir.mkdir(parents=True, exist_ok=True)
                files.extend(
                    self._partial(split, k).open("wb") for k in range(self._opts.num_shards)
                )
            return files[position % self._opts.num_shards]
        per_shard = self._opts.images_per_shard or DEFAULT_IMAGES_PER_SHARD
        shard = position // per_shard
        if shard == len(files):
            if files:
                files[-1].close()
            self.out_dir.mkdir(parents=True, exist_ok=True)
            files.append(self._partial(split, shard).open("wb"))
        return files[shard]

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:  # failed run: release the shard files, finalise nothing
            for files in self._files.values():
                for file in files:
                    file.close()
        super().__exit__(exc_type, exc, tb)

    def close(self) -> None:
        for split in self.info.splits:
            if split not in self._files:  # an empty split still gets its (empty) shards
                self._shard_file(split, 0)
            files = self._files[split]
            for file in files:
                file.close()
            for k in range(len(files)):
                self._partial(split, k).replace(self.out_dir / shard_name(split, k, len(files)))
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / LABEL_MAP_NAME).write_text(label_map_text(self.info), encoding="utf-8")
        (self.out_dir / PIPELINE_CONFIG_NAME).write_text(
            pipeline_config_text(self.info, self._opts, self._shard_patterns(), self._counts),
            encoding="utf-8",
        )

    def _shard_patterns(self) -> dict[str, str]:
        """Per split, the shards as a glob relative to the dataset folder."""
        return {
            split: f"{FOLDER}/{split}-?????-of-{len(self._files[split]):05d}.tfrecord"
            for split in self.info.splits
        }


# --------------------------------------------------------------------------------------------
# Label map and pipeline.config
# --------------------------------------------------------------------------------------------


def label_map_text(info: DatasetInfo) -> str:
    """The OD API label map: one ``item { id: N name: '...' }`` per category, ids from 1."""
    items = []
    for name in info.categories:
        escaped = name.replace("\\", "\\\\").replace("'", "\\'")
        items.append(f"item {{\n  id: {info.category_id(name)}\n  name: '{escaped}'\n}}\n")
    return "\n".join(items)


def pipeline_config_text(
    info: DatasetInfo,
    options: TFRecordOptions,
    shard_patterns: Mapping[str, str],
    counts: Mapping[str, int],
) -> str:
    """The OD API ``pipeline.config`` of the paper's stage 1 (text protobuf).

    SSD + MobileNet v2 (the OD API's ssd_mobilenet_v2 sample architecture; Keras feature
    extractor for the TF2 API, slim for TF1), 400x300
    ``fixed_shape_resizer``, batch 16, RMSProp with lr 0.004 -> 0.0004 after 15k steps,
    random horizontal and vertical flips and SSD random crop. Paths are relative to the
    dataset folder: run the OD API from there (or edit them).
    """
    roles = split_roles(info.splits)
    train, evaluate = roles["train"], roles["val"]
    label_map = f"{FOLDER}/{LABEL_MAP_NAME}"
    if options.fine_tune_checkpoint:
        checkpoint = (
            f'  fine_tune_checkpoint: "{options.fine_tune_checkpoint}"\n'
            '  fine_tune_checkpoint_type: "detection"\n'
        )
        if options.od_api_version == 2:  # TF2 refuses the (default) V1 checkpoint format
            checkpoint += "  fine_tune_checkpoint_version: V2\n"
    else:
        checkpoint = "  # No fine_tune_checkpoint given (export_options.tfrecord): from scratch.\n"
    if options.od_api_version == 2:
        extractor = (
            '"ssd_mobilenet_v2_keras"',
            "      override_base_feature_extractor_hyperparams: true\n",
        )
    else:
        extractor = ('"ssd_mobilenet_v2"', "      use_depthwise: true\n")
    return _PIPELINE_TEMPLATE.format(
        od_api=f"TF{options.od_api_version}",
        runner="model_main_tf2.py" if options.od_api_version == 2 else "model_main.py",
        extractor_type=extractor[0],
        extractor_options=extractor[1],
        num_classes=len(info.categories),
        checkpoint=checkpoint,
        num_steps=options.num_steps,
        train_input=shard_patterns[train],
        eval_input=shard_patterns[evaluate],
        label_map=label_map,
        num_eval_examples=max(1, counts.get(evaluate, 0)),
        train_split=train,
        eval_split=evaluate,
    )


_HYPERPARAMS = """\
{indent}conv_hyperparams {{
{indent}  activation: RELU_6
{indent}  regularizer {{
{indent}    l2_regularizer {{
{indent}      weight: 0.00004
{indent}    }}
{indent}  }}
{indent}  initializer {{
{indent}    truncated_normal_initializer {{
{indent}      stddev: 0.03
{indent}      mean: 0.0
{indent}    }}
{indent}  }}
{indent}  batch_norm {{
{indent}    train: true
{indent}    scale: true
{indent}    center: true
{indent}    decay: 0.9997
{indent}    epsilon: 0.001
{indent}  }}
{indent}}}"""


def _hyperparams(indent: str) -> str:
    # Doubled braces survive the template's own .format() below.
    return _HYPERPARAMS.format(indent=indent).replace("{", "{{").replace("}", "}}")


_PIPELINE_TEMPLATE = (
    """\
# robcompose stage 1: SSD with MobileNet v2 at 400x300 for the {od_api} Object Detection API.
# Settings of Hoyer, Steup and Mostaghim (batch 16, RMSProp, lr 0.004 -> 0.0004 after 15k
# steps, random horizontal/vertical flips and SSD random crop). Paths are relative to the
# dataset folder: run {runner} from there. train: {train_split}, eval: {eval_split}.

model {{
  ssd {{
    num_classes: {num_classes}
    image_resizer {{
      fixed_shape_resizer {{
        height: 300
        width: 400
      }}
    }}
    feature_extractor {{
      type: {extractor_type}
      depth_multiplier: 1.0
      min_depth: 16
{extractor_options}"""
    + _hyperparams("      ")
    + """
    }}
    box_coder {{
      faster_rcnn_box_coder {{
        y_scale: 10.0
        x_scale: 10.0
        height_scale: 5.0
        width_scale: 5.0
      }}
    }}
    matcher {{
      argmax_matcher {{
        matched_threshold: 0.5
        unmatched_threshold: 0.5
        ignore_thresholds: false
        negatives_lower_than_unmatched: true
        force_match_for_each_row: true
      }}
    }}
    similarity_calculator {{
      iou_similarity {{
      }}
    }}
    anchor_generator {{
      ssd_anchor_generator {{
        num_layers: 6
        min_scale: 0.2
        max_scale: 0.95
        aspect_ratios: 1.0
        aspect_ratios: 2.0
        aspect_ratios: 0.5
        aspect_ratios: 3.0
        aspect_ratios: 0.3333
      }}
    }}
    box_predictor {{
      convolutional_box_predictor {{
        min_depth: 0
        max_depth: 0
        num_layers_before_predictor: 0
        use_dropout: false
        dropout_keep_probability: 0.8
        kernel_size: 3
        box_code_size: 4
        apply_sigmoid_to_scores: false
"""
    + _hyperparams("        ")
    + """
      }}
    }}
    loss {{
      classification_loss {{
        weighted_sigmoid {{
        }}
      }}
      localization_loss {{
        weighted_smooth_l1 {{
        }}
      }}
      hard_example_miner {{
        num_hard_examples: 3000
        iou_threshold: 0.99
        loss_type: CLASSIFICATION
        max_negatives_per_positive: 3
        min_negatives_per_image: 3
      }}
      classification_weight: 1.0
      localization_weight: 1.0
    }}
    normalize_loss_by_num_matches: true
    post_processing {{
      batch_non_max_suppression {{
        score_threshold: 1e-8
        iou_threshold: 0.6
        max_detections_per_class: 100
        max_total_detections: 100
      }}
      score_converter: SIGMOID
    }}
  }}
}}

train_config {{
  batch_size: 16
  optimizer {{
    rms_prop_optimizer {{
      learning_rate {{
        manual_step_learning_rate {{
          initial_learning_rate: 0.004
          schedule {{
            step: 15000
            learning_rate: 0.0004
          }}
        }}
      }}
      momentum_optimizer_value: 0.9
      decay: 0.9
      epsilon: 1.0
    }}
  }}
{checkpoint}  num_steps: {num_steps}
  data_augmentation_options {{
    random_horizontal_flip {{
    }}
  }}
  data_augmentation_options {{
    random_vertical_flip {{
    }}
  }}
  data_augmentation_options {{
    ssd_random_crop {{
    }}
  }}
}}

train_input_reader {{
  label_map_path: "{label_map}"
  tf_record_input_reader {{
    input_path: "{train_input}"
  }}
}}

eval_config {{
  metrics_set: "pascal_voc_detection_metrics"
  num_examples: {num_eval_examples}
}}

eval_input_reader {{
  label_map_path: "{label_map}"
  shuffle: false
  num_epochs: 1
  tf_record_input_reader {{
    input_path: "{eval_input}"
  }}
}}
"""
)
